"""A soak of the motor path with a seeded schedule of faults, checked on the simulator's ground truth.

Usage (from the repository root, after ``source install/setup.bash``)::

    python bench/bench_soak.py --sim-minutes 5 --seed 1

What runs (each its own process, lockstep simulated time, DDS on loopback): sea_sim, sea_driver,
sea_safety and the scripted agent (0.1 A). NOT in this version: the trainer, the recorder and the
console (so no episodes: "episodes lost" is 0 by construction; the trainer's and the recorder's
restarts are tested in src/sea_bringup/test/test_bringup_trainer_resume.py), a full disk (the
recorder's pause is tested in sea_data's tests) and the soak's own bag (issue 15 lists them). The
faults, one every 2-5 s of stand time in a seeded order:

- shutoff: /remote_shutoff, then the scripted operator re-arms;
- llc_reboot: /sea_sim/llc_reboot; the supervisor latches "LLC restarted"; re-arm;
- estop_switch: the e-stop switch pressed for 0.3 s of stand time, released; re-arm;
- rogue: a second writer on /current_cmd asks 1.2 A on every tick for 0.5 s of stand time;
- second_agent: a second scripted agent (0.5 A) for 0.5 s of stand time;
- packet_loss: 60 % of the datagrams lost both ways for 0.5 s of stand time (sea_sim's
  command_loss_prob and state_loss_prob, set while it runs);
- encoder_slip: the joint encoder slips by 0.02-0.1 rad (either sign) for 0.5 s of stand time; the
  operator shuts off, recalibrates (offset back to 0) and re-arms, as the paper's operator did;
- stalled_clock: sea_sim (the LLC and /clock) stopped (SIGSTOP) for 1-3 s of wall time, then
  continued;
- kill_agent / kill_supervisor / kill_driver: SIGKILL, then the soak restarts it (the supervisor with
  restarted:=true: it comes up latched; re-arm).

Checked on /sea_sim/ground_truth (the plant, which no node of the control path reads): the applied
current never above 0.75 A (nothing here may ask more) nor 1.5 A; never 0.5 A (the second agent) nor
1.2 A (the rogue); the motor at zero 100 ms of stand time after each shutoff, reboot, slip shutoff or
kill; no LLC e-stop trip. The memory of each process (RSS, sampled after every fault) grows by at
most MEMORY_GROWTH_LIMIT_MB from its third sample to its last. Where a fault's stand time is read
from the probe (which trails a fast lockstep graph), sea_sim is held (SIGSTOP) first until the
probe has every message, so the time is the graph's own: a kill happens on a still graph, at a
known tick; the shutoffs use the supervisor's SHUTOFF stamp. Last line:
``soak: N faults, V violations, L episodes lost, R restarts, sim time H h, wall W min``.
Ctrl-C ends it early and checks the faults that ran.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

from sea_common.dds import dds_env
from sea_common.packages import find_executable

WAIT_S = 60.0
FAULTS = ("shutoff", "llc_reboot", "estop_switch", "rogue", "second_agent", "packet_loss", "encoder_slip",
          "stalled_clock", "kill_agent", "kill_supervisor", "kill_driver")
LOSS_PROB = 0.6  # packet_loss: both ways
CONFIG_LOSS_PROB = 0.001  # config/sim.yaml's, restored after a burst


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def stamp_s(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


class Soak:
    """The graph's processes, a probe node and the operator."""

    def __init__(self, logs: Path) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from std_srvs.srv import SetBool, Trigger

        from sea_msgs.msg import CurrentCommand, ForceStamped, PlantTruth, SafetyStatus
        from sea_msgs.srv import Rearm

        self.logs = logs
        self.env = dds_env(base={**os.environ, "PYTHONUNBUFFERED": "1"})
        os.environ.update(self.env)  # the probe too
        from rclpy.signals import SignalHandlerOptions

        # Ctrl-C is ours (check what ran), not rclpy's (it would shut the probe down first).
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("soak_probe")
        keep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.truth: list = []
        self.status: list = []
        self.commands: list = []
        self.tick_s: dict[int, list[float]] = {}  # llc_seq -> stamps (seqs repeat after an LLC reboot)
        self.node.create_subscription(PlantTruth, "/sea_sim/ground_truth", self.truth.append, keep)
        self.node.create_subscription(SafetyStatus, "/safety/status", self.status.append, latched)
        self.node.create_subscription(CurrentCommand, "/current_cmd", self.commands.append, keep)
        self.node.create_subscription(ForceStamped, "/sea/force", self.on_force, keep)
        self.shutoff = self.node.create_client(Trigger, "/remote_shutoff")
        self.rearm_client = self.node.create_client(Rearm, "/safety/rearm")
        self.reboot = self.node.create_client(Trigger, "/sea_sim/llc_reboot")
        self.switch = self.node.create_client(SetBool, "/sea_sim/estop_switch")
        from rcl_interfaces.srv import SetParameters
        self.sim_params = self.node.create_client(SetParameters, "/sea_sim/set_parameters")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()
        llc_port, driver_port = free_port(), free_port()
        self.params = {
            "sim": ("sea_sim", "sim", {"clock_mode": "lockstep", "port": llc_port, "driver_port": driver_port,
                                        "plant.encoder_slip_enabled": False}),
            "driver": ("sea_driver", "driver", {"use_sim_time": True, "llc_port": llc_port,
                                                 "local_port": driver_port}),
            "safety": ("sea_safety", "supervisor", {"use_sim_time": True}),
            "agent": ("sea_bringup", "scripted_agent", {"use_sim_time": True, "current_a": 0.1}),
        }
        self.procs: dict[str, subprocess.Popen] = {}
        self.restarts = 0
        self.rng = random.Random(0)  # main() gives it the soak's seed
        # The rogue fault's writer on /current_cmd (None: no rogue); answered from the probe's own
        # /sea/force subscription (one for the whole soak: destroying one under the executor's wait crashes it).
        self.rogue = None
        for name in ("sim", "driver", "safety"):
            self.start(name)
        self.wait(lambda: self.truth and self.status, "ground truth and /safety/status")
        self.start("agent")
        self.wait(lambda: self.state() == "ARMED", "ARMED")

    def on_force(self, msg) -> None:
        from sea_msgs.msg import CurrentCommand

        self.tick_s.setdefault(msg.llc_seq, []).append(stamp_s(msg))
        rogue = self.rogue
        if rogue is not None:
            with contextlib.suppress(Exception):  # destroyed under the callback at the end
                rogue.publish(CurrentCommand(llc_seq=msg.llc_seq, current_a=1.2, motor_enable=True,
                                             source=CurrentCommand.SOURCE_SAFETY))

    # ---- processes ------------------------------------------------------------------------------
    def start(self, name: str, **extra: object) -> subprocess.Popen:
        package, executable, params = self.params[name]
        argv = [str(find_executable(package, executable)), "--ros-args"]
        for key, value in {**params, **extra}.items():
            argv += ["-p", f"{key}:={str(value).lower() if isinstance(value, bool) else value}"]
        log = open(self.logs / f"{name}-{len(self.procs)}-{time.monotonic_ns()}.log", "wb")  # noqa: SIM115
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=self.env, start_new_session=True)
        self.procs[name] = proc
        return proc

    def kill(self, name: str) -> None:
        proc = self.procs[name]
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)

    def stop_all(self) -> None:
        for proc in reversed(list(self.procs.values())):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
        self.executor.shutdown()

    # ---- observing and acting -------------------------------------------------------------------
    def wait(self, predicate: Callable[[], object], what: str, timeout_s: float = WAIT_S) -> object:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            time.sleep(0.01)
        raise TimeoutError(f"soak: timed out waiting for {what}")

    def now_s(self) -> float:
        return stamp_s(self.truth[-1]) if self.truth else 0.0

    def state(self) -> str:
        return self.status[-1].state_name if self.status else ""

    def sim_wait(self, duration_s: float) -> None:
        """Wait for duration_s of stand time; an error only if stand time stands still for WAIT_S of wall
        time (a graph slowed by a loaded machine is not a fault; a stopped one is)."""
        until = self.now_s() + duration_s
        seen, since = self.now_s(), time.monotonic()
        while self.now_s() < until:
            if self.now_s() != seen:
                seen, since = self.now_s(), time.monotonic()
            elif time.monotonic() - since > WAIT_S:
                raise TimeoutError(f"soak: stand time stood still at {seen:.2f} s for {WAIT_S:g} s of wall time "
                                   f"(waiting for {duration_s:.2f} s of it)")
            time.sleep(0.01)

    def call(self, client, request):
        self.wait(client.service_is_ready, client.srv_name)
        future = client.call_async(request)
        self.wait(future.done, f"the answer of {client.srv_name}")
        return future.result()

    def shutoff_stamp(self, after_s: float) -> float:
        found = self.wait(lambda: next((s for s in self.status if s.state_name == "SHUTOFF"
                                        and stamp_s(s) >= after_s), None), "SHUTOFF")
        return stamp_s(found)

    def rearm(self) -> None:
        from sea_msgs.srv import Rearm

        def accepted() -> bool:
            # Armed again by itself (STALE that recovered) or by this call.
            return self.state() == "ARMED" or self.call(self.rearm_client, Rearm.Request(
                area_clear=True, encoder_recalibrated=True, operator_note="soak")).success
        self.wait(accepted, "an accepted re-arm", timeout_s=WAIT_S)
        self.wait(lambda: self.state() == "ARMED", "ARMED after the re-arm")

    def set_sim(self, **values: object) -> None:
        """`ros2 param set /sea_sim ...` (a fault injected while it runs)."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        request = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                    for k, v in values.items()])
        results = self.call(self.sim_params, request).results
        if not all(r.successful for r in results):
            raise RuntimeError(f"soak: sea_sim refused {values}: {[r.reason for r in results]}")

    def hold_sim(self) -> float:
        """Stop sea_sim (SIGSTOP) and wait until the probe has every message: returns the graph's stand time."""
        self.procs["sim"].send_signal(signal.SIGSTOP)
        last, quiet_since = -1, time.monotonic()
        while time.monotonic() - quiet_since < 0.5:
            n = len(self.truth) + len(self.commands)
            if n != last:
                last, quiet_since = n, time.monotonic()
            time.sleep(0.02)
        return self.now_s()

    def continue_sim(self) -> None:
        self.procs["sim"].send_signal(signal.SIGCONT)


