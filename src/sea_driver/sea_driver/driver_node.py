"""The sea_driver node: LLC UDP protocol on one side, the 100 Hz sensor topics and /current_cmd on the other.

Threads, and why: the state datagrams are received by a dedicated thread that blocks in
``recv`` and publishes the three sensor topics straight from there. The receive path is what
paces the whole graph in simulated time (sea_sim waits for the answer to each tick), so it
must not queue behind the executor's wait set, timers or services; a blocking socket read
releases the GIL, costs nothing while idle, and wakes within microseconds. The executor
thread only runs the /current_cmd subscription (which sends the command datagram at once on
the same socket) and the 1 Hz diagnostics timer. The two threads share ``DriverCore``, which
holds one lock for the few microseconds each call takes.
"""

from __future__ import annotations

import math
import socket
import sys
import threading
from dataclasses import dataclass

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, UInt32

from sea_common import topics
from sea_common.commanders import CommanderGate, writers_from_graph
from sea_common.llc_protocol import CommandDatagram
from sea_common.node_main import run_node
from sea_common.params import ParameterError, declare_config, param, param_specs
from sea_common.qos import COMMAND_QOS, SENSOR_PUB_QOS, STATUS_QOS
from sea_common.realtime import RealtimeParams
from sea_driver.driver_core import DriverConfig, DriverCore, TickSample
from sea_msgs.msg import CurrentCommand, ForceStamped, JointDerivatives

NODE_NAME = "sea_driver"
# A datagram larger than this is oversized (counted malformed); the protocol's are 64 bytes.
_RECV_BUFFER = 2048
# How often the receive thread looks up from a silent socket to see whether it should stop [s].
_RECV_POLL_S = 0.1
# The one writer /current_cmd is forwarded from (docs/safety.md "One commander per topic").
COMMANDER_NODE = "/sea_safety"
# Graph re-check period when no command comes (steady clock) [s]: each check costs ~10 us.
_GRAPH_CHECK_S = 0.05

@dataclass(frozen=True)
class DriverParams(DriverConfig, RealtimeParams):
    """Every parameter of the node: the core's (DriverConfig), realtime_priority, and the node's own."""

    llc_host: str = param("127.0.0.1", "Address of the LLC (or sea_sim) that receives command datagrams")
    llc_port: int = param(47200, "UDP port the LLC receives command datagrams on", low=1, high=65535)
    local_host: str = param("127.0.0.1", "Local address the driver receives state datagrams on")
    local_port: int = param(47201, "UDP port the driver receives state datagrams on", low=1, high=65535)
    joint_name: str = param("sea_joint", "Joint name in /joint_states")
    stamp_source: str = param("auto", "Sensor stamps: auto (llc_time with use_sim_time, else ros_time), "
                              "llc_time (the LLC clock), ros_time (ROS time at arrival)",
                              choices=("auto", "llc_time", "ros_time"))
    diagnostics_period_s: float = param(1.0, "Period of /diagnostics, steady clock", "s", 0.1, 60.0)
    link_timeout_s: float = param(0.5, "No state datagram for this long (steady clock) reports the link down",
                                  "s", 0.01, 60.0)


PARAMS = param_specs(DriverParams)


# An LLC clock further than this from ROS time at the driver's first tick restarted before it [s].
LLC_CLOCK_RESYNC_S = 1.0


