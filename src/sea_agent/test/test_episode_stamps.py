"""A control node in a child process, fed ticks, /safety/status and what reached the motor by hand (no graph):
the stamps of an episode's events, which the recorder splits bags by, and what it keeps of an episode's steps."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]

# A pid node of EPISODES x EPISODE_S s episodes, its episode events in `events`, its commands in `commands`.
PID_NODE = """
import argparse, json, sys
import rclpy
from sea_agent.nodes import pid_node
from sea_agent.nodes.evaluate_node import add_common_options
from sea_common.tick_join import JoinedTick
from sea_msgs.msg import CurrentCommand, SafetyStatus

out, agent_yaml, arg = sys.argv[1], sys.argv[2], int(sys.argv[3])
parser = argparse.ArgumentParser()
add_common_options(parser)
parser.add_argument("--gains", default="paper")
parser.add_argument("--controller", default="pid")
opts = parser.parse_args(["--trajectory", "sine", "FREQ", "--episodes", "EPISODES", "--episode-seconds",
                          "EPISODE_S", "--out", out])
rclpy.init(args=["--ros-args", "--params-file", agent_yaml])
node = pid_node.Pid(opts)
events, commands = [], []
node.event_pub.publish = events.append  # what the recorder would get
node.cmd_pub.publish = commands.append
"""


def pid_child(body: str, freq: str, episodes: int, episode_s: float) -> str:
    return (PID_NODE.replace("FREQ", freq).replace("EPISODES", str(episodes))
            .replace("EPISODE_S", str(episode_s)) + body)


CHILD = pid_child("""
status_ahead_ns = arg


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
""", "0.1", 3, 2)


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


# Only the newest step is kept, with counters: 6,000 step records alive till an episode's end made every
# collection of the garbage collector scan them (pauses of several ms on the 100 Hz thread), and the END
# summary's count of overridden steps was a loop over all of them on the tick that ends it (about 5 ms).
# 3 episodes: the node ends itself after its last one; 2 are read.
STEPS_CHILD = pid_child("""
every = arg
status = SafetyStatus(state=SafetyStatus.STATE_ARMED, state_name="ARMED", reason="by hand")
node.on_safety_status(status)
TICK_NS = 10_000_000
overridden_sent, largest_applied, seq = 0, 0, 0
while len([e for e in events if e.event == e.EVENT_END]) < 2 and seq < 2000:
    stamp = 1_000_000_000 + seq * TICK_NS
    node._maybe_tick(JoinedTick(seq, stamp, 0.01 * (seq % 7), 0.0, 0.0, 3.0))
    cmd = commands[-1]
    if node.episode is not None and node.episode.step_count and cmd.llc_seq == seq:
        # What the supervisor did to it: every `every`-th tick replaced by the boundary's restoring current.
        changed = seq % every == 0
        overridden_sent += changed
        node.on_applied_command(CurrentCommand(llc_seq=seq, current_a=-0.3 if changed else cmd.current_a,
                                               limit=CurrentCommand.LIMIT_BOUNDARY if changed else 0))
        largest_applied = max(largest_applied, len(node.episode.applied))
        assert not hasattr(node.episode, "steps"), "no list of every step"
    seq += 1
ends = [e for e in events if e.event == e.EVENT_END]
print(json.dumps({"ends": [[e.steps, e.overridden_steps] for e in ends], "overridden_sent": overridden_sent,
                  "largest_applied": largest_applied}))
""", "0.5", 3, 3)


def test_an_episode_keeps_its_newest_step_and_counts_what_safety_overrode(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-c", STEPS_CHILD, str(tmp_path / "out"),
                           str(ROOT / "config" / "agent.yaml"), "7"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    ends = report["ends"]
    assert [steps for steps, _ in ends] == [300, 300], report
    # Every step whose command the supervisor replaced is counted, in the episode it belongs to, and no other.
    assert sum(n for _, n in ends) == report["overridden_sent"], report
    assert all(40 <= n <= 46 for _, n in ends), report  # one tick in 7 of 300
    # What reached the motor is forgotten once its step is complete: the dict stays a few entries long.
    assert report["largest_applied"] <= 2, report
