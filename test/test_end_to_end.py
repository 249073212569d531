"""End to end, as a user runs it: `make train`'s bring-up in simulated time, the `ros2` verbs from
other processes, the bags decoded by both readers, the report, bag replay, and a clean stop."""

from __future__ import annotations

import itertools
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from sea_msgs.msg import EpisodeEvent, PlantTruth

pytestmark = pytest.mark.graph
WORKSPACE = Path(__file__).resolve().parent.parent
EPISODE_S = 10.0  # long enough that the shutoff from a CLI process (seconds to start) lands inside the run


def ros2(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(["ros2", *args], capture_output=True, text=True, timeout=timeout, cwd=WORKSPACE)


def test_train_record_shutoff_report_replay(ros_node, wait_for, tmp_path) -> None:
    from sea_common.qos import EVENT_QOS, SENSOR_QOS
    from sea_data import bags

    run = tmp_path / "run"
    events: list[EpisodeEvent] = []
    truth: list[PlantTruth] = []
    ros_node.create_subscription(EpisodeEvent, "/agent/episode", events.append, EVENT_QOS)
    ros_node.create_subscription(PlantTruth, "/sea_sim/ground_truth", truth.append, SENSOR_QOS)
    log = (tmp_path / "bringup.log").open("wb")
    bringup = subprocess.Popen(
        [sys.executable, "-m", "sea_bringup.bringup", "train", "--episodes", "2", "--episode-seconds", str(EPISODE_S),
         "--run-dir", str(run)], cwd=WORKSPACE, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    output = lambda: (tmp_path / "bringup.log").read_text(errors="replace")[-4000:]  # noqa: E731
    try:
        wait_for(lambda: any(e.event == EpisodeEvent.EVENT_START for e in events), 180,
                 f"the first episode\n{output()}")
        family = [bringup.pid] + [p.pid for p in psutil.Process(bringup.pid).children(recursive=True)]

        # ---- remote shutoff from another process: the plant's current goes to zero ---------------
        call = ros2("service", "call", "/remote_shutoff", "std_srvs/srv/Trigger")
        assert call.returncode == 0 and "success=True" in call.stdout.replace(" ", ""), call.stdout + call.stderr
        n = len(truth)
        wait_for(lambda: len(truth) > n + 20, 30, "ground truth after the shutoff")
        assert all(abs(t.motor_current_a) < 1e-3 and not t.motor_enabled for t in truth[-10:]), truth[-1]
        wait_for(lambda: any(e.event == EpisodeEvent.EVENT_PAUSE for e in events), 30, "the trainer's PAUSE")
        # ---- the stand keeps its 100 Hz clock while paused (by stamps: arrival times are load's) --
        n = len(truth)
        wait_for(lambda: len(truth) > n + 200, 60, "ground truth while paused")
        stamps = [t.header.stamp.sec + 1e-9 * t.header.stamp.nanosec for t in truth[n:]]
        steps = sorted(b - a for a, b in itertools.pairwise(stamps))
        assert abs(steps[len(steps) // 2] - 0.01) < 1e-6, steps[:5] + steps[-5:]
        # ---- ros2 topic hz on the simulated clock: a wall-clock rate would exceed 100 Hz whenever
        # lockstep runs faster than real time, a simulated one cannot (it reads lower when starved)
        hz = subprocess.Popen(["ros2", "topic", "hz", "/joint_states", "--use-sim-time", "--window", "50"],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        hz_lines: list[str] = []
        reader = threading.Thread(target=lambda: hz_lines.extend(iter(hz.stdout.readline, "")), daemon=True)
        reader.start()
        rates = lambda: [float(r) for r in re.findall(r"average rate: ([0-9.]+)", "".join(hz_lines))]  # noqa: E731
        wait_for(lambda: len(rates()) >= 2, 60, f"two rates from ros2 topic hz: {hz_lines}")
        hz.send_signal(signal.SIGINT)
        hz.wait(20)
        reader.join(5)
        assert all(0.0 < r <= 110.0 for r in rates()), "".join(hz_lines)

        rearm = ros2("service", "call", "/safety/rearm", "sea_msgs/srv/Rearm",
                     "{area_clear: true, encoder_recalibrated: true, operator_note: 'end-to-end test'}")
        assert rearm.returncode == 0 and "success=True" in rearm.stdout.replace(" ", ""), rearm.stdout
        wait_for(lambda: any(e.event == EpisodeEvent.EVENT_RESUME for e in events), 60, "RESUME")

        # ---- the run ends by itself; nothing is left behind ------------------------------------
        assert bringup.wait(300) == 0, output()
        time.sleep(1.0)
        alive = [pid for pid in family if psutil.pid_exists(pid) and psutil.Process(pid).status() != "zombie"]
        assert not alive, f"processes left behind: {alive}"
    finally:
        if bringup.poll() is None:
            os.killpg(bringup.pid, signal.SIGKILL)
        log.close()

    ends = [e for e in events if e.event == EpisodeEvent.EVENT_END]
    assert [e.episode for e in ends] == [0, 1]
    assert (run / "checkpoints").is_dir() and list((run / "checkpoints").glob("ckpt_*.pt"))

    # ---- the bags: both readers, the right counts -------------------------------------------------
    episode_bags = sorted(p for p in (run / "bags").iterdir() if p.name.startswith("episode_"))
    assert len(episode_bags) >= 2
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    for end in ends:
        candidates = [b for b in episode_bags if b.name.startswith(f"episode_{end.episode:05d}")]
        bag = candidates[-1]  # an aborted try of the same index comes first
        from rosbags.highlevel import AnyReader

        with AnyReader([bag], default_typestore=bags.default_typestore()) as reader:
            counts = {c.topic: c.msgcount for c in reader.connections}
        mcap_counts: dict[str, int] = {}
        mcap_file = next(bag.glob("*.mcap"))
        with mcap_file.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _schema, channel, _message, decoded in reader.iter_decoded_messages():
                mcap_counts[channel.topic] = mcap_counts.get(channel.topic, 0) + 1
                assert decoded is not None
        assert mcap_counts["/agent/desired_force"] == end.steps, mcap_counts
        assert mcap_counts["/agent/current_cmd"] == end.steps, mcap_counts
        assert abs(mcap_counts["/joint_states"] - (end.steps + 1)) <= 1, mcap_counts
        assert counts == mcap_counts, "rosbags and mcap read the same messages"

    # ---- the report, from the bags alone ------------------------------------------------------------
    report = tmp_path / "report"
    analyze = ros2("run", "sea_data", "analyze", str(run), "--out", str(report), timeout=300)
    assert analyze.returncode == 0, analyze.stdout + analyze.stderr
    assert list(report.glob("*.png")) and list(report.glob("*.csv")), list(report.iterdir())

    # ---- ros2 bag play: every message of a recorded bag is republished -----------------------------
    bag = sorted(b for b in episode_bags if b.name.startswith("episode_00001"))[-1]
    with next(bag.glob("*.mcap")).open("rb") as f:
        expected = sum(1 for _s, c, _m in make_reader(f).iter_messages() if c.topic == "/sea/force")
    from sea_msgs.msg import ForceStamped

    received: list[int] = []
    lock = threading.Lock()

    def on_force(msg: ForceStamped) -> None:
        with lock:
            received.append(msg.llc_seq)

    # As deep as the player's history: bag play runs at 4x (400 msgs/s), and a reader of depth 10 whose
    # executor stalls for 25 ms on a loaded machine drops samples on its own side (seen once in CI).
    replay_qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    ros_node.create_subscription(ForceStamped, "/sea/force", on_force, replay_qos)
    play = ros2("bag", "play", str(bag), "--delay", "4", "--rate", "4", timeout=180)
    assert play.returncode == 0, play.stdout + play.stderr
    wait_for(lambda: len(received) >= expected, 20, f"all {expected} replayed /sea/force messages")
    assert len(received) == expected


# A line of a ROS log at WARN or above, or a Python traceback or warning.
_BAD_LINE = re.compile(r"\[(WARN|ERROR|FATAL)\]|Traceback|Warning:|warning:")


def test_a_normal_training_run_prints_no_warning_or_error(tmp_path) -> None:
    """`make train ARGS="--episodes 3 --episode-seconds 10"`: start to finish, no WARN or ERROR line."""
    import socket

    with socket.socket() as sock:  # a free port for the console, as --free-ports does for UDP
        sock.bind(("127.0.0.1", 0))
        console_port = sock.getsockname()[1]
    proc = subprocess.run(
        [sys.executable, "-m", "sea_bringup", "train", "--free-ports", "--console-port", str(console_port),
         "--episodes", "3", "--episode-seconds", "10", "--run-dir", str(tmp_path / "run")],
        cwd=WORKSPACE, capture_output=True, text=True, timeout=600)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    assert "bring-up exits with 0" in log
    bad = [line for line in log.splitlines() if _BAD_LINE.search(line)]
    assert bad == [], "\n".join(bad)
