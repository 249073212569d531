"""sea_console's figures: shutoff latency from the POST or a tap in a browser, and its cost to the graph.

    python bench/bench_console.py latency [--via api|browser] [--repeats 20]
    python bench/bench_console.py jitter [--phase-seconds 15] [--phases 4]
    python bench/bench_console.py speed [--phase-seconds 20] [--phases 8]

sea_sim with sea_driver, sea_safety and the scripted agent at 0.1 A; `realtime` clock mode (the wall
clock, like the real stand) for latency and jitter, `lockstep` for speed.
- latency: the shutoff, then the first /sea_sim/ground_truth sample (100 Hz, stamped with the wall
  clock in real time) whose LLC setpoint is zero and whose motor current is under 5 mA; re-arm
  through the API and repeat. Resolution: one truth sample (10 ms). `--via api` (default) times from
  just before POST /api/shutoff (what the page's button sends); `--via browser` taps the button in
  headless Chromium (Debian's, at a phone's width) and times from the page's own click handler
  (`performance.timeOrigin + performance.now()`, taken in the capture phase, before the button's
  handler sends the POST), and also from just before Selenium's click.
- jitter: the period of /sea/force stamps (driver's arrival time of each tick) and of /current_cmd
  stamps (when the supervisor answered), in phases without and with the console (with one WebSocket
  client reading every frame, as a browser would), ordered without, with, with, without, ...
  Ratios and percentiles.
- speed: the lockstep graph's speed (simulated seconds per wall second, from sea_sim's /diagnostics
  LLC time), in phases without and with the console and a reader as above, in the same order, and
  the console's own CPU. (`python bench/bench_train_speed.py [--console]` is the same with the trainer.)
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

    def __init__(self, work: Path, env: dict[str, str], lockstep: bool = False) -> None:
        self.work, self.env, self.lockstep = work, env, lockstep
        wall = ["-p", f"use_sim_time:={str(lockstep).lower()}"]
        # UDP ports of our own: another stand on this machine may hold the configured ones.
        llc, local = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
        self.procs = [
            self._start("sim", [exe("sea_sim", "sim"), "--ros-args", "--params-file", str(CONFIG / "sim.yaml"),
                                "-p", f"clock_mode:={'lockstep' if lockstep else 'realtime'}", "-p", f"port:={llc}",
                                "-p", f"driver_port:={local}", *wall]),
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
                                               f"use_sim_time:={str(self.lockstep).lower()}"],
                                      env={**self.env, "SEA_CONSOLE_TOKEN": TOKEN})
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                self.request("GET", "/api/status")
                return
            except OSError:
                time.sleep(0.2)
        sys.exit(f"the console did not answer in 30 s (log: {self.work / 'console.log'})")

    def read_frames(self, stop: threading.Event, first: threading.Event) -> None:
        """In a thread: one WebSocket client reading every frame, as an open browser tab would."""
        import websockets.sync.client as ws_client

        def read() -> None:
            with contextlib.suppress(Exception), ws_client.connect(f"ws://127.0.0.1:{self.port}/ws") as ws:
                ws.send(json.dumps({"token": TOKEN}))
                while not stop.is_set():
                    ws.recv(timeout=5)  # ends when the console stops (closed: suppressed)
                    first.set()

        threading.Thread(target=read, daemon=True).start()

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

    def __init__(self, ticks: bool = True) -> None:
        """ticks=False: only the status and /diagnostics (a 100 Hz reader would load the lockstep graph)."""
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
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
        self.sim_clock: list[tuple[float, float]] = []  # (wall monotonic at receipt, LLC time) from sea_sim
        self.node.create_subscription(SafetyStatus, "/safety/status", self._on_status, latched)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, qos)
        if ticks:
            self.node.create_subscription(PlantTruth, "/sea_sim/ground_truth", self._on_truth, qos)
            self.node.create_subscription(ForceStamped, "/sea/force", lambda m: self.force_stamps.append(_s(m)), qos)
            self.node.create_subscription(CurrentCommand, "/current_cmd", lambda m: self.cmd_stamps.append(_s(m)),
                                          qos)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()

    def _on_truth(self, m) -> None:
        with self.lock:
            self.truth.append((_s(m), m.commanded_current_a, m.motor_current_a))
            del self.truth[:-2000]

    def _on_status(self, m) -> None:
        self.state = m.state_name

    def _on_diagnostics(self, m) -> None:
        for status in m.status:
            if status.hardware_id == "sea_sim":
                values = {kv.key: kv.value for kv in status.values}
                self.sim_clock.append((time.monotonic(), float(values["llc_time_s"])))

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


def phase_label(k: int) -> str:
    """Phases in the order without, with, with, without, ...: a load that drifts through the run
    (this machine is shared) weighs on both conditions alike, not on whichever comes second."""
    return "with" if k % 4 in (1, 2) else "without"


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


# In the page: the click's time on the wall clock (the truth stamps' clock), in the capture phase,
# that is before the button's own handler sends POST /api/shutoff.
RECORD_TAPS_JS = """window.seaTapsMs = [];
document.addEventListener("click", (event) => {
  if (event.target.id === "shutoff") window.seaTapsMs.push(performance.timeOrigin + performance.now());
}, true);"""


class PageTapper:
    """The console's page in headless Chromium at a phone's width; tap() taps REMOTE SHUTOFF."""

    def __init__(self, graph: Graph, probe: Probe) -> None:
        from sea_console.browser import BrowserMissingError, open_phone_browser

        try:
            self.browser = open_phone_browser(900)
        except BrowserMissingError as exc:
            sys.exit(str(exc))
        self.probe = probe
        self.browser.get(f"http://127.0.0.1:{graph.port}/#token={TOKEN}")
        self.wait_state("ARMED")
        self.browser.execute_script(RECORD_TAPS_JS)

    def wait_state(self, name: str) -> None:
        self.probe.wait(lambda: self.browser.find_element("id", "state-name").text == name, f"the page to show {name}")

    def tap(self) -> tuple[float, float]:
        """Wall-clock seconds of the tap in the page, and of just before Selenium was asked to click."""
        taps = self.browser.execute_script("return window.seaTapsMs.length")
        button = self.browser.find_element("id", "shutoff")
        before_s = time.time()
        button.click()
        page_ms = self.browser.execute_script("return window.seaTapsMs[arguments[0]]", taps)
        if page_ms is None:
            sys.exit("the page recorded no tap on the shutoff button")
        return page_ms / 1e3, before_s

    def close(self) -> None:
        self.browser.quit()


def latency(graph: Graph, probe: Probe, repeats: int, via: str) -> dict:
    graph.start_console()
    probe.wait(lambda: probe.state == "ARMED" and probe.applying(0.1), "ARMED with 0.1 A applied")
    # Not timed: the console's clients discover the services (a shutoff before that waits for them).
    probe.wait(lambda: all(graph.snapshot_services().values()), "the console to see the services")
    page = PageTapper(graph, probe) if via == "browser" else None
    setpoint_ms, motor_ms, selenium_ms = [], [], []
    try:
        for _ in range(repeats):
            if page is None:
                t0 = time.time()
                answer = graph.request("POST", "/api/shutoff")
                assert answer.get("success"), answer
            else:
                t0, before_click = page.tap()
                selenium_ms.append((t0 - before_click) * 1e3)
            probe.wait(lambda t0=t0: probe.first_zero_after(t0) is not None, "zero current after the shutoff")
            s, m = probe.first_zero_after(t0)  # type: ignore[misc]
            setpoint_ms.append((s - t0) * 1e3)
            motor_ms.append((m - t0) * 1e3)
            probe.wait(lambda: probe.state == "SHUTOFF", "SHUTOFF")
            answer = graph.request("POST", "/api/rearm", {"area_clear": True, "encoder_recalibrated": True})
            assert answer.get("success"), answer
            probe.wait(lambda: probe.state == "ARMED" and probe.applying(0.1), "0.1 A again after the re-arm")
            if page is not None:
                page.wait_state("ARMED")  # the next tap is on a page that has seen the re-arm
            time.sleep(random.uniform(0.2, 0.5))  # a random phase against the 10 ms tick
    finally:
        if page is not None:
            page.close()
    start = "tap_in_page" if page is not None else "post"
    out = {"repeats": repeats, "via": via,
           f"{start}_to_llc_setpoint_zero_ms": {"p50": statistics.median(setpoint_ms), "max": max(setpoint_ms)},
           f"{start}_to_motor_current_under_5mA_ms": {"p50": statistics.median(motor_ms), "max": max(motor_ms)},
           "samples_ms": [round(v, 1) for v in motor_ms]}
    if selenium_ms:
        # How long Selenium's click took to reach the page: add it for "from the click command".
        out["selenium_click_to_page_handler_ms"] = {"p50": statistics.median(selenium_ms), "min": min(selenium_ms),
                                                    "max": max(selenium_ms)}
    return out


def speed(graph: Graph, probe: Probe, phase_s: float, phases: int) -> dict:
    import psutil

    probe.wait(lambda: probe.state == "ARMED", "ARMED")
    per_phase: list[dict] = []
    for k in range(phases):
        label = phase_label(k)
        reader_stop, first_frame = threading.Event(), threading.Event()
        cpu = None
        if label == "with":
            graph.start_console()
            graph.read_frames(reader_stop, first_frame)
            probe.wait(first_frame.is_set, "the reader's first frame")
            cpu = psutil.Process(graph.console.pid)  # type: ignore[union-attr]
            cpu_start = sum(cpu.cpu_times()[:2])
        n0 = len(probe.sim_clock)
        probe.wait(lambda n0=n0: len(probe.sim_clock) > n0, "a fresh LLC time from sea_sim")
        time.sleep(phase_s)  # the measurement window itself
        (w0, t0), (w1, t1) = probe.sim_clock[n0], probe.sim_clock[-1]
        row = {"phase": k, "console": label, "speed_x_realtime": (t1 - t0) / (w1 - w0),
               "load_average": os.getloadavg()[0]}
        if cpu is not None:
            row["console_cpu_cores"] = (sum(cpu.cpu_times()[:2]) - cpu_start) / (w1 - w0)
        per_phase.append(row)
        print(f"phase {k} ({label} console): {row['speed_x_realtime']:.2f}x real time"
              + (f", console {row['console_cpu_cores']:.3f} cores" if cpu is not None else "")
              + f"; load {row['load_average']:.1f}", flush=True)
        reader_stop.set()
        graph.stop_console()
    med = {label: statistics.median(r["speed_x_realtime"] for r in per_phase if r["console"] == label)
           for label in ("without", "with")}
    # Each block of four (without, with, with, without) compared within itself: the drift of the load cancels.
    blocks = []
    for i in range(0, len(per_phase) - 3, 4):
        block = per_phase[i:i + 4]
        mean = {label: statistics.fmean(r["speed_x_realtime"] for r in block if r["console"] == label)
                for label in ("without", "with")}
        blocks.append(mean["with"] / mean["without"])
    return {"phases": per_phase, "speed_x_realtime_median": med, "with_over_without": med["with"] / med["without"],
            "with_over_without_per_block": blocks,
            "console_cpu_cores_median": statistics.median(r["console_cpu_cores"] for r in per_phase
                                                          if "console_cpu_cores" in r)}


def jitter(graph: Graph, probe: Probe, phase_s: float, phases: int) -> dict:
    probe.wait(lambda: probe.state == "ARMED", "ARMED")
    results: dict[str, dict[str, list[float]]] = {"without": {"force": [], "cmd": []},
                                                  "with": {"force": [], "cmd": []}}
    per_phase: list[dict] = []
    for k in range(phases):
        label = phase_label(k)
        reader_stop = threading.Event()
        if label == "with":
            graph.start_console()
            graph.read_frames(reader_stop, threading.Event())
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
    ap.add_argument("what", choices=("latency", "jitter", "speed"))
    ap.add_argument("--via", choices=("api", "browser"), default="api",
                    help="latency: POST /api/shutoff, or a tap on the page's button in headless Chromium")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--phase-seconds", type=float, default=None, help="jitter: 15 by default; speed: 20")
    ap.add_argument("--phases", type=int, default=None, help="jitter: 4 by default; speed: 8")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    os.environ.update(ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID", str(random.randint(120, 200))),
                      ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    work = Path(tempfile.mkdtemp(prefix="sea-console-bench-"))
    graph = Graph(work, dict(os.environ), lockstep=args.what == "speed")
    try:
        probe = Probe(ticks=args.what != "speed")
        if args.what == "latency":
            result = latency(graph, probe, args.repeats, args.via)
            start = "tap_in_page" if args.via == "browser" else "post"
            what = "tap in the browser (page's click handler)" if args.via == "browser" else "POST /api/shutoff"
            setpoint = result[f"{start}_to_llc_setpoint_zero_ms"]
            motor = result[f"{start}_to_motor_current_under_5mA_ms"]
            print(f"shutoff latency, {what} -> LLC setpoint zero: p50 {setpoint['p50']:.1f} ms, max "
                  f"{setpoint['max']:.1f} ms; -> motor current < 5 mA: p50 {motor['p50']:.1f} ms, max "
                  f"{motor['max']:.1f} ms ({args.repeats} repeats, real time, 10 ms resolution)")
            if "selenium_click_to_page_handler_ms" in result:
                click = result["selenium_click_to_page_handler_ms"]
                print(f"Selenium's click -> the page's handler: p50 {click['p50']:.1f} ms, min {click['min']:.1f}, "
                      f"max {click['max']:.1f} ms (add it for the time from just before the click command)")
        elif args.what == "jitter":
            result = jitter(graph, probe, args.phase_seconds or 15.0, args.phases or 4)
            for label, series in result.items():
                if label == "phases":
                    continue
                for name, st in series.items():
                    print(f"{label:7s} console, {name:5s} period: p50 {st['p50']:.2f} ms, p99 {st['p99']:.2f}, "
                          f"p99.9 {st['p999']:.2f}, max {st['max']:.2f} ms (n={st['n']})")
        else:
            result = speed(graph, probe, args.phase_seconds or 20.0, args.phases or 8)
            med = result["speed_x_realtime_median"]
            print(f"lockstep graph speed, median of phases: without the console {med['without']:.2f}x, with it "
                  f"{med['with']:.2f}x real time (with / without {result['with_over_without']:.3f}; per block of "
                  f"four: {', '.join(f'{b:.3f}' for b in result['with_over_without_per_block'])}); the console's "
                  f"CPU {result['console_cpu_cores_median']:.3f} cores")
        result["load_average_1min"] = os.getloadavg()[0]
        print(f"load average {result['load_average_1min']:.1f}; logs in {work}")
        if args.json:
            args.json.write_text(json.dumps(result, indent=2))
    finally:
        graph.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
