"""Recorder benchmark: its effect on a 100 Hz loop's tick timing, and bag size per 60 s episode.

Usage (after `source install/setup.bash`):
    python bench/bench_recorder.py [--seconds 20] [--repeats 1] [--json out.json]

Part 1 runs a scripted stand (a process publishing the driver's and the agent's topics at
100 Hz on a wall-clock timer) and an echo agent (a process answering each force sample with a
command, like the trainer), first without and then with the recorder node recording every
topic. It reports the stand's tick period (p50/p99/max), the sensor -> command round trip, the
recorder's CPU use, and whether the bag holds every published message.
Part 2 writes synthetic 60 s episodes (every default topic, 100 Hz) through the recorder's bag
logic and reports the bag size with and without zstd chunk compression, and the writer's rate.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

TICK_S = 0.01
STAND_TOPICS = ("/joint_states", "/sea/force", "/sea/joint_derivatives", "/sea_sim/ground_truth",
                "/current_cmd", "/safety/status", "/agent/episode")


def percentile(values: list[float], q: float) -> float:
    """q-th percentile (0..100) by linear interpolation."""
    if not values:
        return float("nan")
    ordered = sorted(values)
    pos = (len(ordered) - 1) * q / 100
    lo = int(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


# ---- the processes of part 1 --------------------------------------------------------------------


def run_stand(seconds: float) -> None:
    """Publish one tick every 10 ms (wall clock) for `seconds`; print the timings as JSON."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from sea_common.qos import COMMAND_QOS, EVENT_QOS, SENSOR_QOS, STATUS_QOS
    from sea_msgs.msg import CurrentCommand, EpisodeEvent, ForceStamped, JointDerivatives, PlantTruth, SafetyStatus

    rclpy.init()
    node = rclpy.create_node("bench_stand")
    pubs = {
        "/joint_states": node.create_publisher(JointState, "/joint_states", SENSOR_QOS),
        "/sea/force": node.create_publisher(ForceStamped, "/sea/force", SENSOR_QOS),
        "/sea/joint_derivatives": node.create_publisher(JointDerivatives, "/sea/joint_derivatives", SENSOR_QOS),
        "/sea_sim/ground_truth": node.create_publisher(PlantTruth, "/sea_sim/ground_truth", SENSOR_QOS),
        "/current_cmd": node.create_publisher(CurrentCommand, "/current_cmd", COMMAND_QOS),
        "/safety/status": node.create_publisher(SafetyStatus, "/safety/status", STATUS_QOS),
        "/agent/episode": node.create_publisher(EpisodeEvent, "/agent/episode", EVENT_QOS),
    }
    sent_at: dict[int, float] = {}
    rtts_ms: list[float] = []
    tick_times: list[float] = []
    counts = dict.fromkeys(pubs, 0)

    def on_command(msg: CurrentCommand) -> None:
        t0 = sent_at.pop(msg.llc_seq, None)
        if t0 is not None:
            rtts_ms.append((time.perf_counter() - t0) * 1e3)

    node.create_subscription(CurrentCommand, "/agent/current_cmd", on_command, COMMAND_QOS)

    def publish(topic: str, msg: Any) -> None:
        pubs[topic].publish(msg)
        counts[topic] += 1

    def event(kind: int) -> None:
        msg = EpisodeEvent(run_id="bench", episode=0, event=kind, trajectory="sine 0.10 Hz", frequency_hz=0.1)
        msg.header.stamp = node.get_clock().now().to_msg()
        publish("/agent/episode", msg)

    # Wait for the echo agent (and the recorder, if running) before the first tick.
    deadline = time.monotonic() + 30
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    while time.monotonic() < deadline and node.count_subscribers("/sea/force") < int(os.environ["BENCH_READERS"]):
        executor.spin_once(timeout_sec=0.05)
    time.sleep(0.5)
    status = SafetyStatus(state=SafetyStatus.STATE_ARMED, state_name="ARMED")
    status.header.stamp = node.get_clock().now().to_msg()
    publish("/safety/status", status)
    event(EpisodeEvent.EVENT_START)
    k = [0]

    def on_tick() -> None:
        now = time.perf_counter()
        tick_times.append(now)
        k[0] += 1
        seq = 4 * k[0]
        stamp = node.get_clock().now().to_msg()
        q = 0.01 * (k[0] % 100)
        joint = JointState(name=["sea_joint"], position=[q], velocity=[0.1])
        force = ForceStamped(llc_seq=seq, force_n=50.0 * q)
        deriv = JointDerivatives(llc_seq=seq, q_dot_rad_s=0.1, q_ddot_rad_s2=0.2)
        truth = PlantTruth(q_true_rad=q, force_true_n=50.0 * q, motor_enabled=True, power_switch_on=True)
        applied = CurrentCommand(llc_seq=seq, source=CurrentCommand.SOURCE_SAFETY, current_a=0.1,
                                 requested_a=0.1, motor_enable=True)
        for msg in (joint, force, deriv, truth, applied):
            msg.header.stamp = stamp
        sent_at[seq] = now
        publish("/sea/force", force)
        publish("/joint_states", joint)
        publish("/sea/joint_derivatives", deriv)
        publish("/sea_sim/ground_truth", truth)
        publish("/current_cmd", applied)

    node.create_timer(TICK_S, on_tick)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    event(EpisodeEvent.EVENT_END)
    settle = time.monotonic() + 1.0
    while time.monotonic() < settle:
        executor.spin_once(timeout_sec=0.05)
    periods_ms = [(b - a) * 1e3 for a, b in itertools.pairwise(tick_times)]
    print(json.dumps({"periods_ms": periods_ms, "rtts_ms": rtts_ms, "published": counts,
                      "lost_commands": len(sent_at)}))
    node.destroy_node()
    rclpy.try_shutdown()


