"""The sea_sim node: the simulated stand (SeaPlant behind SimulatedLlc) on the LLC's UDP protocol.

Threads, and why: the 400 Hz LLC loop runs in a dedicated thread, not on a ROS timer. A Python
timer at 400 Hz costs an executor round trip per cycle and jitters by milliseconds, and in
lockstep the loop must block until the driver answers a tick, which would block the executor and
with it the /sea_sim/estop_switch service. The loop thread blocks on its UDP socket with short
timeouts (at most 50 ms), so it wakes at once when a datagram arrives, paces realtime/scaled
modes, and notices a stop request promptly. It publishes /clock, /sea_sim/ground_truth and
/diagnostics itself (rclpy publishers may be used from any thread). The executor thread only
serves the emergency stop switch; the two share the LLC under one lock, which the loop never
holds while it waits on the socket.

Clock modes (docs/architecture.md): ``realtime`` (wall-clock pacing, no /clock), ``lockstep``
(publish /clock, send the tick datagram, wait for the command answering it or
lockstep_timeout_s of wall time, then simulate the next 10 ms as 4 LLC cycles) and ``scaled``
(wall clock times speed_factor, /clock published, no waiting).
"""

from __future__ import annotations

import dataclasses
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_srvs.srv import SetBool, Trigger

from sea_common import topics
from sea_common.node_main import run_node
from sea_common.params import ParameterError, accept_runtime_parameters, declare_config, param, param_specs
from sea_common.qos import SENSOR_PUB_QOS
from sea_common.realtime import RealtimeParams
from sea_msgs.msg import PlantTruth
from sea_sim.llc import CycleOutput, LlcConfig, LlcError, SimulatedLlc
from sea_sim.plant import PlantParams

NODE_NAME = "sea_sim"
CLOCK_MODES = ("realtime", "lockstep", "scaled")
CYCLES_PER_TICK = 4
# Larger than any datagram UDP can carry, so an oversized one is seen whole and counted as such.
_RECV_BUFFER = 65536
# Longest the loop thread blocks on its socket before it looks at the stop flag [s].
_MAX_BLOCK_S = 0.05
# Realtime/scaled: if the loop falls this far behind the wall clock, it re-anchors instead of
# bursting cycles to catch up (a burst would feed the driver a flood of stale states) [s].
_MAX_LAG_S = 0.1

# /clock: keep-last 1 (only the newest time matters); reliable, which serves both the best-effort
# subscription of rclpy's TimeSource and reliable ones.
CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


@dataclass(frozen=True)
class SimParams(LlcConfig, RealtimeParams):
    """Every parameter of the node: the LLC's (LlcConfig), realtime_priority, the node's own, and the plant's
    as ``plant.*``."""

    host: str = param("127.0.0.1", "Local address the simulated LLC receives command datagrams on")
    port: int = param(47200, "UDP port the simulated LLC receives command datagrams on", low=1, high=65535)
    driver_host: str = param("127.0.0.1", "Address state datagrams are sent to (sea_driver)")
    driver_port: int = param(47201, "UDP port state datagrams are sent to", low=1, high=65535)
    clock_mode: str = param("realtime", "realtime: wall-clock pacing; lockstep: publish /clock and wait for "
                            "each tick's answer; scaled: wall clock times speed_factor", choices=CLOCK_MODES)
    speed_factor: float = param(1.0, "Simulated seconds per wall second in scaled mode", "", 0.01, 1000.0)
    lockstep_timeout_s: float = param(0.25, "Lockstep: wall time to wait for a tick's answer before time goes "
                                      "on as if the command was lost", "s", 0.001, 10.0)
    initial_q_rad: float = param(0.0, "True joint angle at start", "rad", -0.3, 0.3)
    encoder_offset_rad: float = param(0.0, "Joint-encoder offset put on the plant at start (an evaluation's "
                                      "encoder slip: the LLC, the driver and every node see q plus it); set "
                                      "while running, the encoder slips to it (0: recalibrated)", "rad",
                                      -0.3, 0.3)
    diagnostics_period_s: float = param(1.0, "Period of /diagnostics (wall clock)", "s", 0.1, 60.0)
    plant: PlantParams = field(default_factory=PlantParams)  # parameters plant.<field>


PARAMS = param_specs(SimParams)
# Faults that may be injected while the node runs (`ros2 param set /sea_sim NAME VALUE`): a burst of
# packet loss, an encoder slip and its recalibration. Every other parameter is read at start only.
RUNTIME_PARAMS = ("command_loss_prob", "state_loss_prob", "encoder_offset_rad")


