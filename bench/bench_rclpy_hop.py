"""The floor under the graph's speed: one topic hop between two rclpy processes on this machine.

Usage (from the repository root, after ``source install/setup.bash``)::

    python bench/bench_rclpy_hop.py                 # 3 repeats x 3,000 round trips per node set-up
    python bench/bench_rclpy_hop.py --round-trips 10000 --repeats 5 --json bench/results/hop.json

Two processes ping-pong a std_msgs/Header over RELIABLE topics with a SingleThreadedExecutor each,
with the ballast a node of the graph carries (six more subscriptions, three more publishers). A hop
(publish -> DDS -> the other process's executor -> its callback) is half a round trip. Node set-ups:

- ``default``: what the graph's nodes use (parameter services, /rosout, QoS event handlers);
- ``no-events``: without the default QoS-event handlers on the publishers and subscriptions;
- ``lean``: also without parameter services and /rosout;
- ``lean-executor``: the default node set-up, spun by ``sea_common.executor.LeanExecutor`` (what the
  graph's nodes use) instead of rclpy's ``SingleThreadedExecutor``.

One lockstep tick of the training graph crosses three such hops on its critical path (driver ->
agent, agent -> supervisor, supervisor -> driver; sea_sim <-> driver is UDP), each hop carrying up
to three messages (the sensor topics), besides the fan-out to /clock subscribers and the recorder:
with no compute at all the graph cannot run faster than 1 / (3 x hop) ticks per second.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import subprocess
import sys
import time
from pathlib import Path

MODES = ("default", "no-events", "lean", "lean-executor")


def role_main(role: str, mode: str, round_trips: int) -> int:
    import rclpy
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Header

    rclpy.init()
    node_kw = {"start_parameter_services": False, "enable_rosout": False} if mode == "lean" else {}
    node = Node(f"hop_{role}", **node_kw)
    no_events = mode in ("no-events", "lean")
    pub_kw = {"event_callbacks": PublisherEventCallbacks(use_default_callbacks=False)} if no_events else {}
    sub_kw = {"event_callbacks": SubscriptionEventCallbacks(use_default_callbacks=False)} if no_events else {}
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    for i in range(6):
        node.create_subscription(Header, f"/hop_ballast_{role}_{i}", lambda _m: None, qos, **sub_kw)
    for i in range(3):
        node.create_publisher(Header, f"/hop_ballast_out_{role}_{i}", qos, **pub_kw)
    out_topic, in_topic = ("/hop_ping", "/hop_pong") if role == "a" else ("/hop_pong", "/hop_ping")
    pub = node.create_publisher(Header, out_topic, qos, **pub_kw)
    warmup = 100
    state = {"n": 0, "t0": 0.0, "done": False}

    def on_message(msg: Header) -> None:
        state["n"] += 1
        if role == "a":
            if state["n"] == warmup:
                state["t0"] = time.perf_counter()
            elif state["n"] == warmup + round_trips:
                elapsed = time.perf_counter() - state["t0"]
                print(json.dumps({"mode": mode, "round_trip_us": 1e6 * elapsed / round_trips}), flush=True)
                state["done"] = True
                return
        pub.publish(msg)

    node.create_subscription(Header, in_topic, on_message, qos, **sub_kw)
    if mode == "lean-executor":
        from sea_common.executor import LeanExecutor
        executor = LeanExecutor()
    else:
        executor = SingleThreadedExecutor()
    executor.add_node(node)
    if role == "a":
        while pub.get_subscription_count() == 0:
            executor.spin_once(timeout_sec=0.05)
        time.sleep(0.5)  # the other side's subscription matched our publisher too
        pub.publish(Header())
    try:
        while not state["done"]:
            executor.spin_once(timeout_sec=0.5)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def measure(mode: str, round_trips: int) -> float:
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(150, 230)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    me = [sys.executable, str(Path(__file__).resolve()), "--role"]
    pong = subprocess.Popen([*me, "b", "--mode", mode, "--round-trips", str(round_trips)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        ping = subprocess.run([*me, "a", "--mode", mode, "--round-trips", str(round_trips)], env=env,
                              capture_output=True, text=True, timeout=600, check=True)
    finally:
        pong.terminate()
        pong.wait(10)
    return json.loads(ping.stdout.strip().splitlines()[-1])["round_trip_us"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--round-trips", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    ap.add_argument("--json", type=Path)
    ap.add_argument("--role", choices=("a", "b"), help=argparse.SUPPRESS)
    ap.add_argument("--mode", choices=MODES, default="default", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role:
        return role_main(args.role, args.mode, args.round_trips)

    hops: dict[str, list[float]] = {m: [] for m in args.modes}
    for _ in range(args.repeats):  # interleaved, so a change in the machine's load hits every mode
        for mode in args.modes:
            hops[mode].append(measure(mode, args.round_trips) / 2)
    result = {"load_average_1min": os.getloadavg()[0], "round_trips": args.round_trips, "repeats": args.repeats,
              "hop_us": {m: {"median": statistics.median(v), "min": min(v), "max": max(v)} for m, v in hops.items()}}
    for mode, v in result["hop_us"].items():
        ceiling = 1e6 / (3 * v["median"]) / 100
        print(f"{mode:9s}: one hop {v['median']:.0f} us (min {v['min']:.0f}, max {v['max']:.0f}); three hops a "
              f"tick and nothing else: at most {ceiling:.1f}x real time")
    print(f"load average {result['load_average_1min']:.1f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