def run_agent() -> None:
    """Answer every force sample with a command and a desired force (what the trainer publishes)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from sea_common.qos import COMMAND_QOS, SENSOR_QOS
    from sea_msgs.msg import CurrentCommand, ForceStamped

    rclpy.init()
    node = rclpy.create_node("bench_agent")
    cmd_pub = node.create_publisher(CurrentCommand, "/agent/current_cmd", COMMAND_QOS)
    desired_pub = node.create_publisher(ForceStamped, "/agent/desired_force", SENSOR_QOS)
    counts = {"/agent/current_cmd": 0, "/agent/desired_force": 0}

    def on_force(msg: ForceStamped) -> None:
        cmd = CurrentCommand(llc_seq=msg.llc_seq, source=CurrentCommand.SOURCE_AGENT, current_a=0.1,
                             requested_a=0.1, motor_enable=True, policy_version=1)
        cmd.header.stamp = msg.header.stamp
        cmd_pub.publish(cmd)
        desired = ForceStamped(llc_seq=msg.llc_seq, force_n=25.0)
        desired.header.stamp = msg.header.stamp
        desired_pub.publish(desired)
        counts["/agent/current_cmd"] += 1
        counts["/agent/desired_force"] += 1

    node.create_subscription(ForceStamped, "/sea/force", on_force, SENSOR_QOS)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print(json.dumps({"published": counts}), flush=True)
        node.destroy_node()
        rclpy.try_shutdown()


# ---- part 1: the loop with and without the recorder --------------------------------------------------


def find_executable(package: str, name: str) -> Path:
    from sea_common.packages import PackageError
    from sea_common.packages import find_executable as installed

    try:
        return installed(package, name)
    except PackageError as exc:
        sys.exit(f"bench_recorder: {exc}: run `make setup` and `source install/setup.bash`")


def one_run(seconds: float, with_recorder: bool, workdir: Path) -> dict[str, Any]:
    import psutil

    from sea_data.bags import bag_info, list_bags, read_messages

    env = {**os.environ, "BENCH_READERS": "2" if with_recorder else "1"}
    me = [sys.executable, str(Path(__file__).resolve())]
    agent = subprocess.Popen([*me, "--role", "agent"], env=env, stdout=subprocess.PIPE, text=True)
    recorder = None
    run_dir = workdir / ("with" if with_recorder else "without")
    if with_recorder:
        recorder = subprocess.Popen([str(find_executable("sea_data", "recorder")), "--ros-args",
                                     "-p", f"run_dir:={run_dir}"], env=env, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL)
    try:
        rec_proc = psutil.Process(recorder.pid) if recorder else None
        cpu0 = sum(rec_proc.cpu_times()[:2]) if rec_proc else 0.0
        stand = subprocess.run([*me, "--role", "stand", "--seconds", str(seconds)], env=env,
                               capture_output=True, text=True, timeout=seconds + 120, check=True)
        result = json.loads(stand.stdout.strip().splitlines()[-1])
        cpu_s = (sum(rec_proc.cpu_times()[:2]) - cpu0) if rec_proc else 0.0
    finally:
        agent.send_signal(signal.SIGINT)
        agent_out, _ = agent.communicate(timeout=30)
        if recorder is not None:
            recorder.send_signal(signal.SIGINT)
            recorder.wait(60)
    result["published"].update(json.loads(agent_out.strip().splitlines()[-1])["published"])
    out: dict[str, Any] = {
        "recorder": with_recorder,
        "ticks": len(result["periods_ms"]) + 1,
        "period_p50_ms": percentile(result["periods_ms"], 50),
        "period_p99_ms": percentile(result["periods_ms"], 99),
        "period_max_ms": max(result["periods_ms"], default=float("nan")),
        "rtt_p50_ms": percentile(result["rtts_ms"], 50),
        "rtt_p99_ms": percentile(result["rtts_ms"], 99),
        "lost_commands": result["lost_commands"],
    }
    if with_recorder:
        info = bag_info(run_dir / "bags" / "episode_00000")
        # Ticks before START and after END are in between_* bags: count every bag of the run.
        recorded: dict[str, int] = {}
        for bag in list_bags(run_dir):
            for topic, n in bag.counts.items():
                recorded[topic] = recorded.get(topic, 0) + n
        published = result["published"]
        missing = {t: n - recorded.get(t, 0) for t, n in published.items() if n != recorded.get(t, 0)}
        # Where the agent's lost commands are: at the start (its publisher not yet matched with
        # the recorder's subscription: discovery) or during the run (DDS overwrote them).
        seqs = sorted(m.llc_seq for b in list_bags(run_dir)
                      for _, _, m in read_messages(b.path, ["/agent/current_cmd"]))
        ticks = len(result["periods_ms"]) + 1
        expected = set(range(4, 4 * ticks + 1, 4))
        lost = sorted(expected - set(seqs))
        first = seqs[0] if seqs else 0
        out["lost_commands_at_start"] = sum(1 for q in lost if q < first)
        out["lost_commands_during_run"] = sum(1 for q in lost if q > first)
        size = sum(p.stat().st_size for p in (run_dir / "bags" / "episode_00000").iterdir())
        out.update({
            "recorder_cpu_pct": 100.0 * cpu_s / seconds,
            "bag_complete": info.complete,
            "episode_bag_messages": info.message_count,
            "recorded_messages": sum(recorded.values()),
            "published_messages": sum(published.values()),
            "missing_by_topic": missing,
            "bag_mb_per_60s": size / 1e6 * 60.0 / (info.duration_ns / 1e9 or seconds),
        })
    return out


# ---- part 2: bag size per 60 s episode, writer rate -------------------------------------------------------


def synthetic_sizes() -> list[dict[str, Any]]:
    from sea_data.bags import KNOWN_TOPICS, EpisodeRecorder, RecorderConfig, bag_info, default_typestore
    # The synthetic episodes are a test fixture of sea_data (src/sea_data/test/synthetic.py).
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src" / "sea_data" / "test"))
    from synthetic import synthetic_episode_messages as episode

    store = default_typestore()
    messages = [(t, bytes(store.serialize_cdr(m, m.__msgtype__))) for t, _, m in episode(0, seconds=60.0)]
    rows = []
    for compression in ("zstd", "none"):
        with tempfile.TemporaryDirectory() as tmp:
            recorder = EpisodeRecorder(RecorderConfig(bags_dir=Path(tmp), topics=dict(KNOWN_TOPICS),
                                                      compression=compression, min_free_mb=0.0))
            t0 = time.perf_counter()
            for topic, data in messages:  # queued first, then drained: the writer's own rate
                recorder.put(topic, data, 0)
            recorder.start()
            recorder.stop(600)
            elapsed = time.perf_counter() - t0
            bag = Path(tmp) / "episode_00000"
            size = sum(p.stat().st_size for p in bag.iterdir())
            rows.append({"compression": compression, "messages": bag_info(bag).message_count,
                         "bag_mb": size / 1e6, "writer_msgs_per_s": len(messages) / elapsed})
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="length of each timed run [s]")
    parser.add_argument("--repeats", type=int, default=1, help="without/with pairs")
    parser.add_argument("--json", type=Path, help="also write the results here")
    parser.add_argument("--role", choices=("stand", "agent"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "stand":
        run_stand(args.seconds)
        return 0
    if args.role == "agent":
        run_agent()
        return 0

    os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(101, 200)))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    print(f"recorder benchmark: {args.seconds:g} s runs, {os.cpu_count()} CPUs, ROS_DOMAIN_ID "
          f"{os.environ['ROS_DOMAIN_ID']}", flush=True)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for with_recorder in (False, True):
                runs.append(one_run(args.seconds, with_recorder, Path(tmp) / f"r{r}"))
                row = runs[-1]
                extra = ""
                if with_recorder:
                    extra = (f"; recorder CPU {row['recorder_cpu_pct']:.1f} %, {row['recorded_messages']}/"
                             f"{row['published_messages']} messages in bags, {row['bag_mb_per_60s']:.2f} MB "
                             "per 60 s of episode")
                    if row["missing_by_topic"]:
                        extra += (f"; not in the bags: {row['missing_by_topic']} (commands lost before the "
                                  f"first recorded: {row['lost_commands_at_start']}, after it: "
                                  f"{row['lost_commands_during_run']})")
                print(f"  {'with   ' if with_recorder else 'without'} recorder: period p50 "
                      f"{row['period_p50_ms']:.2f} ms, p99 {row['period_p99_ms']:.2f} ms, max "
                      f"{row['period_max_ms']:.2f} ms; sensor->command p50 {row['rtt_p50_ms']:.2f} ms, p99 "
                      f"{row['rtt_p99_ms']:.2f} ms{extra}", flush=True)
    sizes = synthetic_sizes()
    for row in sizes:
        print(f"  60 s synthetic episode, {row['compression']}: {row['messages']} messages, "
              f"{row['bag_mb']:.2f} MB; writer {row['writer_msgs_per_s']:.0f} messages/s")
    if args.json:
        args.json.write_text(json.dumps({"loop": runs, "bag_size": sizes}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
