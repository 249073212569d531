"""The safety path's timing on the real graph: tick period, driver latency, remote shutoff and e-stop reaction.

Usage (from the repository root, after ``source install/setup.bash``)::

    python bench/bench_graph.py --duration 300 --json bench/results/graph.json   # the issue's 5 minutes
    python bench/bench_graph.py --duration 20                                    # a smoke run
    python bench/bench_graph.py --duration 300 --realtime-priority 0             # normal scheduling

What runs: sea_sim in realtime (the stand's behaviour, 400 Hz paced by the wall clock), sea_driver,
sea_safety and the scripted agent (``ros2 run sea_bringup scripted_agent``, a 0.15 A sine), each its own
process, with ``--load-procs`` CPU-heavy processes beside them (``--load torch``: single-threaded
512x512 matmuls, as the learner will be). Between sea_sim and the driver sits a UDP proxy process
that timestamps every datagram on the wire (time.monotonic, system-wide), so the LLC's view is
measured, not inferred. Phases:

1. ``--duration`` seconds of normal running, with ``--shutoff-trials`` remote shutoffs spread over
   it (each followed by a re-arm):
   - tick period of /sea/force at a subscriber (p50/p99/max) and missed ticks (llc_seq gaps);
   - tick datagram in -> its command datagram out: the driver's own measurement (from /diagnostics,
     arrival at its socket to sendto) and the wire's (proxy: state out -> command back, which adds
     the proxy's two hops), ARMED ticks only;
   - /remote_shutoff called -> the first zero-current, motor-disabled command datagram reaching the
     LLC (proxy).
2. ``--estop-trials`` software e-stops: sea_safety restarted with estop_q_rad 0.30 (below the LLC's
   0.35, so the software layer acts first) and no boundary, the agent pushing 0.75 A: first state
   datagram beyond 0.30 rad -> first zero command (ms, and in LLC cycles).
3. ``--estop-trials`` LLC e-stops: sea_safety's mirror switched off: first state datagram beyond
   0.35 rad -> first datagram with ESTOP_LATCHED and the first with the current at zero (LLC cycles).
4. ``--lockstep-s`` seconds of the same graph in lockstep (simulated time): how many times faster
   than real time it runs, and the driver's latency there.

Timing on a shared machine is noisy; the machine's load average is in the results.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import multiprocessing as mp
import os
import pickle
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

STATE_SIZE, COMMAND_SIZE = 64, 40
CMD_ENABLE = 1
STATUS_ESTOP_LATCHED = 1 << 1
TORCH_LOAD = ("import torch\ntorch.set_num_threads(1)\na = torch.randn(512, 512)\n"
              "while True:\n    a = torch.tanh(a @ a)\n")
SPIN_LOAD = "while True:\n    pass\n"


# ---- the wire: a timestamping UDP proxy between sea_sim and the driver -----------------------------
def proxy_main(listen_states: int, listen_commands: int, driver_port: int, sim_port: int,
               stop: mp.synchronize.Event, out_path: str, fifo: int) -> None:
    """Forward sim -> driver and driver -> sim, recording (t, seq, q, current, flags) of each datagram.

    It stands for the wire, so it runs at the graph's priority: a proxy that stalls would deliver
    datagrams in bursts (or drop them from a full socket buffer) and distort what is measured.
    """
    if fifo:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo))
    from_sim = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    from_sim.bind(("127.0.0.1", listen_states))
    from_driver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    from_driver.bind(("127.0.0.1", listen_commands))
    to_driver, to_sim = ("127.0.0.1", driver_port), ("127.0.0.1", sim_port)
    states: list[tuple] = []
    commands: list[tuple] = []
    mono = time.monotonic
    state_fields = struct.Struct("<8xI12xd16xdI")  # seq, q_joint_rad, current_a, status_flags
    command_fields = struct.Struct("<12xIdI")  # ack_state_seq, current_a, flags
    while not stop.is_set():
        ready, _, _ = select.select([from_sim, from_driver], [], [], 0.1)
        for sock in ready:
            data = sock.recv(4096)
            t = mono()
            if sock is from_sim:
                from_driver.sendto(data, to_driver)
                if len(data) == STATE_SIZE:
                    states.append((t, *state_fields.unpack_from(data)))
            else:
                from_sim.sendto(data, to_sim)
                if len(data) == COMMAND_SIZE:
                    commands.append((t, *command_fields.unpack_from(data)))
    with open(out_path, "wb") as f:
        pickle.dump({"states": states, "commands": commands}, f)


# ---- processes --------------------------------------------------------------------------------------
def executable(package: str, name: str) -> str:
    from sea_common.packages import PackageError, find_executable

    try:
        return str(find_executable(package, name))
    except PackageError as exc:
        sys.exit(f"{exc}: run `make setup` and `source install/setup.bash`")


def ros_args(params: dict[str, object]) -> list[str]:
    out = ["--ros-args"]
    for key, value in params.items():
        out += ["-p", f"{key}:={str(value).lower() if isinstance(value, bool) else value}"]
    return out


@dataclass
class Graph:
    """The processes of one graph, started and stopped together."""

    log_dir: Path
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)

    def start(self, name: str, argv: list[str], fifo: int = 0) -> None:
        log = open(self.log_dir / f"{name}.log", "ab")  # noqa: SIM115 - owned by the process

        def scheduling() -> None:
            # Runs in the child before exec: every thread it starts later inherits the policy.
            if fifo:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo))

        self.procs[name] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                            start_new_session=True, preexec_fn=scheduling)

    def stop(self, name: str) -> None:
        proc = self.procs.pop(name, None)
        if proc is None or proc.poll() is not None:
            return
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)

    def stop_all(self) -> None:
        for name in reversed(list(self.procs)):
            self.stop(name)


# ---- the bench's own node ---------------------------------------------------------------------------
class Probe:
    """Subscriptions, service clients and the agent's setpoint, spinning in a thread."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Float64
        from std_srvs.srv import Trigger

        from sea_common.qos import STATUS_QOS
        from sea_msgs.msg import ForceStamped, PlantTruth, SafetyStatus
        from sea_msgs.srv import Rearm

        rclpy.init()
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.node = rclpy.create_node("bench_graph")
        self.force: list[tuple[float, int]] = []  # (monotonic arrival, llc_seq)
        self.truth: list = []
        self.status: list = []
        self.driver_diag: dict[str, str] = {}
        self.sim_diag: dict[str, str] = {}
        self.recording = False
        self.node.create_subscription(ForceStamped, "/sea/force", self._on_force, deep)
        self.node.create_subscription(PlantTruth, "/sea_sim/ground_truth", self._on_truth, deep)
        self.node.create_subscription(SafetyStatus, "/safety/status", self.status.append, STATUS_QOS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)
        self.setpoint = self.node.create_publisher(Float64, "/scripted_agent/current_a", 10)
        self.shutoff = self.node.create_client(Trigger, "/remote_shutoff")
        self.rearm_client = self.node.create_client(Rearm, "/safety/rearm")
        self._types = (Float64, Trigger, Rearm)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    def _on_force(self, msg) -> None:
        if self.recording:
            self.force.append((time.monotonic(), msg.llc_seq))

    def _on_truth(self, msg) -> None:
        self.truth.append(msg)
        del self.truth[:-2000]

    def _on_diag(self, msg) -> None:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if status.name == "sea_driver: LLC link":
                self.driver_diag = values
            elif status.name.startswith("sea_sim"):
                self.sim_diag.update(values)

    def state_name(self) -> str:
        return self.status[-1].state_name if self.status else ""

    def q_rad(self) -> float:
        return self.truth[-1].q_measured_rad if self.truth else math.nan

    def sim_time_s(self) -> float:
        if not self.truth:
            return 0.0
        stamp = self.truth[-1].header.stamp
        return stamp.sec + stamp.nanosec * 1e-9

    def set_current(self, current_a: float) -> None:
        self.setpoint.publish(self._types[0](data=current_a))

    def call(self, client, request, timeout_s: float = 10.0):
        future = client.call_async(request)
        wait(future.done, timeout_s, f"{client.srv_name} to answer")
        return future.result()

    def call_shutoff(self):
        return self.call(self.shutoff, self._types[1].Request())

    def rearm(self, encoder_recalibrated: bool = True):
        request = self._types[2].Request(area_clear=True, encoder_recalibrated=encoder_recalibrated,
                                         operator_note="bench_graph")
        return self.call(self.rearm_client, request)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=2.0)
        self._thread.join(2.0)  # a spin thread still inside rclpy at exit aborts the interpreter
        self.node.destroy_node()
        rclpy.try_shutdown()