def stamp_from_seconds(t_s: float) -> Time:
    """A builtin_interfaces/Time from seconds (rounded to the nanosecond; negative clamps to 0)."""
    ns = max(0, round(t_s * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class DriverNode(Node):
    """Publishes the LLC's ticks, forwards /current_cmd, reports the link on /diagnostics."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        p = declare_config(self, DriverParams)
        self._params = p
        self._core = DriverCore(p)  # a DriverParams is the core's DriverConfig
        use_sim_time = bool(self.get_parameter("use_sim_time").value)
        self._stamp_llc = p.stamp_source == "llc_time" or (p.stamp_source == "auto" and use_sim_time)
        # LLC time -> ROS time in simulated time (_llc_stamp_offset_s); the LLC clock as it is otherwise.
        self._llc_offset_s: float | None = None if use_sim_time else 0.0
        self._llc_address = (p.llc_host, p.llc_port)
        self._last_counters: dict[str, int] = {}

        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((p.local_host, p.local_port))
        except OSError as exc:
            self._sock.close()
            raise ParameterError(
                f"parameter 'local_port': cannot bind {p.local_host}:{p.local_port} ({exc.strerror})"
            ) from exc
        self._sock.settimeout(_RECV_POLL_S)

        self._pub_joint = self.create_publisher(JointState, topics.JOINT_STATES.name, SENSOR_PUB_QOS)
        self._pub_force = self.create_publisher(ForceStamped, topics.FORCE.name, SENSOR_PUB_QOS)
        self._pub_deriv = self.create_publisher(JointDerivatives, topics.JOINT_DERIVATIVES.name, SENSOR_PUB_QOS)
        self._pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS.name, 10)
        self._pub_restart = self.create_publisher(UInt32, topics.LLC_RESTART.name, 10)
        self._pub_switch = self.create_publisher(Bool, topics.LLC_ESTOP_SWITCH.name, STATUS_QOS)
        self._switch_was_pressed = False
        self._gate = CommanderGate(topics.MOTOR_COMMAND.name, trusted_node=COMMANDER_NODE)
        self._sub_cmd = self.create_subscription(CurrentCommand, topics.MOTOR_COMMAND.name, self.on_current_cmd,
                                                 COMMAND_QOS)
        self.create_timer(_GRAPH_CHECK_S, self.on_graph_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
        # Diagnostics on the steady clock: they must keep coming when simulated time stands still.
        self.create_timer(p.diagnostics_period_s, self.on_diagnostics_timer,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))

        # Messages reused by the receive thread (its own; publish() serializes at once).
        self._msg_joint = JointState(name=[p.joint_name], position=[0.0], velocity=[0.0])
        self._msg_force = ForceStamped()
        self._msg_deriv = JointDerivatives()

        self._stop = threading.Event()
        self._rx_thread = threading.Thread(target=self._receive_loop, name="llc_rx", daemon=True)
        self._rx_thread.start()
        # realtime_priority: sea_common.node_main applies it once this constructor returned, so the
        # receive thread and the DDS threads all get it.
        self.get_logger().info(
            f"LLC at {p.llc_host}:{p.llc_port}, states on {p.local_host}:{p.local_port}, "
            f"stamps from {'the LLC clock' if self._stamp_llc else 'ROS time at arrival'}, "
            f"watchdog {p.cmd_timeout_s * 1e3:.0f} ms"
        )

    # ---- receive path (own thread) -------------------------------------------------------------
    def _receive_loop(self) -> None:
        buffer = bytearray(_RECV_BUFFER)
        view = memoryview(buffer)
        while not self._stop.is_set():
            try:
                n = self._sock.recv_into(buffer)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            # A datagram that fills the buffer was truncated by the kernel: its length still tells it apart.
            result = self._core.on_state(bytes(view[:n]))
            try:
                if result.llc_restarted:
                    # Before the tick: the supervisor latches on it (its latched state was the LLC's too).
                    self.get_logger().error("the LLC restarted (seq and clock went back): resynchronised")
                    self._pub_restart.publish(UInt32(data=self._core.counters.resyncs))
                if result.estop_switch is not None:
                    # Before the tick too: released, the motor has power again, and the supervisor
                    # must have latched on the press by then.
                    self._pub_switch.publish(Bool(data=result.estop_switch))
                    if result.estop_switch:
                        self._switch_was_pressed = True
                        self.get_logger().error("the LLC's e-stop switch is pressed: motor power severed")
                    elif self._switch_was_pressed:
                        self.get_logger().warning("the LLC's e-stop switch is released")
                    else:  # the first state datagram's: nothing was released (a WARN at every start misled)
                        self.get_logger().info("the LLC's e-stop switch is not pressed")
                if result.tick is not None:
                    self._publish_tick(result.tick)
            except Exception as exc:  # the receive path must outlive any one bad publish
                if self._stop.is_set() or not self.context.ok():
                    return  # shutting down: the publishers go away under this thread
                self.get_logger().error(f"publishing tick {result.tick.seq} failed: {exc!r}",
                                        throttle_duration_sec=5.0)
            if result.command is not None:
                self._send(result.command)

    def _llc_stamp_offset_s(self, llc_time_s: float) -> float | None:
        """LLC time -> ROS time, fixed at the first tick that comes with a clock (None before: no /clock
        yet). In simulated time the LLC clock is the simulated clock (offset 0) until the LLC reboots: its
        clock starts again from zero (this driver's core keeps its stamps running on), so a driver started
        after a reboot would stamp ticks far behind /clock (seen in the soak: 821 s behind). It then takes
        the offset to ROS time."""
        if self._llc_offset_s is None:
            now_ns = self.get_clock().now().nanoseconds
            if now_ns == 0:
                return None
            behind_s = now_ns / 1e9 - llc_time_s
            self._llc_offset_s = round(behind_s, 3) if abs(behind_s) > LLC_CLOCK_RESYNC_S else 0.0
            if self._llc_offset_s:
                self.get_logger().warning(f"the LLC clock is {self._llc_offset_s:.3f} s off ROS time (it "
                                          "restarted before this driver): stamps are shifted by that much")
        return self._llc_offset_s

    def _publish_tick(self, tick: TickSample) -> None:
        if self._stamp_llc:
            offset_s = self._llc_stamp_offset_s(tick.llc_time_s)
            if offset_s is None:
                return  # no /clock yet (the first ticks of a start): its stamp would be a guess
            stamp = stamp_from_seconds(tick.llc_time_s + offset_s)
        else:
            stamp = self.get_clock().now().to_msg()
        joint = self._msg_joint
        joint.header.stamp = stamp
        joint.position[0] = tick.q_rad
        joint.velocity[0] = tick.q_dot_rad_s
        force = self._msg_force
        force.header.stamp = stamp
        force.llc_seq = tick.seq
        force.force_n = tick.force_n
        deriv = self._msg_deriv
        deriv.header.stamp = stamp
        deriv.llc_seq = tick.seq
        deriv.q_dot_rad_s = tick.q_dot_rad_s
        deriv.q_ddot_rad_s2 = tick.q_ddot_rad_s2
        self._pub_joint.publish(joint)
        self._pub_force.publish(force)
        self._pub_deriv.publish(deriv)

    def _send(self, command: CommandDatagram) -> None:
        try:
            self._sock.sendto(command.pack(), self._llc_address)
        except OSError as exc:
            # The LLC being unreachable must not stop the receive path; it shows on /diagnostics.
            self.get_logger().warning(f"command datagram not sent: {exc}", throttle_duration_sec=5.0)

    # ---- command path (executor thread) ----------------------------------------------------------
    def on_current_cmd(self, msg: CurrentCommand, info: dict) -> None:
        """Forward the supervisor's command as a datagram answering ``msg.llc_seq``.

        Only from the supervisor's own writer, with no other writer on the topic (CommanderGate).
        """
        self.on_graph_timer()
        seq = info.get("publication_sequence_number")
        if not self._gate.admit(self._sub_cmd.handle.get_publisher_count(), seq):
            return
        stop_rearm = msg.limit in (CurrentCommand.LIMIT_ESTOP, CurrentCommand.LIMIT_SHUTOFF)
        command = self._core.on_command(msg.llc_seq, msg.current_a, msg.motor_enable, msg.llc_rearm,
                                        stop_rearm=stop_rearm)
        if command is not None:
            self._send(command)

    def on_graph_timer(self) -> None:
        """Re-check who writes /current_cmd; a second writer zeroes the motor (logged once)."""
        gate = self._gate
        writers = writers_from_graph(self.get_publishers_info_by_topic("/current_cmd"))
        if not gate.update(writers, self._sub_cmd.handle.get_publisher_count()):
            return
        self._core.set_contested(gate.contested)
        if gate.contested:
            self.get_logger().error(f"{gate.describe()}: only {COMMANDER_NODE} may command the motor; "
                                    "sending zero current until the other writer is gone")
        else:
            self.get_logger().info(f"{gate.describe()}: {gate.verdict.value}")

    # ---- diagnostics (executor thread, steady clock) ---------------------------------------------
    def on_diagnostics_timer(self) -> None:
        snap = self._core.snapshot()
        counters: dict[str, int] = snap["counters"]  # type: ignore[assignment]
        latency: dict[str, float] = snap["latency"]  # type: ignore[assignment]
        flags: dict[str, bool] = snap["flags"]  # type: ignore[assignment]
        now = self._core.clock.monotonic()
        last_arrival = snap["last_arrival_s"]
        silent_s = now - last_arrival if isinstance(last_arrival, float) and math.isfinite(last_arrival) \
            else math.inf
        grew = [k for k in ("lost", "malformed", "late", "duplicates", "tick_overruns", "watchdog_zeros",
                            "commands_stale", "commands_unknown", "commands_invalid")
                if counters[k] > self._last_counters.get(k, 0)]
        self._last_counters = dict(counters)

        link = DiagnosticStatus(name=f"{NODE_NAME}: LLC link",
                                hardware_id=f"llc {self._llc_address[0]}:{self._llc_address[1]}")
        if snap["contested"]:
            link.level = DiagnosticStatus.ERROR
            link.message = f"{self._gate.describe()}: sending zero current"
        elif silent_s > self._params.link_timeout_s:
            link.level = DiagnosticStatus.ERROR
            link.message = "no state datagrams" if math.isinf(silent_s) else \
                f"no state datagram for {silent_s:.1f} s"
        elif snap["watchdog_active"]:
            link.level = DiagnosticStatus.WARN
            link.message = "watchdog: no fresh /current_cmd, sending zero current"
        elif grew:
            link.level = DiagnosticStatus.WARN
            link.message = "since last report: " + ", ".join(grew)
        else:
            link.level = DiagnosticStatus.OK
            link.message = "ok"
        link.values = [KeyValue(key=k, value=str(v)) for k, v in counters.items()]
        link.values += [KeyValue(key=f"latency_{k}", value=f"{v:.3f}") for k, v in latency.items()]
        link.values.append(KeyValue(key="watchdog_active", value=str(snap["watchdog_active"])))
        link.values.append(KeyValue(key="rearm_pending", value=str(snap["rearm_pending"])))
        link.values += [KeyValue(key=f"commander_{k}", value=str(v))
                        for k, v in vars(self._gate.counters).items()]

        llc = DiagnosticStatus(name=f"{NODE_NAME}: LLC status", hardware_id=link.hardware_id)
        raised = [k for k in ("estop_latched", "llc_watchdog", "power_switch_off") if flags[k]]
        if raised:
            llc.level, llc.message = DiagnosticStatus.ERROR, ", ".join(raised)
        elif flags["current_limit"]:
            llc.level, llc.message = DiagnosticStatus.WARN, "current limit active"
        else:
            llc.level, llc.message = DiagnosticStatus.OK, "motor enabled" if flags["motor_enabled"] else \
                "motor disabled"
        llc.values = [KeyValue(key=k, value=str(v)) for k, v in flags.items()]
        llc.values += [KeyValue(key="status_flags", value=f"0x{snap['status_flags']:08x}"),
                       KeyValue(key="ack_cmd_seq", value=str(snap["ack_cmd_seq"])),
                       KeyValue(key="llc_time_s", value=f"{snap['llc_time_s']:.4f}")]

        array = DiagnosticArray(status=[link, llc])
        array.header.stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(array)

    # ---- shutdown -----------------------------------------------------------------------------------
    def destroy_node(self) -> None:
        """Stop receiving, leave the LLC with zero current and the motor disabled, close the socket."""
        self._stop.set()
        self._rx_thread.join(timeout=2 * _RECV_POLL_S + 1.0)
        last = self._core.shutdown_command()
        if last is not None:
            self._send(last)
        self._sock.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run sea_driver driver``."""
    return run_node(DriverNode, args, name=NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