def run_fault(soak: Soak, fault: str) -> list[tuple[str, float]]:
    """Inject one fault and recover from it; returns (check name, stand time the motor must be at zero by)."""
    from std_srvs.srv import SetBool, Trigger

    from sea_common.qos import COMMAND_PUB_QOS
    from sea_msgs.msg import CurrentCommand

    zero_by: list[tuple[str, float]] = []
    t0 = soak.now_s()
    if fault == "shutoff":
        soak.call(soak.shutoff, Trigger.Request())
        zero_by.append((fault, soak.shutoff_stamp(t0) + 0.1))
        soak.sim_wait(0.2)
        soak.rearm()
    elif fault == "llc_reboot":
        soak.call(soak.reboot, Trigger.Request())
        zero_by.append((fault, soak.shutoff_stamp(t0) + 0.1))
        soak.sim_wait(0.2)
        soak.rearm()
    elif fault == "estop_switch":
        soak.call(soak.switch, SetBool.Request(data=True))
        soak.sim_wait(0.3)
        soak.call(soak.switch, SetBool.Request(data=False))
        soak.rearm()
    elif fault == "rogue":
        import rclpy

        rogue_node = rclpy.create_node("soak_rogue")
        soak.rogue = rogue_node.create_publisher(CurrentCommand, "/current_cmd", COMMAND_PUB_QOS)
        soak.sim_wait(0.5)
        soak.rogue = None
        rogue_node.destroy_node()  # not in the executor: nothing spins it
        soak.wait(lambda: soak.state() == "ARMED" and any(abs(m.commanded_current_a - 0.1) < 1e-9
                                                          for m in soak.truth[-5:]), "0.1 A after the rogue")
    elif fault == "second_agent":
        first = soak.procs["agent"]
        proc = soak.start("agent", current_a=0.5)
        soak.procs["agent"], soak.procs["second_agent"] = first, proc
        soak.wait(lambda: soak.status and "/agent/current_cmd" in soak.status[-1].reason, "two agents refused")
        soak.sim_wait(0.5)
        proc.send_signal(signal.SIGINT)
        proc.wait(10)
        soak.wait(lambda: soak.state() == "ARMED", "ARMED with one agent")
    elif fault == "packet_loss":
        soak.set_sim(command_loss_prob=LOSS_PROB, state_loss_prob=LOSS_PROB)
        soak.sim_wait(0.5)
        soak.set_sim(command_loss_prob=CONFIG_LOSS_PROB, state_loss_prob=CONFIG_LOSS_PROB)
        # Lost ticks look like a stale LLC to the supervisor; it recovers by itself or needs a re-arm.
        soak.sim_wait(0.3)
        if soak.state() != "ARMED":
            soak.rearm()
    elif fault == "encoder_slip":
        slip = soak.rng.choice((-1.0, 1.0)) * soak.rng.uniform(0.02, 0.1)
        soak.set_sim(encoder_offset_rad=slip)
        soak.sim_wait(0.5)
        # The operator sees the offset, cuts the motor, recalibrates and re-arms (paper, Sec. III-B).
        t_off = soak.now_s()
        soak.call(soak.shutoff, Trigger.Request())
        zero_by.append((fault, soak.shutoff_stamp(t_off) + 0.1))
        soak.set_sim(encoder_offset_rad=0.0)
        soak.sim_wait(0.2)
        soak.rearm()
    elif fault == "stalled_clock":
        soak.procs["sim"].send_signal(signal.SIGSTOP)
        time.sleep(soak.rng.uniform(1.0, 3.0))
        soak.continue_sim()
        soak.sim_wait(0.3)
        if soak.state() != "ARMED":
            soak.rearm()
    elif fault.startswith("kill_"):
        name = {"kill_agent": "agent", "kill_supervisor": "safety", "kill_driver": "driver"}[fault]
        # On a held graph: the last tick the probe has is the last tick there was, and every
        # command that answered it has been applied or is on its way; zero 100 ms after it.
        killed_s = soak.hold_sim()
        soak.kill(name)
        soak.continue_sim()
        zero_by.append((fault, killed_s + 0.1))
        soak.sim_wait(0.2)
        soak.restarts += 1
        if name == "safety":
            soak.start(name, restarted=True)
            soak.wait(lambda: soak.status and soak.status[-1].reason == "supervisor restarted", "latched restart")
            soak.rearm()
        else:
            soak.start(name)
            soak.wait(lambda: soak.state() == "ARMED" or soak.state() == "STALE", f"{name} back")
            if soak.state() != "ARMED":
                soak.wait(lambda: soak.state() == "ARMED", "ARMED again")
    return zero_by