def wait(predicate: Callable[[], object], timeout_s: float, what: str, poll_s: float = 0.005) -> object:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll_s)
    raise TimeoutError(f"timed out after {timeout_s} s waiting for {what}")


# ---- statistics -------------------------------------------------------------------------------------
def summary_ms(values_s: list[float]) -> dict[str, float]:
    if not values_s:
        return {"n": 0}
    v = sorted(values_s)

    def pct(p: float) -> float:
        return v[min(len(v) - 1, max(0, math.ceil(p / 100 * len(v)) - 1))] * 1e3

    return {"n": len(v), "p50_ms": round(pct(50), 3), "p99_ms": round(pct(99), 3),
            "max_ms": round(v[-1] * 1e3, 3), "mean_ms": round(sum(v) / len(v) * 1e3, 3)}


def tick_stats(force: list[tuple[float, int]]) -> dict[str, object]:
    periods, missed = [], 0
    for (t0, s0), (t1, s1) in itertools.pairwise(force):
        gap = (s1 - s0) % (1 << 32)
        if gap == 4:
            periods.append(t1 - t0)
        elif 0 < gap < 1 << 31:
            missed += gap // 4 - 1
    return {"ticks": len(force), "missed_ticks": missed, "period": summary_ms(periods)}


def wire_latency(wire: dict, windows: list[tuple[float, float]]) -> list[float]:
    """Tick state datagram leaving the LLC -> the first command answering it, outside the windows."""
    first_cmd: dict[int, float] = {}
    for t, ack, _current, flags in wire["commands"]:
        if flags & CMD_ENABLE and ack not in first_cmd:
            first_cmd[ack] = t
    out = []
    for t, seq, *_ in wire["states"]:
        if seq % 4 or seq not in first_cmd or any(a <= t <= b for a, b in windows):
            continue
        dt = first_cmd[seq] - t
        if 0.0 <= dt < 1.0:
            out.append(dt)
    return out


