"""The stamps of an episode's events, which the recorder splits bags by: a control node in a child process,
fed ticks and /safety/status by hand (no graph)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]

CHILD = """
import argparse, json, sys
import rclpy
from sea_agent import pid_node
from sea_agent.evaluate_node import add_common_options
from sea_common.tick_join import JoinedTick
from sea_msgs.msg import SafetyStatus

out, agent_yaml, status_ahead_ns = sys.argv[1], sys.argv[2], int(sys.argv[3])
parser = argparse.ArgumentParser()
add_common_options(parser)
parser.add_argument("--gains", default="paper")
parser.add_argument("--controller", default="pid")
opts = parser.parse_args(["--trajectory", "sine", "0.1", "--episodes", "3", "--episode-seconds", "2",
                          "--out", out])
rclpy.init(args=["--ros-args", "--params-file", agent_yaml])
node = pid_node.Pid(opts)
events = []
node.event_pub.publish = events.append  # what the recorder would get


def status(state, name, stamp_ns):
    msg = SafetyStatus(state=state, state_name=name, reason="by hand")
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    node.on_safety_status(msg)


TICK_NS = 10_000_000
stamp = 1_000_000_000
status(SafetyStatus.STATE_ARMED, "ARMED", stamp)
for seq in range(200):  # until an episode runs and has acted on some ticks
    node._maybe_tick(JoinedTick(seq, stamp, 0.0, 0.0, 0.0, 0.0))
    started = [e for e in events if e.event == e.EVENT_START]
    if started and (stamp - (started[0].header.stamp.sec * 10**9 + started[0].header.stamp.nanosec)) >= 5 * TICK_NS:
        break
    stamp += TICK_NS
newest_tick_ns = stamp
# The supervisor ahead of this node's ticks: its STALE is stamped after the newest tick seen here.
status(SafetyStatus.STATE_STALE, "STALE", newest_tick_ns + status_ahead_ns)
print(json.dumps({"newest_tick_ns": newest_tick_ns,
                  "events": [[int(e.event), e.header.stamp.sec * 10**9 + e.header.stamp.nanosec] for e in events]}))
"""


def test_an_episode_safety_ends_is_stamped_just_after_its_last_tick_not_at_the_status(tmp_path: Path) -> None:
    # 20 ms ahead: what the soak saw (UDP loopback), when the retry's START then came before its ABORT.
    proc = subprocess.run([sys.executable, "-c", CHILD, str(tmp_path / "out"), str(ROOT / "config" / "agent.yaml"),
                           str(20_000_000)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    newest_ns = report["newest_tick_ns"]
    ends = [stamp for kind, stamp in report["events"] if kind in (1, 4)]  # EVENT_END, EVENT_ABORT
    assert len(ends) == 1, report
    # Every tick the episode acted on is before it, and the next tick (where a retry starts) is not.
    assert newest_ns < ends[0] < newest_ns + 10_000_000, (ends, newest_ns)