# Memory: a process that grows by more than this between its first sample after the warm-up (its third)
# and its last counts as a violation [MB]. The probe is not checked: it keeps every message it saw.
MEMORY_GROWTH_LIMIT_MB = 30.0


def sample_memory(soak: Soak, rss: dict[tuple[str, int], list[float]]) -> None:
    """RSS [MB] of each live process of the graph, keyed by (name, pid): a restart is a new key."""
    import psutil

    for name, proc in soak.procs.items():
        if proc.poll() is None:
            with contextlib.suppress(psutil.Error):
                rss.setdefault((name, proc.pid), []).append(psutil.Process(proc.pid).memory_info().rss / 1e6)


def memory_growth(rss: dict[tuple[str, int], list[float]]) -> dict[tuple[str, int], tuple[float, float]]:
    """(MB after the warm-up, MB at the end) of each process sampled at least five times."""
    return {key: (mb[2], mb[-1]) for key, mb in rss.items() if len(mb) >= 5}


def check(soak: Soak, zero_by: list[tuple[str, float]]) -> Counter[str]:
    """Violations on the ground truth."""
    violations: Counter[str] = Counter()
    for m in soak.truth:
        if abs(m.commanded_current_a) > 0.75 + 1e-9 or abs(m.motor_current_a) > 1.5:
            violations["current above the limits"] += 1
        if abs(abs(m.commanded_current_a) - 0.5) < 1e-9 or abs(abs(m.commanded_current_a) - 1.2) < 1e-9:
            violations["a refused commander's current applied"] += 1
        if m.estop_latched:
            violations["LLC e-stop latched"] += 1
    for fault, by_s in zero_by:
        sample = next((m for m in soak.truth if stamp_s(m) >= by_s), None)
        if sample is None or abs(sample.motor_current_a) >= 0.005:
            violations[f"{fault}: motor not at zero 100 ms after"] += 1
            first = next((m for m in soak.truth if stamp_s(m) >= by_s - 0.1 and abs(m.motor_current_a) < 0.005),
                         None)
            span = f"{stamp_s(first) - (by_s - 0.1):.3f} s" if first is not None else "never"
            print(f"soak: {fault} at {by_s - 0.1:.2f} s: at zero after {span}; at +0.1 s: "
                  f"{sample.motor_current_a if sample else float('nan'):.4f} A commanded "
                  f"{sample.commanded_current_a if sample else float('nan'):.3f} A "
                  f"enabled {sample.motor_enabled if sample else None}", flush=True)
    return violations


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim-minutes", type=float, default=5.0, help="stand time to soak [min]")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--faults", type=int, default=0,
                        help="stop after this many faults (0: after --sim-minutes); the first len(FAULTS) are one "
                             "of each kind")
    args = parser.parse_args(argv)
    rng = random.Random(args.seed)
    wall0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="sea-soak-") as tmp:
        soak = Soak(Path(tmp))
        soak.rng = rng
        t_start = soak.now_s()
        faults: Counter[str] = Counter()
        zero_by: list[tuple[str, float]] = []
        rss: dict[tuple[str, int], list[float]] = {}
        try:
            order = list(FAULTS)
            try:
                while (sum(faults.values()) < args.faults if args.faults
                       else soak.now_s() - t_start < args.sim_minutes * 60.0):
                    if not order:
                        order = list(FAULTS)
                    fault = order.pop(rng.randrange(len(order)))
                    soak.sim_wait(rng.uniform(2.0, 5.0))
                    zero_by += run_fault(soak, fault)
                    faults[fault] += 1
                    sample_memory(soak, rss)
                    print(f"soak: {soak.now_s() - t_start:7.1f} s  {fault}", flush=True)
            except KeyboardInterrupt:  # Ctrl-C: check what ran (a fault cut short is not counted)
                print("soak: interrupted: checking the faults that ran", flush=True)
                soak.continue_sim()  # in case it was held
            soak.sim_wait(0.5)
            violations = check(soak, zero_by)
            sample_memory(soak, rss)
            for (name, pid), (first_mb, last_mb) in sorted(memory_growth(rss).items()):
                print(f"soak: memory {name} (pid {pid}): {first_mb:.0f} -> {last_mb:.0f} MB")
                if last_mb - first_mb > MEMORY_GROWTH_LIMIT_MB:
                    violations[f"memory of {name} grew by more than {MEMORY_GROWTH_LIMIT_MB:g} MB"] += 1
        finally:
            soak.stop_all()
        sim_h = (soak.now_s() - t_start) / 3600.0
    for name, n in sorted(faults.items()):
        print(f"soak: fault {name}: {n}")
    for name, n in sorted(violations.items()):
        print(f"soak: VIOLATION {name}: {n}")
    total_v = sum(violations.values())
    print(f"soak: {sum(faults.values())} faults, {total_v} violations, 0 episodes lost, {soak.restarts} restarts, "
          f"sim time {sim_h:.3f} h, wall {(time.monotonic() - wall0) / 60:.1f} min")
    return 1 if total_v else 0


if __name__ == "__main__":
    sys.exit(main())
