"""sea_console's figures on a real-time stand: shutoff latency from the POST, and its cost to the tick period.

    python bench/bench_console.py latency [--repeats 20]
    python bench/bench_console.py jitter [--phase-seconds 15] [--phases 4]

Both run sea_sim in `realtime` clock mode (the wall clock, like the real stand) with sea_driver,
sea_safety and the scripted agent at 0.1 A.
- latency: POST /api/shutoff (what the page's button sends), then the first /sea_sim/ground_truth
  sample (100 Hz, stamped with the wall clock in real time) whose LLC setpoint is zero and whose motor
  current is under 5 mA; re-arm through the API and repeat. Resolution: one truth sample (10 ms).
- jitter: the period of /sea/force stamps (driver's arrival time of each tick) and of /current_cmd
  stamps (when the supervisor answered), in phases alternating without and with the console
  (with one WebSocket client reading every frame, as a browser would). Ratios and percentiles.
The graph-speed cost in lockstep is `python bench/bench_train_speed.py --console` against the same
without the flag.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "config"
TOKEN = "bench-console-token-0123456789"


def exe(package: str, name: str) -> str:
    from sea_common.packages import PackageError, find_executable

    try:
        return str(find_executable(package, name))
    except PackageError as exc:
        sys.exit(f"{exc}: run `make setup` and `source install/setup.bash`")


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Graph:
    """The real-time stand as processes, and the console on demand."""

    def __init__(self, work: Path, env: dict[str, str]) -> None:
        self.work, self.env = work, env
        wall = ["-p", "use_sim_time:=false"]
        # UDP ports of our own: another stand on this machine may hold the configured ones.
        llc, local = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
        self.procs = [
            self._start("sim", [exe("sea_sim", "sim"), "--ros-args", "--params-file", str(CONFIG / "sim.yaml"),
                                "-p", "clock_mode:=realtime", "-p", f"port:={llc}", "-p", f"driver_port:={local}",
                                *wall]),
            self._start("driver", [exe("sea_driver", "driver"), "--ros-args", "--params-file",
                                   str(CONFIG / "driver.yaml"), "-p", f"llc_port:={llc}", "-p", f"local_port:={local}",
                                   *wall]),
            self._start("safety", [exe("sea_safety", "supervisor"), "--ros-args", "--params-file",
                                   str(CONFIG / "safety.yaml"), *wall]),
            self._start("agent", [exe("sea_bringup", "scripted_agent"), "--ros-args", "-p", "current_a:=0.1", *wall]),
        ]
        self.console: subprocess.Popen | None = None
        self.port = free_port()

    def _start(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> subprocess.Popen:
        return subprocess.Popen(argv, stdout=(self.work / f"{name}.log").open("ab"), stderr=subprocess.STDOUT,
                                start_new_session=True, env=env or self.env)

    def start_console(self) -> None:
        self.console = self._start("console", [exe("sea_console", "console"), "--port", str(self.port),
                                               "--foxglove-port", str(free_port()), "--ros-args", "-p",
                                               "use_sim_time:=false"], env={**self.env, "SEA_CONSOLE_TOKEN": TOKEN})
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                self.request("GET", "/api/status")
                return
            except OSError:
                time.sleep(0.2)
        sys.exit(f"the console did not answer in 30 s (log: {self.work / 'console.log'})")

    def snapshot_services(self) -> dict[str, bool]:
        import websockets.sync.client as ws_client

        with ws_client.connect(f"ws://127.0.0.1:{self.port}/ws") as ws:
            ws.send(json.dumps({"token": TOKEN}))
            services = json.loads(ws.recv(timeout=5)).get("services") or {}
        return {k: v for k, v in services.items() if k != "estop_switch"} or {"none": False}

    def stop_console(self) -> None:
        if self.console is not None:
            stop([self.console])
            self.console = None

    def request(self, method: str, path: str, body: dict | None = None) -> dict:
        data = json.dumps(body).encode() if body is not None else None
        req = urllib.request.Request(f"http://127.0.0.1:{self.port}{path}", data=data, method=method,
                                     headers={"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=10) as answer:
                return json.loads(answer.read())
        except urllib.error.HTTPError as exc:
            return json.loads(exc.read())

    def stop(self) -> None:
        self.stop_console()
        stop(self.procs)


def stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    for p in procs:
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)


class Probe:
    """A node that keeps the plant's ground truth, the status and the stamps of the tick topics."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        from sea_msgs.msg import CurrentCommand, ForceStamped, PlantTruth, SafetyStatus

        rclpy.init()
        self.node = rclpy.create_node(f"bench_console_{os.getpid()}")
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.lock = threading.Lock()
        self.truth: list[tuple[float, float, float]] = []  # stamp, commanded, motor current
        self.state = ""
        self.force_stamps: list[float] = []
        self.cmd_stamps: list[float] = []
        self.node.create_subscription(PlantTruth, "/sea_sim/ground_truth", self._on_truth, qos)
        self.node.create_subscription(SafetyStatus, "/safety/status", self._on_status, latched)
        self.node.create_subscription(ForceStamped, "/sea/force", lambda m: self.force_stamps.append(_s(m)), qos)
        self.node.create_subscription(CurrentCommand, "/current_cmd", lambda m: self.cmd_stamps.append(_s(m)), qos)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()

    def _on_truth(self, m) -> None:
        with self.lock:
            self.truth.append((_s(m), m.commanded_current_a, m.motor_current_a))
            del self.truth[:-2000]

    def _on_status(self, m) -> None:
        self.state = m.state_name

    def wait(self, predicate, what: str, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                sys.exit(f"timed out waiting for {what}")
            time.sleep(0.005)

    def first_zero_after(self, t_s: float) -> tuple[float, float] | None:
        """Stamps of the first truth samples after t_s with the setpoint zero, and the motor under 5 mA."""
        with self.lock:
            setpoint = next((s for s, c, _ in self.truth if s > t_s and c == 0.0), None)
            motor = next((s for s, c, i in self.truth if s > t_s and c == 0.0 and abs(i) < 0.005), None)
        return None if setpoint is None or motor is None else (setpoint, motor)

    def applying(self, current_a: float) -> bool:
        with self.lock:
            return bool(self.truth) and abs(self.truth[-1][2] - current_a) < 0.02


def _s(m) -> float:
    return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def latency(graph: Graph, probe: Probe, repeats: int) -> dict:
    graph.start_console()
    probe.wait(lambda: probe.state == "ARMED" and probe.applying(0.1), "ARMED with 0.1 A applied")
    # Not timed: the console's clients discover the services (a shutoff before that waits for them).
    probe.wait(lambda: all(graph.snapshot_services().values()), "the console to see the services")
    setpoint_ms, motor_ms = [], []
    for _ in range(repeats):
        t_post = time.time()
        answer = graph.request("POST", "/api/shutoff")
        assert answer.get("success"), answer
        probe.wait(lambda t_post=t_post: probe.first_zero_after(t_post) is not None, "zero current after the shutoff")
        s, m = probe.first_zero_after(t_post)  # type: ignore[misc]
        setpoint_ms.append((s - t_post) * 1e3)
        motor_ms.append((m - t_post) * 1e3)
        probe.wait(lambda: probe.state == "SHUTOFF", "SHUTOFF")
        answer = graph.request("POST", "/api/rearm", {"area_clear": True, "encoder_recalibrated": True})
        assert answer.get("success"), answer
        probe.wait(lambda: probe.state == "ARMED" and probe.applying(0.1), "0.1 A again after the re-arm")
        time.sleep(random.uniform(0.2, 0.5))  # a random phase against the 10 ms tick
    return {"repeats": repeats,
            "post_to_llc_setpoint_zero_ms": {"p50": statistics.median(setpoint_ms), "max": max(setpoint_ms)},
            "post_to_motor_current_under_5mA_ms": {"p50": statistics.median(motor_ms), "max": max(motor_ms)},
            "samples_ms": [round(v, 1) for v in motor_ms]}


def jitter(graph: Graph, probe: Probe, phase_s: float, phases: int) -> dict:
    import websockets.sync.client as ws_client

    probe.wait(lambda: probe.state == "ARMED", "ARMED")
    results: dict[str, dict[str, list[float]]] = {"without": {"force": [], "cmd": []},
                                                  "with": {"force": [], "cmd": []}}
    per_phase: list[dict] = []
    for k in range(phases):
        label = "with" if k % 2 else "without"
        reader_stop = threading.Event()
        if label == "with":
            graph.start_console()

            def read(reader_stop: threading.Event = reader_stop) -> None:
                with contextlib.suppress(Exception), ws_client.connect(f"ws://127.0.0.1:{graph.port}/ws") as ws:
                    ws.send(json.dumps({"token": TOKEN}))
                    while not reader_stop.is_set():
                        ws.recv(timeout=5)  # ends when the console stops (closed: suppressed)

            threading.Thread(target=read, daemon=True).start()
        time.sleep(2.0)  # settle: discovery of the new participant
        f0, c0 = len(probe.force_stamps), len(probe.cmd_stamps)
        time.sleep(phase_s)
        force, cmd = probe.force_stamps[f0:], probe.cmd_stamps[c0:]
        force_ms = [(b - a) * 1e3 for a, b in itertools.pairwise(force)]
        cmd_ms = [(b - a) * 1e3 for a, b in itertools.pairwise(cmd)]
        results[label]["force"] += force_ms
        results[label]["cmd"] += cmd_ms
        if force_ms and cmd_ms:
            worst = max(range(len(cmd_ms)), key=cmd_ms.__getitem__)
            per_phase.append({"phase": k, "console": label, "force_max_ms": round(max(force_ms), 2),
                              "cmd_max_ms": round(cmd_ms[worst], 2),
                              "cmd_max_at_s": round(cmd[worst] - cmd[0], 2), "load_average": os.getloadavg()[0]})
            print(f"phase {k} ({label} console): max period force {max(force_ms):.1f} ms, cmd {cmd_ms[worst]:.1f} ms "
                  f"at {cmd[worst] - cmd[0]:.1f} s into the phase; load {os.getloadavg()[0]:.1f}", flush=True)
        reader_stop.set()
        graph.stop_console()
    out: dict = {"phases": per_phase}
    for label, series in results.items():
        out[label] = {name: {"n": len(v), "p50": statistics.median(v), "p99": pct(v, 0.99), "p999": pct(v, 0.999),
                             "max": max(v)} for name, v in series.items() if v}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("latency", "jitter"))
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--phase-seconds", type=float, default=15.0)
    ap.add_argument("--phases", type=int, default=4)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    os.environ.update(ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID", str(random.randint(120, 200))),
                      ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    work = Path(tempfile.mkdtemp(prefix="sea-console-bench-"))
    graph = Graph(work, dict(os.environ))
    try:
        probe = Probe()
        if args.what == "latency":
            result = latency(graph, probe, args.repeats)
            print(f"shutoff latency, POST /api/shutoff -> LLC setpoint zero: p50 "
                  f"{result['post_to_llc_setpoint_zero_ms']['p50']:.1f} ms, max "
                  f"{result['post_to_llc_setpoint_zero_ms']['max']:.1f} ms; -> motor current < 5 mA: p50 "
                  f"{result['post_to_motor_current_under_5mA_ms']['p50']:.1f} ms, max "
                  f"{result['post_to_motor_current_under_5mA_ms']['max']:.1f} ms ({args.repeats} repeats, "
                  "real time, 10 ms resolution)")
        else:
            result = jitter(graph, probe, args.phase_seconds, args.phases)
            for label, series in result.items():
                if label == "phases":
                    continue
                for name, st in series.items():
                    print(f"{label:7s} console, {name:5s} period: p50 {st['p50']:.2f} ms, p99 {st['p99']:.2f}, "
                          f"p99.9 {st['p999']:.2f}, max {st['max']:.2f} ms (n={st['n']})")
        result["load_average_1min"] = os.getloadavg()[0]
        print(f"load average {result['load_average_1min']:.1f}; logs in {work}")
        if args.json:
            args.json.write_text(json.dumps(result, indent=2))
    finally:
        graph.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
