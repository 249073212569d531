"""The safety path as real processes: sea_sim (lockstep) + sea_driver + sea_safety + a scripted agent.

Simulated time throughout (sea_sim clock_mode lockstep, use_sim_time true), so what is asserted is
what happens in the stand's time, whatever the load on the machine. Plant-side facts come from
sea_sim's /sea_sim/ground_truth, which no node of the control path reads.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from sea_common.llc_protocol import STATUS_WATCHDOG

pytestmark = pytest.mark.graph

WAIT_S = 60.0  # wall-clock patience for anything on this shared, noisy machine
TICK_S = 0.01


def probe_qos(latched: bool = False):
    """The probe keeps everything it is sent: its executor may lag behind the graph on a busy machine."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stamp_s(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator[Callable[..., subprocess.Popen]]:
    """Start ``python -m MODULE ...`` in a session of its own (the scripted agent has no entry point)."""
    started: list[tuple[subprocess.Popen, object]] = []

    def _spawn(name: str, *argv: str) -> subprocess.Popen:
        log = open(tmp_path / f"{name}-{len(started)}.log", "wb")  # noqa: SIM115 - closed below
        proc = subprocess.Popen([sys.executable, *argv], stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        proc.log_path = log.name  # type: ignore[attr-defined]
        started.append((proc, log))
        return proc

    yield _spawn
    for proc, log in reversed(started):
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
        log.close()  # type: ignore[attr-defined]


class Stand:
    """The four processes and a probe node that watches the plant, the supervisor and its commands."""

    def __init__(self, launch: Callable, spawn: Callable, node, wait_for: Callable, *,
                 agent_a: float, safety: dict | None = None, agent: dict | None = None) -> None:
        from sea_msgs.msg import CurrentCommand, ForceStamped, PlantTruth, SafetyStatus

        self._launch, self._spawn, self.node, self._wait_for = launch, spawn, node, wait_for
        self.safety_params = {"use_sim_time": True, **(safety or {})}
        self.truth: list = []
        self.status: list = []
        self.commands: list = []
        node.create_subscription(PlantTruth, "/sea_sim/ground_truth", self.truth.append, probe_qos())
        node.create_subscription(SafetyStatus, "/safety/status", self.status.append, probe_qos(latched=True))
        node.create_subscription(CurrentCommand, "/current_cmd", self.commands.append, probe_qos())
        self.tick_stamp_s: dict[int, float] = {}  # llc_seq -> stamp of that tick (the LLC's clock)
        node.create_subscription(ForceStamped, "/sea/force",
                                 lambda m: self.tick_stamp_s.__setitem__(m.llc_seq, stamp_s(m)), probe_qos())
        llc_port, driver_port = free_port(), free_port()
        self.procs: dict[str, object] = {}
        self.procs["sim"] = launch("sea_sim", "sim", params={
            "clock_mode": "lockstep", "port": llc_port, "driver_port": driver_port,
            # No simulated packet loss and no encoder slips: every assertion below is exact.
            "command_loss_prob": 0.0, "state_loss_prob": 0.0, "plant.encoder_slip_enabled": False})
        self.driver_params = {"use_sim_time": True, "llc_port": llc_port, "local_port": driver_port}
        self.start_driver()
        self.start_safety()
        # The agent last, once the probe sees the plant and the supervisor: it watches all it does.
        self.wait(lambda: self.truth and self.status, "ground truth and /safety/status at the probe")
        self.start_agent(agent_a, **(agent or {}))

    # ---- processes ------------------------------------------------------------------------------
    def start_driver(self) -> None:
        self.procs["driver"] = self._launch("sea_driver", "driver", params=self.driver_params)

    def start_safety(self) -> None:
        self.procs["safety"] = self._launch("sea_safety", "supervisor", params=self.safety_params)

    def start_agent(self, current_a: float, **params: float) -> None:
        self.procs["agent"] = self._launch("sea_bringup", "scripted_agent",
                                           params={"use_sim_time": True, "current_a": current_a, **params})

    def kill(self, name: str) -> float:
        """SIGKILL one process; returns the newest simulated time seen at that moment."""
        t_s = self.sim_time_s()
        proc = self.procs[name]
        if isinstance(proc, subprocess.Popen):
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        else:
            proc.send(signal.SIGKILL)  # type: ignore[attr-defined]
            proc.proc.wait(10)  # type: ignore[attr-defined]
        return t_s

    def set_agent_current(self, current_a: float) -> None:
        from std_msgs.msg import Float64

        pub = self.node.create_publisher(Float64, "/scripted_agent/current_a", 10)
        self.wait(lambda: pub.get_subscription_count() > 0, "the agent's setpoint topic")
        pub.publish(Float64(data=current_a))

    # ---- observations ---------------------------------------------------------------------------
    def sim_time_s(self) -> float:
        return stamp_s(self.truth[-1]) if self.truth else 0.0

    def wait(self, predicate: Callable[[], object], what: str, timeout_s: float = WAIT_S) -> object:
        try:
            return self._wait_for(predicate, timeout_s, what)
        except pytest.fail.Exception:
            for name, proc in self.procs.items():
                path = getattr(proc, "log_path", None)
                text = Path(path).read_text(errors="replace") if path else proc.output()  # type: ignore
                print(f"---- {name} (last lines) ----\n" + "\n".join(text.splitlines()[-15:]))
            raise

    def plant(self, predicate: Callable, what: str, after_s: float = -math.inf):
        """Wait for a ground-truth sample (newer than after_s) that satisfies predicate; returns it."""
        def find():
            for msg in reversed(self.truth[-50:]):
                if stamp_s(msg) <= after_s:
                    return None
                if predicate(msg):
                    return msg
            return None
        return self.wait(find, f"the plant: {what}")

    def first_plant(self, predicate: Callable, after_s: float):
        """The earliest ground-truth sample after after_s that satisfies predicate (already received)."""
        return next(m for m in self.truth if stamp_s(m) > after_s and predicate(m))

    def zero_after_last_command(self, carried: Callable, zero: Callable, what: str,
                                complete: Callable = lambda commands: True) -> float:
        """Stand time from the tick of the newest /current_cmd that satisfies ``carried`` to the first
        plant sample after it that satisfies ``zero``.

        Exact whatever the probe's lag: a command's llc_seq names its tick, and the tick's stamp is the
        LLC's clock (the probe's own view of "now" may trail a fast lockstep graph). ``complete`` says
        when the probe has all the commands that matter (one writer delivers in order).
        """
        def find() -> float | None:
            if not complete(self.commands):
                return None
            seqs = [c.llc_seq for c in self.commands if carried(c)]
            t_last = self.tick_stamp_s.get(max(seqs)) if seqs else None
            if t_last is None:
                return None
            sample = next((m for m in self.truth if stamp_s(m) > t_last and zero(m)), None)
            return None if sample is None else stamp_s(sample) - t_last + 1e-9
        return float(self.wait(find, what)) - 1e-9

    def state(self, name: str):
        return self.wait(lambda: self.status[-1] if self.status and self.status[-1].state_name == name
                         else None, f"sea_safety in {name}")

    def call(self, client, request):
        future = client.call_async(request)
        self.wait(future.done, f"the answer of {client.srv_name}")
        return future.result()


def applying(current_a: float) -> Callable:
    """The plant's motor carries current_a, as commanded, with the power stage on."""
    return lambda m: (m.motor_enabled and abs(m.commanded_current_a - current_a) < 1e-9
                      and abs(m.motor_current_a - current_a) < 0.02)


def motor_at_zero(m) -> bool:
    return abs(m.motor_current_a) < 0.005


def test_sensor_topics_command_path_remote_shutoff_and_rearm(launch, spawn, ros_node, wait_for) -> None:
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    from sea_msgs.msg import ForceStamped, JointDerivatives, SafetyStatus
    from sea_msgs.srv import Rearm

    stand = Stand(launch, spawn, ros_node, wait_for, agent_a=0.1)
    got: dict[str, list] = {"joint": [], "force": [], "deriv": []}
    ros_node.create_subscription(JointState, "/joint_states", got["joint"].append, probe_qos())
    ros_node.create_subscription(ForceStamped, "/sea/force", got["force"].append, probe_qos())
    ros_node.create_subscription(JointDerivatives, "/sea/joint_derivatives", got["deriv"].append, probe_qos())
    stand.state("ARMED")

    # The three sensor topics at 100 Hz of simulated time: one second, every tick, one stamp per tick.
    stand.wait(lambda: all(got.values()), "all three sensor topics")
    t0 = max(stamp_s(msgs[0]) for msgs in got.values()) + 0.1
    stand.wait(lambda: all(stamp_s(msgs[-1]) > t0 + 1.05 for msgs in got.values()), "1 s of sensor ticks")
    window = {k: [m for m in msgs if t0 <= stamp_s(m) < t0 + 1.0] for k, msgs in got.items()}
    for name, msgs in window.items():
        assert len(msgs) == 100, f"{name}: {len(msgs)} messages in 1 s of simulated time"
        periods = [stamp_s(b) - stamp_s(a) for a, b in itertools.pairwise(msgs)]
        assert max(abs(p - TICK_S) for p in periods) < 1e-6, name
    stamps = {k: [m.header.stamp for m in msgs] for k, msgs in window.items()}
    assert stamps["joint"] == stamps["force"] == stamps["deriv"]
    seqs = [m.llc_seq for m in window["force"]]
    assert all(b - a == 4 for a, b in itertools.pairwise(seqs)) and seqs[0] % 4 == 0
    assert [m.llc_seq for m in window["deriv"]] == seqs

    # The agent's request reaches the plant.
    stand.plant(applying(0.1), "0.1 A applied")

    # /remote_shutoff from another process: zero current, motor disabled, latched.
    shutoff = ros_node.create_client(Trigger, "/remote_shutoff")
    rearm = ros_node.create_client(Rearm, "/safety/rearm")
    stand.wait(lambda: shutoff.service_is_ready() and rearm.service_is_ready(), "the services")
    called_s = stand.sim_time_s()
    assert stand.call(shutoff, Trigger.Request()).success
    stand.plant(lambda m: motor_at_zero(m) and not m.motor_enabled and m.commanded_current_a == 0.0,
                "zero current, motor disabled", after_s=called_s)
    status = stand.state("SHUTOFF")
    assert not status.motor_enabled and status.mechanism == 4 and status.shutoff_count == 1
    held_s = stand.sim_time_s() + 0.2
    stand.wait(lambda: stand.sim_time_s() > held_s, "0.2 s of simulated time")
    assert all(motor_at_zero(m) for m in stand.truth if stamp_s(m) > held_s - 0.15), "latched"

    # Re-arm: refused without the encoder confirmation, then accepted; the current comes back.
    refused = stand.call(rearm, Rearm.Request(area_clear=True, encoder_recalibrated=False))
    assert not refused.success and "encoder_recalibrated" in refused.message
    assert refused.state == SafetyStatus.STATE_SHUTOFF
    accepted = stand.call(rearm, Rearm.Request(area_clear=True, encoder_recalibrated=True,
                                               operator_note="graph test"))
    assert accepted.success, accepted.message
    rearmed_s = stand.sim_time_s()
    stand.state("ARMED")
    stand.plant(applying(0.1), "0.1 A applied again after the re-arm", after_s=rearmed_s)
    assert sum(c.llc_rearm for c in stand.commands) == 1  # the LLC re-arm went out exactly once


def test_learning_boundary_crossing_gives_the_restoring_current(launch, spawn, ros_node, wait_for) -> None:
    from sea_msgs.msg import CurrentCommand

    # The worst agent for the boundary: +-0.75 A along the motion, pumping energy into every swing.
    stand = Stand(launch, spawn, ros_node, wait_for, agent_a=0.0, agent={"pump_a": 0.75})

    def restoring_on(side: float):
        # The plant gets the restoring current, of the sign of -q, while q is beyond the boundary band.
        return lambda m: (m.commanded_current_a == -side * 0.2 and side * m.q_measured_rad > 0.2
                          and abs(m.motor_current_a + side * 0.2) < 0.02)

    stand.plant(restoring_on(+1.0), "-0.2 A restoring current beyond +0.25 rad")
    stand.plant(restoring_on(-1.0), "+0.2 A restoring current beyond -0.25 rad")
    # ... and the agent back in control inside the band, on both sides, several times over.
    stand.wait(lambda: stand.status and stand.status[-1].boundary_count >= 4, "four boundary excursions")
    back = stand.state("ARMED")
    assert back.estop_count == 0
    boundary_cmds = [c for c in stand.commands if c.limit == CurrentCommand.LIMIT_BOUNDARY]
    assert {c.current_a for c in boundary_cmds} == {-0.2, 0.2}
    assert all(abs(c.requested_a) in (0.0, 0.75) for c in boundary_cmds)  # overridden, not added
    # The boundary holds: the pumping never reaches the e-stop limit, in either layer.
    assert not any(m.estop_latched for m in stand.truth)
    assert max(abs(m.q_measured_rad) for m in stand.truth) < 0.35
    assert all(s.estop_count == 0 for s in stand.status)


def test_driving_past_the_estop_limit_trips_both_layers(launch, spawn, ros_node, wait_for) -> None:
    from sea_msgs.msg import SafetyStatus
    from sea_msgs.srv import Rearm

    # Boundary off, so 0.75 A drives the pendulum straight through 0.35 rad.
    stand = Stand(launch, spawn, ros_node, wait_for, agent_a=0.75, safety={"boundary_enabled": False})
    status = stand.state("ESTOP")
    assert "0.35 rad" in status.reason and status.estop_count == 1
    tripped = stand.plant(lambda m: m.estop_latched, "the LLC's e-stop latched")
    stand.plant(lambda m: motor_at_zero(m) and not m.motor_enabled, "motor off", after_s=stamp_s(tripped))
    assert max(abs(m.q_measured_rad) for m in stand.truth) > 0.35
    # Both stay latched; re-arm (agent asking for nothing now) clears both layers.
    stand.set_agent_current(0.0)
    rearm = ros_node.create_client(Rearm, "/safety/rearm")
    stand.wait(rearm.service_is_ready, "the re-arm service")
    # The pendulum swings on freely (lightly damped); a re-arm while |q| > 0.35 rad would be refused.
    # Wait until a whole swing period (about 1.1 s) stayed inside 0.3 rad.
    def settled() -> bool:
        now = stand.sim_time_s()
        recent = [abs(m.q_measured_rad) for m in stand.truth if stamp_s(m) > now - 1.2]
        return now - stamp_s(tripped) > 1.2 and max(recent) < 0.3

    stand.wait(settled, "the swing to settle inside 0.3 rad")
    answer = stand.call(rearm, Rearm.Request(area_clear=True))
    assert answer.success and answer.state == SafetyStatus.STATE_ARMED, answer.message
    stand.plant(lambda m: not m.estop_latched and m.motor_enabled, "the LLC re-armed by llc_rearm",
                after_s=stand.sim_time_s())


# One process killed per graph: after a SIGKILL, Fast DDS's shared-memory transport keeps the dead
# participant's readers until their lease expires (eProsima/Fast-DDS#5469, #2811), which can stall a
# restarted node's traffic for a while; recovery from that is DDS's business, not what is tested here.
# Each test measures from the tick of the last command that still carried the current to the first
# plant sample with the motor at zero, both on the LLC's clock.
def test_sigkill_of_the_agent_leaves_the_motor_at_zero(launch, spawn, ros_node, wait_for) -> None:
    from sea_msgs.msg import CurrentCommand

    stand = Stand(launch, spawn, ros_node, wait_for, agent_a=0.1)
    stand.plant(applying(0.1), "0.1 A applied")
    stand.kill("agent")
    # The supervisor answers with zero once three ticks went unanswered.
    span_s = stand.zero_after_last_command(
        lambda c: c.limit == CurrentCommand.LIMIT_NONE and c.current_a == 0.1,
        lambda m: motor_at_zero(m) and m.commanded_current_a == 0.0, "zero after the agent died",
        complete=lambda cmds: any(c.limit == CurrentCommand.LIMIT_STALE for c in cmds))
    assert span_s <= 0.06 + 1e-9, f"{span_s:.3f} s at 0.1 A without an agent (3 unanswered ticks + 1 allowed)"
    status = stand.state("STALE")
    assert "agent" in status.reason and status.mechanism == CurrentCommand.LIMIT_STALE


def test_a_stopped_scripted_agent_signs_off_and_its_silence_is_no_stale(launch, spawn, ros_node, wait_for) -> None:
    stand = Stand(launch, spawn, ros_node, wait_for, agent_a=0.1)
    stand.plant(applying(0.1), "0.1 A applied")
    before = len(stand.status)
    agent = stand.procs["agent"]
    agent.send(signal.SIGINT)  # type: ignore[attr-defined]
    assert agent.proc.wait(30) == 0  # type: ignore[attr-defined]
    status = stand.state("DISARMED")
    assert "signed off" in status.reason, status.reason
    stopped_s = stand.sim_time_s()
    stand.plant(lambda m: motor_at_zero(m) and m.commanded_current_a == 0.0, "zero after the sign-off")
    stand.plant(lambda m: stamp_s(m) > stopped_s + 1.0, "a second of stand time after the stop")
    assert [s.state_name for s in stand.status[before:] if s.state_name == "STALE"] == []
    assert stand.status[-1].state_name == "DISARMED"


def test_sigkill_of_sea_safety_leaves_the_motor_at_zero(launch, spawn, ros_node, wait_for) -> None:
    stand = Stand(launch, spawn, ros_node, wait_for, agent_a=0.1)
    stand.plant(applying(0.1), "0.1 A applied")
    stand.kill("safety")
    # The driver's watchdog sends zero with the motor disabled.
    span_s = stand.zero_after_last_command(
        lambda c: True, lambda m: motor_at_zero(m) and not m.motor_enabled and m.commanded_current_a == 0.0,
        "the driver's watchdog zero")
    # Stamps are whole 10 ms ticks: 0.08 may come out as 0.0800000000000054.
    assert span_s <= 0.08 + 1e-9, f"{span_s:.3f} s at 0.1 A without sea_safety (50 ms watchdog + 2 ticks allowed)"


def test_sigkill_of_sea_driver_leaves_the_motor_at_zero(launch, spawn, ros_node, wait_for) -> None:
    stand = Stand(launch, spawn, ros_node, wait_for, agent_a=0.1)
    stand.plant(applying(0.1), "0.1 A applied")
    stand.kill("driver")
    # The LLC's own watchdog switches the motor off (the last command answered the last tick it published).
    span_s = stand.zero_after_last_command(
        lambda c: True, lambda m: motor_at_zero(m) and not m.motor_enabled and m.status_flags & STATUS_WATCHDOG,
        "the LLC's watchdog")
    assert span_s <= 0.08 + 1e-9, f"{span_s:.3f} s at 0.1 A without sea_driver (50 ms LLC watchdog + 2 ticks allowed)"


def test_a_restarted_driver_latches_the_supervisor_until_re_armed(launch, spawn, ros_node, wait_for) -> None:
    from sea_msgs.srv import Rearm

    stand = Stand(launch, spawn, ros_node, wait_for, agent_a=0.1)
    rearm = ros_node.create_client(Rearm, "/safety/rearm")
    stand.wait(rearm.service_is_ready, "the re-arm service")
    stand.plant(applying(0.1), "0.1 A applied")
    killed_s = stand.kill("driver")
    stand.start_driver()
    status = stand.state("SHUTOFF")
    assert "driver restarted" in status.reason and not status.motor_enabled, status.reason
    # The new driver's ticks flow, the agent answers them, and the motor stays at zero: nothing resumes it.
    stand.wait(lambda: stand.sim_time_s() > killed_s + 1.0, "a second of stand time with the new driver")
    assert all(motor_at_zero(m) for m in stand.truth if stamp_s(m) > killed_s + 0.1), "latched at zero"
    assert stand.status[-1].state_name == "SHUTOFF"
    # The stand's clock runs on before the new driver's ticks reach the supervisor (DDS discovery of the new
    # publishers; seconds on a loaded machine): until then it refuses, as it must. Asked again after each
    # of its reports, it accepts once they are in.
    refusals: list[str] = []
    reports = [len(stand.status)]

    def rearmed() -> bool:
        if refusals and len(stand.status) == reports[0]:
            return False
        reports[0] = len(stand.status)
        answer = stand.call(rearm, Rearm.Request(area_clear=True, encoder_recalibrated=True))
        if not answer.success:
            refusals.append(answer.message)
        return answer.success

    stand.wait(rearmed, "the re-arm to be accepted with the new driver's ticks")
    assert all(m == "refused: sensor data is stale, the limits cannot be checked" for m in refusals), refusals
    stand.state("ARMED")
    stand.plant(applying(0.1), "0.1 A applied after the re-arm", after_s=stand.sim_time_s())


def test_restarting_the_driver_and_the_agent_again_and_again_never_wedges_the_supervisor(
        launch, spawn, ros_node, wait_for) -> None:
    """Each restart latches; each re-arm must give the agent the motor back within seconds, never a refusal
    for a writer that is gone (a restarted participant, a stale endpoint, discovery order)."""
    from sea_msgs.srv import Rearm

    stand = Stand(launch, spawn, ros_node, wait_for, agent_a=0.1)
    rearm = ros_node.create_client(Rearm, "/safety/rearm")
    stand.wait(rearm.service_is_ready, "the re-arm service")
    stand.plant(applying(0.1), "0.1 A applied")
    contested: list[str] = []
    for round_ in range(6):
        stand.kill("driver")
        if round_ % 2:
            stand.kill("agent")
            stand.start_agent(0.1)
        stand.start_driver()
        stand.state("SHUTOFF")

        def rearmed() -> bool:
            return stand.call(rearm, Rearm.Request(area_clear=True, encoder_recalibrated=True)).success

        stand.wait(rearmed, f"round {round_}: a re-arm accepted")
        armed_by = stand.sim_time_s()
        stand.wait(lambda: stand.status and stand.status[-1].state_name == "ARMED",
                   f"round {round_}: ARMED after the re-arm", timeout_s=20.0)
        stand.plant(applying(0.1), f"round {round_}: 0.1 A applied", after_s=armed_by)
        contested += [s.reason for s in stand.status if "writer(s)" in s.reason]
    print("contested reasons seen:", sorted(set(contested)))


def test_a_rogue_commander_on_current_cmd_never_reaches_the_motor(launch, spawn, ros_node, wait_for) -> None:
    import rclpy

    from sea_common.qos import COMMAND_PUB_QOS
    from sea_msgs.msg import CurrentCommand, ForceStamped

    stand = Stand(launch, spawn, ros_node, wait_for, agent_a=0.1)
    stand.plant(applying(0.1), "0.1 A applied")
    # The rogue: 1.2 A, source SAFETY, the llc_seq of each tick, from a node of its own.
    rogue_node = rclpy.create_node("rogue_commander", context=ros_node.context)
    rogue = rogue_node.create_publisher(CurrentCommand, "/current_cmd", COMMAND_PUB_QOS)
    live = [True]

    def answer_every_tick(m) -> None:
        if live[0]:
            with contextlib.suppress(Exception):  # destroyed under the probe's executor thread at the end
                rogue.publish(CurrentCommand(llc_seq=m.llc_seq, current_a=1.2, motor_enable=True,
                                             source=CurrentCommand.SOURCE_SAFETY))

    ros_node.create_subscription(ForceStamped, "/sea/force", answer_every_tick, probe_qos())
    started_s = stand.sim_time_s()
    stand.plant(lambda m: motor_at_zero(m) and m.commanded_current_a == 0.0, "zero while the rogue exists",
                after_s=started_s)
    held_s = stand.sim_time_s() + 0.5
    stand.wait(lambda: stand.sim_time_s() > held_s, "0.5 s of simulated time with the rogue")
    live[0] = False
    rogue_node.destroy_node()
    gone_s = stand.sim_time_s()
    stand.plant(applying(0.1), "0.1 A applied again once the rogue is gone", after_s=gone_s)
    # The motor never saw the rogue's 1.2 A, nor anything beyond the agent's limit.
    assert max(abs(m.commanded_current_a) for m in stand.truth) <= 0.1 + 1e-9
    assert max(abs(m.motor_current_a) for m in stand.truth) < 0.75


def test_an_llc_reboot_late_and_early_latches_the_supervisor_until_re_armed(launch, spawn, ros_node,
                                                                             wait_for) -> None:
    from std_msgs.msg import UInt32
    from std_srvs.srv import Trigger

    from sea_driver.driver_node import LLC_CLOCK_RESYNC_S
    from sea_msgs.srv import Rearm

    stand = Stand(launch, spawn, ros_node, wait_for, agent_a=0.1)
    restarts: list = []
    ros_node.create_subscription(UInt32, "/sea/llc_restart", restarts.append, probe_qos())
    reboot = ros_node.create_client(Trigger, "/sea_sim/llc_reboot")
    rearm = ros_node.create_client(Rearm, "/safety/rearm")
    stand.wait(lambda: reboot.service_is_ready() and rearm.service_is_ready(), "the services")
    stand.plant(applying(0.1), "0.1 A applied")

    # Late: the LLC ran for seconds (hundreds of ticks) before it reboots. Waited for: on a fast machine the
    # stand applied 0.1 A at 0.8 s, and a driver started after an LLC that rebooted within 1 s of simulated
    # time takes its clock as unrestarted (LLC_CLOCK_RESYNC_S: ticks stamped up to 1 s behind /clock).
    stand.wait(lambda: stand.sim_time_s() > 2.0 + LLC_CLOCK_RESYNC_S, "the LLC running for seconds")
    rebooted_s = stand.sim_time_s()
    assert stand.call(reboot, Trigger.Request()).success
    status = stand.state("SHUTOFF")
    assert "LLC restarted" in status.reason and not status.motor_enabled
    stand.plant(lambda m: motor_at_zero(m) and m.commanded_current_a == 0.0, "zero after the reboot",
                after_s=rebooted_s)
    # Early: again 0.2 s of stand time into the new LLC's life (its seq still far below the old one).
    stand.wait(lambda: stand.sim_time_s() > rebooted_s + 0.2, "0.2 s after the reboot")
    assert stand.call(reboot, Trigger.Request()).success
    stand.wait(lambda: len(restarts) >= 2, "the driver's report of the second restart")
    assert [m.data for m in restarts] == [1, 2]
    held_s = stand.sim_time_s() + 0.3
    stand.wait(lambda: stand.sim_time_s() > held_s, "0.3 s latched")
    assert all(motor_at_zero(m) for m in stand.truth if stamp_s(m) > rebooted_s + 0.1), "latched at zero"
    assert stand.status[-1].state_name == "SHUTOFF"

    # Only an operator's re-arm (encoder confirmed) brings the agent's current back.
    refused = stand.call(rearm, Rearm.Request(area_clear=True, encoder_recalibrated=False))
    assert not refused.success
    accepted = stand.call(rearm, Rearm.Request(area_clear=True, encoder_recalibrated=True))
    assert accepted.success, accepted.message
    stand.state("ARMED")
    stand.plant(applying(0.1), "0.1 A applied after the re-arm", after_s=stand.sim_time_s())
    # Simulated time ran on across both reboots (the driver's stamps continue the LLC's clock).
    stamps = [stamp_s(m) for m in stand.truth]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    # A driver started after the reboots stamps its ticks in simulated time too, not on the rebooted LLC's
    # clock (which began again at the reboot): the soak found a restarted driver's ticks 821 s behind /clock.
    stand.kill("driver")
    stand.tick_stamp_s.clear()
    stand.start_driver()
    stand.wait(lambda: len(stand.tick_stamp_s) > 20, "ticks from the restarted driver")
    newest_tick_s, now_s = max(stand.tick_stamp_s.values()), stand.sim_time_s()
    assert abs(now_s - newest_tick_s) < 0.5, (newest_tick_s, now_s, stand.procs["driver"].output()[-1500:])


def test_two_agents_are_both_refused_and_a_second_supervisor_does_not_start(launch, spawn, ros_node,
                                                                             wait_for) -> None:
    stand = Stand(launch, spawn, ros_node, wait_for, agent_a=0.1)
    stand.plant(applying(0.1), "0.1 A applied")
    # A second agent by mistake (0.5 A): the supervisor refuses both, zero current, the reason says why.
    second = launch("sea_bringup", "scripted_agent", params={"use_sim_time": True, "current_a": 0.5},
                    name="second_agent")
    status = stand.wait(lambda: next((s for s in reversed(stand.status) if "/agent/current_cmd" in s.reason),
                                     None), "the supervisor refusing two agents")
    assert status.state_name == "STALE" and "2 writer(s)" in status.reason
    refused_s = stand.sim_time_s()
    stand.plant(lambda m: motor_at_zero(m) and m.commanded_current_a == 0.0, "zero with two agents",
                after_s=refused_s)
    # An announcement of an older supervisor from a writer that serves no /remote_shutoff (a stray or a
    # forgery) stops nothing: the supervisor says so, forgets it once it is not repeated, and serves on.
    from std_msgs.msg import Header

    forger = ros_node.create_publisher(Header, "/safety/supervisor_start", probe_qos(latched=True))
    safety = stand.procs["safety"]

    def forge_and_look() -> bool:
        forger.publish(Header(frame_id="forged"))  # stamp 0: older than any supervisor; again till heard
        return "(forged), but no other server of /remote_shutoff" in safety.output()

    stand.wait(forge_and_look, "the supervisor naming the forged announcement")
    ros_node.destroy_publisher(forger)
    stand.wait(lambda: "forged not heard for" in safety.output(), "the supervisor forgetting it")
    assert safety.alive()
    # A second supervisor on the same domain is a start-up error (status 2), not a race. Its look before
    # serving is cut to nothing here: in CI a loaded machine's discovery took longer than the default 1 s
    # and it served; the first one's start announcement must stop it all the same, and only it.
    other = launch("sea_safety", "supervisor", params={"use_sim_time": True, "discovery_wait_s": 0.0},
                   name="second_supervisor")
    try:
        stand.wait(lambda: not other.alive(), "the second supervisor stopping itself", timeout_s=60)
    except pytest.fail.Exception:
        print("---- second_supervisor ----\n" + other.output()[-3000:])
        raise
    assert other.proc.returncode == 2, other.output()[-2000:]
    assert "another supervisor" in other.output()
    assert stand.procs["safety"].proc.poll() is None, "the first supervisor stopped too"
    # The second agent goes: the first is heard again (after STALE: its next command arms).
    assert second.stop() == 0
    gone_s = stand.sim_time_s()
    stand.plant(applying(0.1), "0.1 A applied again with one agent", after_s=gone_s)
    assert not any(abs(m.commanded_current_a - 0.5) < 1e-9 for m in stand.truth), "0.5 A never applied"
