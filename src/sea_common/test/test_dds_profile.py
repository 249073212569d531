"""The graph's Fast DDS profile: a sample a starved reader lost is sent again within a fraction of a second.

A reader process that is not scheduled while samples come loses them (its socket buffer full); reliable
delivery then resends them on the writer's next heartbeat, Fast DDS's default every 3 s. A sparse
topic has no newer sample to prompt the repair sooner: an END event lost this way comes 3 s late,
and the recorder put the ticks after it into the episode's bag. config/fastdds_localhost.xml sets 0.1 s.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

pytestmark = pytest.mark.graph

# The writer starves a reader it starts (SIGSTOP) while it floods one topic and publishes one event on a
# sparse latched topic, as the trainer's END; then resumes it and says when the event came, after the resume.
SCRIPT = r"""
import os, signal, subprocess, sys, time
import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64, String

FLOOD = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)
EVENT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL)
rclpy.init()
node = Node(sys.argv[1])
if sys.argv[1] == "reader":
    node.create_subscription(Float64, "/dds_flood", lambda m: None, FLOOD)
    node.create_subscription(String, "/dds_event", lambda m: print("event", time.time(), flush=True), EVENT)
    node.create_timer(0.05, lambda: print("spinning", flush=True) if node.count_publishers("/dds_event") else None)
    rclpy.spin(node)
    raise SystemExit
flood = node.create_publisher(Float64, "/dds_flood", FLOOD)
event = node.create_publisher(String, "/dds_event", EVENT)
reader = subprocess.Popen([sys.executable, "-c", sys.argv[2], "reader", sys.argv[2]], stdout=subprocess.PIPE,
                          text=True)
assert reader.stdout.readline().strip() == "spinning"
def flood_for(seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        flood.publish(Float64(data=1.0))
        time.sleep(0.001)
flood_for(1.0)  # matched both ways
os.kill(reader.pid, signal.SIGSTOP)
flood_for(1.0)
event.publish(String(data="END"))
flood_for(1.0)
os.kill(reader.pid, signal.SIGCONT)
resumed = time.time()
for line in reader.stdout:
    if line.startswith("event"):
        print(f"event {float(line.split()[1]) - resumed:.3f} s after the resume", flush=True)
        break
reader.kill()
"""


def test_a_sparse_sample_lost_by_a_starved_reader_is_resent_within_half_a_second() -> None:
    out = subprocess.run([sys.executable, "-c", SCRIPT, "writer", SCRIPT], capture_output=True, text=True,
                         timeout=120)
    lines = [line for line in out.stdout.splitlines() if line.startswith("event ")]
    assert lines, out.stdout + out.stderr
    delay_s = float(lines[0].split()[1])
    # Fast DDS's default heartbeat: about 2 s after the resume (3 s after it was published); ours: 0.1 s.
    assert delay_s < 0.5, lines[0]