def first_after(records: list[tuple], t: float, predicate: Callable[[tuple], bool]) -> tuple | None:
    return next((r for r in records if r[0] > t and predicate(r)), None)


# ---- the phases ---------------------------------------------------------------------------------------
class Bench:
    def __init__(self, args: argparse.Namespace, log_dir: Path) -> None:
        self.args = args
        self.log_dir = log_dir
        self.graph = Graph(log_dir)
        self.ports = {name: free_port() for name in ("sim", "proxy_states", "proxy_commands", "driver")}
        self.proxy_stop = mp.Event()
        self.wire_path = str(log_dir / "wire.pkl")
        self.proxy = mp.Process(target=proxy_main, args=(
            self.ports["proxy_states"], self.ports["proxy_commands"], self.ports["driver"], self.ports["sim"],
            self.proxy_stop, self.wire_path, max(args.realtime_priority, args.sim_fifo)), daemon=True)
        self.loads: list[subprocess.Popen] = []

    def start_loads(self) -> None:
        code = {"torch": TORCH_LOAD, "spin": SPIN_LOAD}.get(self.args.load)
        for _ in range(self.args.load_procs if code else 0):
            self.loads.append(subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL,
                                               stdout=subprocess.DEVNULL, start_new_session=True))

    def stop_loads(self) -> None:
        for proc in self.loads:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
        self.loads.clear()

    def start_graph(self, lockstep: bool, via_proxy: bool) -> None:
        sim_time = {"use_sim_time": True} if lockstep else {}
        driver_port = self.ports["driver"]
        sim_sends_to = self.ports["proxy_states"] if via_proxy else driver_port
        driver_sends_to = self.ports["proxy_commands"] if via_proxy else self.ports["sim"]
        self.graph.start("sim", [executable("sea_sim", "sim"), *ros_args({
            "clock_mode": "lockstep" if lockstep else "realtime", "port": self.ports["sim"],
            "driver_port": sim_sends_to, "command_loss_prob": self.args.sim_loss,
            "state_loss_prob": self.args.sim_loss, "plant.encoder_slip_enabled": False})],
            fifo=self.args.sim_fifo)
        rt = {"realtime_priority": self.args.realtime_priority}
        self.graph.start("driver", [executable("sea_driver", "driver"), *ros_args({
            **sim_time, **rt, "llc_port": driver_sends_to, "local_port": driver_port})])
        self.start_safety(sim_time)
        self.graph.start("agent", [executable("sea_bringup", "scripted_agent"), *ros_args({
            **sim_time, **rt, "current_a": 0.0, "sine_amplitude_a": 0.15, "sine_frequency_hz": 0.3})])

    def start_safety(self, extra: dict[str, object]) -> None:
        params = {"realtime_priority": self.args.realtime_priority, **extra}
        self.graph.start("safety", [executable("sea_safety", "supervisor"), *ros_args(params)])

    def restart_safety(self, extra: dict[str, object], probe: Probe) -> None:
        self.graph.stop("safety")
        probe.status.clear()
        self.start_safety(extra)
        wait(lambda: probe.state_name() in ("ARMED", "BOUNDARY"), 60, "the new supervisor to arm")

    # ---- phase 1 ----
    def run_main(self, probe: Probe) -> dict[str, object]:
        args = self.args
        wait(lambda: probe.state_name() == "ARMED", 60, "ARMED")
        wait(lambda: probe.shutoff.service_is_ready() and probe.rearm_client.service_is_ready(), 30, "services")
        time.sleep(2.0)  # settle: discovery done, first-callback costs paid
        probe.force.clear()
        probe.recording = True
        diag_start = dict(probe.driver_diag)
        t_start = time.monotonic()
        shutoffs: list[dict[str, float]] = []
        windows: list[tuple[float, float]] = []
        spacing = args.duration / (args.shutoff_trials + 1) if args.shutoff_trials else math.inf
        next_shutoff = t_start + spacing
        while time.monotonic() - t_start < args.duration:
            if time.monotonic() >= next_shutoff and len(shutoffs) < args.shutoff_trials:
                t_call = time.monotonic()
                answer = probe.call_shutoff()
                t_answer = time.monotonic()
                wait(lambda: probe.state_name() == "SHUTOFF", 10, "SHUTOFF")
                time.sleep(0.2)
                result = probe.rearm()
                if not result.success:
                    raise RuntimeError(f"re-arm refused: {result.message}")
                wait(lambda: probe.state_name() in ("ARMED", "BOUNDARY"), 10, "ARMED after the re-arm")
                t_back = time.monotonic() + 0.3
                windows.append((t_call, t_back))
                shutoffs.append({"t_call": t_call, "t_answer": t_answer, "ok": float(answer.success)})
                next_shutoff += spacing
            time.sleep(0.01)
        probe.recording = False
        return {"t_start": t_start, "t_end": time.monotonic(), "shutoffs": shutoffs, "windows": windows,
                "ticks": tick_stats(probe.force), "driver_diag_start": diag_start,
                "driver_diag_end": dict(probe.driver_diag)}

    # ---- phases 2 and 3 ----
    def run_estops(self, probe: Probe, software: bool) -> list[tuple[float, float]]:
        """Push with 0.75 A until an e-stop, settle, re-arm; returns the trials' time spans."""
        spans = []
        for _ in range(self.args.estop_trials):
            t0 = time.monotonic()
            probe.set_current(0.75)
            if software:
                wait(lambda: probe.state_name() == "ESTOP", 30, "the software e-stop")
            else:
                wait(lambda: probe.truth and probe.truth[-1].estop_latched, 30, "the LLC e-stop")
            probe.set_current(0.0)
            # Settle: the free swing decays slowly; re-arm once a whole period stayed inside 0.25 rad.
            wait(Settled(probe), 120, "the pendulum to settle")
            for _ in range(20):
                if probe.rearm(encoder_recalibrated=False).success:
                    break
                time.sleep(0.3)
            wait(lambda: probe.truth and not probe.truth[-1].estop_latched and probe.state_name() == "ARMED",
                 30, "both layers re-armed")
            spans.append((t0, time.monotonic()))
        return spans

    # ---- phase 4 ----
    def run_lockstep(self, probe: Probe) -> dict[str, object]:
        wait(lambda: probe.state_name() == "ARMED", 60, "ARMED (lockstep)")
        wait(lambda: probe.driver_diag, 10, "the new driver's diagnostics")
        time.sleep(1.0)
        wait(lambda: "lockstep_timeouts" in probe.sim_diag, 10, "sea_sim's diagnostics")
        sim0, wall0, diag0 = probe.sim_time_s(), time.monotonic(), dict(probe.driver_diag)
        timeouts0 = int(probe.sim_diag["lockstep_timeouts"])
        time.sleep(self.args.lockstep_s)
        sim1, wall1 = probe.sim_time_s(), time.monotonic()
        wait(lambda: probe.driver_diag.get("received") != diag0.get("received"), 5, "driver diagnostics")
        return {"sim_s": sim1 - sim0, "wall_s": wall1 - wall0, "x_real_time": (sim1 - sim0) / (wall1 - wall0),
                "driver_diag_start": diag0, "driver_diag_end": dict(probe.driver_diag),
                "lockstep_timeouts": int(probe.sim_diag.get("lockstep_timeouts", 0)) - timeouts0}