def stamp_from_seconds(t_s: float) -> Time:
    """A builtin_interfaces/Time from seconds (rounded to the nanosecond; negative clamps to 0)."""
    ns = max(0, round(t_s * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class SimNode(Node):
    """The simulated LLC and plant: UDP to the driver, ground truth and /clock to ROS."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        p = declare_config(self, SimParams)
        try:
            self._llc = SimulatedLlc(p.plant, p, q0_rad=p.initial_q_rad,  # a SimParams is the LlcConfig
                                     encoder_offset_rad=p.encoder_offset_rad)
        except LlcError as exc:  # cycle_s against the plant's integration step: two parameters together
            raise ParameterError(str(exc)) from exc
        self._mode = p.clock_mode
        self._speed = p.speed_factor if self._mode == "scaled" else 1.0
        self._lockstep_timeout_s = p.lockstep_timeout_s
        self._diag_period_s = p.diagnostics_period_s
        self._driver_addr = (p.driver_host, p.driver_port)
        self._simulated_time = self._mode in ("lockstep", "scaled")
        if self.get_parameter("use_sim_time").value:
            if self._simulated_time:
                # This node is the clock: its stamps come from the LLC's time, never from its ROS clock, and
                # subscribing to its own /clock would cost a delivery per tick (a bring-up passes
                # use_sim_time to every node alike).
                self.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, False)])
            else:
                self.get_logger().warning("use_sim_time is true but clock_mode is realtime: no /clock is published")

        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((p.host, p.port))
        except OSError as exc:
            self._sock.close()
            # A set-up error like a bad value (exit status 2), as the driver's own bind.
            raise ParameterError(f"parameter 'port': cannot bind UDP {p.host}:{p.port} "
                                 f"({exc.strerror or exc})") from exc

        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._send_errors = 0
        self._recv_errors = 0
        self._lockstep_timeouts = 0
        self._overruns = 0
        self._ticks = 0
        self._wall_start = time.monotonic()

        self._truth_pub = self.create_publisher(PlantTruth, topics.GROUND_TRUTH.name, SENSOR_PUB_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS.name, 10)
        self._clock_pub = (self.create_publisher(Clock, topics.CLOCK_TOPIC.name, CLOCK_QOS)
                           if self._simulated_time else None)
        # The paper's safety mechanism 4, the emergency stop switch.
        self.create_service(SetBool, topics.ESTOP_SWITCH.name, self.on_estop_switch)
        # A fault for tests and the soak: the simulated LLC reboots (seq and clock from zero, latches lost).
        self.create_service(Trigger, topics.LLC_REBOOT.name, self.on_llc_reboot)

        accept_runtime_parameters(self, PARAMS, RUNTIME_PARAMS, self._apply_runtime)

        self._thread = threading.Thread(target=self._run, name="sea_sim_llc", daemon=True)
        self._thread.start()
        self.get_logger().info(
            f"simulated LLC on udp://{p.host}:{p.port} -> {self._driver_addr[0]}:{self._driver_addr[1]}, "
            f"clock_mode={self._mode}" + (f" x{self._speed}" if self._mode == "scaled" else "")
        )

    # ---- ROS side ---------------------------------------------------------------------

    def on_llc_reboot(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Reboot the simulated LLC between two cycles (a fault to test the graph's answer to it)."""
        with self._lock:
            self._llc.reboot()
        self.get_logger().warning("simulated LLC rebooted: seq and LLC clock from zero, e-stop latch lost")
        response.success, response.message = True, "LLC rebooted"
        return response

    def _apply_runtime(self, values: dict[str, Any]) -> None:
        """A fault injected while running (RUNTIME_PARAMS), between two LLC cycles."""
        loss = {k: v for k, v in values.items() if k in ("command_loss_prob", "state_loss_prob")}
        with self._lock:
            if loss:
                self._llc.config = dataclasses.replace(self._llc.config, **loss)
            if "encoder_offset_rad" in values:
                self._llc.plant.set_encoder_offset(values["encoder_offset_rad"])

    def on_estop_switch(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        """Flip the emergency stop switch: data=true presses it (motor power severed)."""
        with self._lock:
            self._llc.set_power_switch(bool(request.data))
        response.success = True
        response.message = ("switch pressed: motor power severed" if request.data
                            else "switch released: motor power available")
        self.get_logger().warning(f"emergency stop {response.message}")
        return response

    def stop(self) -> None:
        """Stop the loop thread and close the socket (idempotent)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        self._sock.close()

    # ---- the loop thread --------------------------------------------------------------

    def _run(self) -> None:
        try:
            self._loop()
        except Exception as exc:  # the loop must never die silently: the stand would keep its last command
            if self._stop.is_set() or not self.context.ok():
                return  # shutting down: the socket and the publishers go away under the loop
            self.get_logger().fatal(f"LLC loop crashed: {exc!r}; motor power severed")
            with self._lock:
                self._llc.set_power_switch(True)
            raise

    def _loop(self) -> None:
        cycle_s = self._llc.config.cycle_s
        wall_per_cycle = cycle_s / self._speed
        next_wall = time.monotonic()
        next_diag = next_wall + self._diag_period_s
        while not self._stop.is_set():
            with self._lock:
                out = self._llc.begin_cycle()
                if out.is_tick:
                    self._on_tick(out)
            self._send(out)
            if self._mode == "lockstep":
                if out.is_tick and not out.lost:
                    self._wait_for_answer(out.state.seq)
                else:
                    self._drain(deadline=None)
            else:
                next_wall += wall_per_cycle
                now = time.monotonic()
                if now - next_wall > _MAX_LAG_S:
                    self._overruns += 1
                    next_wall = now
                self._drain(deadline=next_wall)
            with self._lock:
                self._llc.end_cycle()
            if time.monotonic() >= next_diag:
                next_diag = time.monotonic() + self._diag_period_s
                self._publish_diagnostics()

    def _on_tick(self, out: CycleOutput) -> None:
        """At each tick: /clock first (simulated modes), then ground truth (100 Hz)."""
        self._ticks += 1
        t = out.world_time_s  # not the LLC clock: it restarts on an LLC reboot, simulated time must not
        stamp = stamp_from_seconds(t) if self._simulated_time else self.get_clock().now().to_msg()
        if self._clock_pub is not None:
            self._clock_pub.publish(Clock(clock=stamp))
        truth = self._llc.truth()
        msg = PlantTruth()
        msg.header.stamp = stamp
        msg.header.frame_id = "sea_joint"
        msg.q_true_rad = float(truth.q_true_rad[0])
        msg.q_dot_true_rad_s = float(truth.q_dot_true_rad_s[0])
        msg.q_measured_rad = out.state.q_joint_rad
        msg.encoder_offset_rad = float(truth.encoder_offset_rad[0])
        msg.force_true_n = float(truth.force_true_n[0])
        msg.motor_pos_rad = float(truth.motor_pos_rad[0])
        msg.motor_current_a = float(truth.motor_current_a[0])
        msg.commanded_current_a = self._llc.commanded_current_a
        msg.motor_enabled = self._llc.motor_enabled
        msg.estop_latched = self._llc.estop_latched
        msg.power_switch_on = self._llc.power_switch_on
        msg.status_flags = out.state.status_flags
        self._truth_pub.publish(msg)

    def _send(self, out: CycleOutput) -> None:
        if out.lost:
            return
        try:
            self._sock.sendto(out.state.pack(), self._driver_addr)
        except OSError:
            # Nobody listening yet (ICMP port unreachable) or a transient error: a real LLC keeps
            # sending regardless; count it.
            self._send_errors += 1

    def _receive_one(self, timeout_s: float | None) -> int | None:
        """Receive and hand over at most one datagram; returns the tick it answers, if any.

        timeout_s None: do not block. Raises TimeoutError (BlockingIOError) when nothing came.
        """
        self._sock.settimeout(timeout_s if timeout_s is not None else 0.0)
        try:
            data = self._sock.recv(_RECV_BUFFER)
        except (TimeoutError, BlockingIOError):
            raise
        except OSError:
            self._recv_errors += 1  # e.g. ECONNREFUSED from an earlier send: not a datagram
            return None
        with self._lock:
            receipt = self._llc.receive_datagram(data)
        return receipt.answers

    def _drain(self, deadline: float | None) -> None:
        """Hand over every waiting datagram; with a deadline, keep listening until it (pacing)."""
        while not self._stop.is_set():
            if deadline is None:
                timeout = None
            else:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    timeout = None
                else:
                    timeout = min(remaining, _MAX_BLOCK_S)
            try:
                self._receive_one(timeout)
            except (TimeoutError, BlockingIOError):
                if timeout is None:
                    return

    def _wait_for_answer(self, seq: int) -> None:
        """Lockstep: block until a command answers tick seq, or lockstep_timeout_s of wall time."""
        deadline = time.monotonic() + self._lockstep_timeout_s
        while not self._stop.is_set():
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                self._lockstep_timeouts += 1
                return
            try:
                if self._receive_one(min(remaining, _MAX_BLOCK_S)) == seq:
                    return
            except (TimeoutError, BlockingIOError):
                continue

    def _publish_diagnostics(self) -> None:
        with self._lock:
            info: dict[str, Any] = self._llc.diagnostics()
        wall = time.monotonic() - self._wall_start
        info.update({
            "clock_mode": self._mode,
            "send_errors": self._send_errors,
            "recv_errors": self._recv_errors,
            "lockstep_timeouts": self._lockstep_timeouts,
            "realtime_overruns": self._overruns,
            "ticks": self._ticks,
            "sim_speed_x": round(info["llc_time_s"] / wall, 3) if wall > 0 else 0.0,
        })
        status = DiagnosticStatus(name="sea_sim: simulated LLC", hardware_id="sea_sim")
        if not info["power_switch_on"]:
            status.level, status.message = DiagnosticStatus.ERROR, "emergency stop switch pressed"
        elif info["estop_latched"]:
            status.level, status.message = DiagnosticStatus.ERROR, "e-stop latched"
        elif info["watchdog_active"]:
            status.level, status.message = DiagnosticStatus.WARN, "command watchdog: motor off"
        else:
            status.level, status.message = DiagnosticStatus.OK, "running"
        status.values = [KeyValue(key=k, value=str(v)) for k, v in info.items()]
        msg = DiagnosticArray()
        msg.header.stamp = (stamp_from_seconds(info["llc_time_s"]) if self._simulated_time
                            else self.get_clock().now().to_msg())
        msg.status = [status]
        self._diag_pub.publish(msg)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run sea_sim sim``."""
    return run_node(SimNode, args, name=NODE_NAME, close=SimNode.stop)


if __name__ == "__main__":
    sys.exit(main())