class Settled:
    """True once |q| stayed inside 0.25 rad for 1.2 s (a whole swing period) of wall time."""

    def __init__(self, probe: Probe) -> None:
        self.probe = probe
        self.since = time.monotonic()

    def __call__(self) -> bool:
        if abs(self.probe.q_rad()) > 0.25:
            self.since = time.monotonic()
        return time.monotonic() - self.since > 1.2


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def analyse(main: dict, soft: list, llc: list, wire: dict) -> dict[str, object]:
    states, commands = wire["states"], wire["commands"]
    out: dict[str, object] = {"ticks": main["ticks"]}
    # Latency at the driver (its own measurement, whole run incl. warm-up) and on the wire (ARMED only).
    d = main["driver_diag_end"]
    out["driver_latency"] = {k: float(d.get(f"latency_{k}", "nan")) for k in
                             ("count", "p50_ms", "p99_ms", "max_ms", "mean_ms")}
    in_main = [(a, b) for a, b in main["windows"]]
    in_main += [(-math.inf, main["t_start"]), (main["t_end"], math.inf)]
    out["wire_latency"] = summary_ms(wire_latency(wire, in_main))
    out["driver_counters"] = {k: int(d[k]) - int(main["driver_diag_start"].get(k, 0)) for k in (
        "received", "lost", "malformed", "late", "duplicates", "ticks", "ticks_missed", "tick_overruns",
        "watchdog_zeros", "commands_late", "commands_stale") if k in d}
    # Remote shutoff -> zero current at the LLC.
    shutoff_s, answer_s = [], []
    for trial in main["shutoffs"]:
        zero = first_after(commands, trial["t_call"], lambda r: r[2] == 0.0 and not r[3] & CMD_ENABLE)
        if zero is not None:
            shutoff_s.append(zero[0] - trial["t_call"])
        answer_s.append(trial["t_answer"] - trial["t_call"])
    out["shutoff_to_zero_at_llc"] = summary_ms(shutoff_s)
    out["shutoff_service_answer"] = summary_ms(answer_s)
    # Software e-stop: first state datagram beyond 0.30 rad -> first zero command.
    soft_ms, soft_cycles = [], []
    for t0, _t1 in soft:
        beyond = first_after(states, t0, lambda r: abs(r[2]) > 0.30)
        if beyond is None:
            continue
        zero = first_after(commands, beyond[0], lambda r: r[2] == 0.0)
        if zero is not None:
            soft_ms.append(zero[0] - beyond[0])
            soft_cycles.append((zero[1] - beyond[1]) % (1 << 32))
    out["estop_software"] = {**summary_ms(soft_ms), "cycles_to_the_answered_tick": soft_cycles}
    # LLC e-stop: first state beyond 0.35 rad -> latched flag, and current at zero, in LLC cycles.
    latch_cycles, zero_cycles = [], []
    for t0, _t1 in llc:
        beyond = first_after(states, t0, lambda r: abs(r[2]) > 0.35)
        if beyond is None:
            continue
        latched = first_after(states, beyond[0] - 1e-9, lambda r: r[4] & STATUS_ESTOP_LATCHED)
        zero = first_after(states, beyond[0] - 1e-9, lambda r: abs(r[3]) < 0.01)
        if latched is not None:
            latch_cycles.append((latched[1] - beyond[1]) % (1 << 32))
        if zero is not None:
            zero_cycles.append((zero[1] - beyond[1]) % (1 << 32))
    out["estop_llc"] = {"trials": len(llc), "cycles_to_latched": latch_cycles, "cycles_to_zero_current": zero_cycles}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=300.0, help="length of phase 1 [s] (issue: >= 300)")
    ap.add_argument("--load", choices=["torch", "spin", "none"], default="torch", help="CPU-heavy neighbour")
    ap.add_argument("--load-procs", type=int, default=1, help="how many of them")
    ap.add_argument("--realtime-priority", type=int, default=40,
                    help="realtime_priority of sea_driver, sea_safety and the agent (SCHED_FIFO, all threads; 0 off)")
    ap.add_argument("--sim-fifo", type=int, default=0, help="SCHED_FIFO priority of sea_sim's process (0: off)")
    ap.add_argument("--shutoff-trials", type=int, help="remote shutoffs in phase 1 (default: one per 15 s, 3..20)")
    ap.add_argument("--estop-trials", type=int, help="e-stops in phases 2 and 3 each (default: 5, 2 if short)")
    ap.add_argument("--lockstep-s", type=float,
                    help="length of the lockstep phase [s] (0: skip; default 20, 10 if short)")
    ap.add_argument("--sim-loss", type=float, default=0.0, help="sea_sim's simulated packet loss (default off)")
    ap.add_argument("--json", type=Path, help="write the results here")
    args = ap.parse_args()
    short = args.duration < 120  # a smoke run: fewer trials, so that `make bench` stays quick
    if args.shutoff_trials is None:
        args.shutoff_trials = int(min(20, max(3, args.duration // 15)))
    if args.estop_trials is None:
        args.estop_trials = 2 if short else 5
    if args.lockstep_s is None:
        args.lockstep_s = 10.0 if short else 20.0

    log_dir = Path(tempfile.mkdtemp(prefix="bench_graph_"))
    os.environ.setdefault("ROS_DOMAIN_ID", str(50 + os.getpid() % 50))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    bench = Bench(args, log_dir)
    bench.proxy.start()  # before rclpy exists in this process (fork)
    probe = Probe()
    # The probe is the topics' consumer (as the trainer is): at the graph's priority, so that the
    # tick period it sees is the graph's, not its own scheduling's.
    from sea_common.realtime import RealtimeError, set_process_fifo

    try:
        set_process_fifo(args.realtime_priority)
    except RealtimeError as exc:
        print(f"probe: {exc}", flush=True)
    results: dict[str, object] = {"args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
                                  "logs": str(log_dir)}
    t_begin = time.monotonic()
    results["load_average_before"] = os.getloadavg()
    try:
        bench.start_loads()
        bench.start_graph(lockstep=False, via_proxy=True)
        print(f"phase 1: {args.duration:.0f} s, load {args.load} x{args.load_procs}, "
              f"{args.shutoff_trials} shutoffs (logs in {log_dir})", flush=True)
        main_run = bench.run_main(probe)
        print(f"phase 2: {args.estop_trials} software e-stops", flush=True)
        bench.restart_safety({"boundary_enabled": False, "estop_q_rad": 0.30}, probe)
        soft = bench.run_estops(probe, software=True)
        print(f"phase 3: {args.estop_trials} LLC e-stops", flush=True)
        bench.restart_safety({"boundary_enabled": False, "estop_enabled": False}, probe)
        llc = bench.run_estops(probe, software=False)
        results["load_average"] = os.getloadavg()
        bench.graph.stop_all()
        bench.proxy_stop.set()
        bench.proxy.join(10)
        with open(bench.wire_path, "rb") as f:
            wire = pickle.load(f)
        results.update(analyse(main_run, soft, llc, wire))
        if args.lockstep_s > 0:
            print(f"phase 4: {args.lockstep_s:.0f} s lockstep", flush=True)
            probe.status.clear()
            probe.truth.clear()
            probe.driver_diag = {}
            probe.sim_diag = {}
            bench.start_graph(lockstep=True, via_proxy=False)
            lock = bench.run_lockstep(probe)
            d0, d1 = lock["driver_diag_start"], lock["driver_diag_end"]
            results["lockstep"] = {"x_real_time": round(lock["x_real_time"], 2), "sim_s": round(lock["sim_s"], 2),
                                   "wall_s": round(lock["wall_s"], 2),
                                   "driver_latency_p50_ms": float(d1.get("latency_p50_ms", "nan")),
                                   "driver_latency_p99_ms": float(d1.get("latency_p99_ms", "nan")),
                                   "tick_overruns": int(d1.get("tick_overruns", 0)) - int(d0.get("tick_overruns", 0)),
                                   "lockstep_timeouts": lock["lockstep_timeouts"]}
    finally:
        bench.graph.stop_all()
        bench.stop_loads()
        bench.proxy_stop.set()
        if bench.proxy.is_alive():
            bench.proxy.join(5)
        probe.close()
    results["wall_s"] = round(time.monotonic() - t_begin, 1)
    report(results)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))
    return 0


def report(r: dict) -> None:
    t = r["ticks"]
    print("\n== sea_driver / sea_safety on the graph ==")
    a = r["args"]
    print(f"load {a['load']} x{a['load_procs']}, realtime_priority {a['realtime_priority']}, sim_fifo "
          f"{a['sim_fifo']}; load average before {r.get('load_average_before')}, after phase 3 "
          f"{r.get('load_average')}")
    p = t["period"]
    print(f"tick period at a subscriber: p50 {p.get('p50_ms')} ms, p99 {p.get('p99_ms')} ms, "
          f"max {p.get('max_ms')} ms over {t['ticks']} ticks; missed ticks {t['missed_ticks']}")
    d = r["driver_latency"]
    print(f"driver: tick datagram in -> command out: p50 {d['p50_ms']:.3f} ms, p99 {d['p99_ms']:.3f} ms, "
          f"max {d['max_ms']:.3f} ms ({d['count']:.0f} ticks; goal p99 < 5 ms)")
    w = r["wire_latency"]
    print(f"wire (proxy, incl. 2 proxy hops): p50 {w.get('p50_ms')} ms, p99 {w.get('p99_ms')} ms, "
          f"max {w.get('max_ms')} ms ({w.get('n')} ARMED ticks)")
    print(f"driver counters during phase 1: {r['driver_counters']}")
    s = r["shutoff_to_zero_at_llc"]
    print(f"remote shutoff -> zero at the LLC: p50 {s.get('p50_ms')} ms, p99 {s.get('p99_ms')} ms, "
          f"max {s.get('max_ms')} ms ({s.get('n')} calls; goal p99 < 20 ms)")
    e = r["estop_software"]
    print(f"software e-stop (0.30 rad) -> zero command: p50 {e.get('p50_ms')} ms, max {e.get('max_ms')} ms, "
          f"LLC cycles to the answered tick {e['cycles_to_the_answered_tick']} (one tick = 4)")
    ll = r["estop_llc"]
    print(f"LLC e-stop (0.35 rad): cycles to latched {ll['cycles_to_latched']}, "
          f"to zero current {ll['cycles_to_zero_current']}")
    if "lockstep" in r:
        print(f"lockstep: {r['lockstep']}")
    print(f"total wall time {r['wall_s']} s; logs {r['logs']}")


if __name__ == "__main__":
    sys.exit(main())
