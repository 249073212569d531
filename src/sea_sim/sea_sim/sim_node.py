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

import socket
import sys
import threading
import time
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_srvs.srv import SetBool, Trigger

from sea_common.executor import make_executor
from sea_common.params import ParameterError, ParamSpec, declare_parameters
from sea_common.qos import SENSOR_PUB_QOS
from sea_common.spin import spin_until_shutdown
from sea_msgs.msg import PlantTruth
from sea_sim.llc import CycleOutput, LlcConfig, LlcError, SimulatedLlc
from sea_sim.plant import PlantError, PlantParams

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


def _node_specs() -> list[ParamSpec]:
    specs = [
        ParamSpec("host", "127.0.0.1", "Local address the simulated LLC receives command datagrams on"),
        ParamSpec("port", 47200, "UDP port the simulated LLC receives command datagrams on", low=1, high=65535),
        ParamSpec("driver_host", "127.0.0.1", "Address state datagrams are sent to (sea_driver)"),
        ParamSpec("driver_port", 47201, "UDP port state datagrams are sent to", low=1, high=65535),
        ParamSpec("clock_mode", "realtime", "realtime: wall-clock pacing; lockstep: publish /clock and wait "
                  "for each tick's answer; scaled: wall clock times speed_factor", choices=CLOCK_MODES),
        ParamSpec("speed_factor", 1.0, "Simulated seconds per wall second in scaled mode", low=0.01, high=1000.0),
        ParamSpec("lockstep_timeout_s", 0.25, "Lockstep: wall time to wait for a tick's answer before time "
                  "goes on as if the command was lost", unit="s", low=0.001, high=10.0),
        ParamSpec("cycle_s", 0.0025, "LLC cycle (400 Hz)", unit="s", low=0.0005, high=0.01),
        ParamSpec("estop_q_rad", 0.35, "LLC e-stop limit on the measured joint angle", unit="rad",
                  low=0.0, high=3.2),
        ParamSpec("estop_force_n", 1700.0, "LLC e-stop limit on the measured force", unit="N",
                  low=0.0, high=1e5),
        ParamSpec("watchdog_s", 0.05, "No valid command for this long (LLC time) -> motor off", unit="s",
                  low=0.001, high=10.0),
        ParamSpec("command_latency_s", 0.001, "Simulated PC -> LLC transport latency (LLC time)", unit="s",
                  low=0.0, high=1.0),
        ParamSpec("command_loss_prob", 0.001, "Probability that a command datagram is lost", low=0.0, high=1.0),
        ParamSpec("state_loss_prob", 0.001, "Probability that a state datagram is lost", low=0.0, high=1.0),
        ParamSpec("seed", 0, "Seeds the plant's noise and events and the packet loss", low=0, high=2**31 - 1),
        ParamSpec("initial_q_rad", 0.0, "True joint angle at start", unit="rad", low=-0.3, high=0.3),
        ParamSpec("diagnostics_period_s", 1.0, "Period of /diagnostics (wall clock)", unit="s",
                  low=0.1, high=60.0),
    ]
    for f in PlantParams.field_specs():
        specs.append(ParamSpec(
            f"plant.{f['name']}", f["default"], f["doc"], unit=f["unit"], low=f["low"], high=f["high"],
        ))
    return specs


PARAMS = _node_specs()


def stamp_from_seconds(t_s: float) -> Time:
    """A builtin_interfaces/Time from seconds (rounded to the nanosecond; negative clamps to 0)."""
    ns = max(0, round(t_s * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class SimNode(Node):
    """The simulated LLC and plant: UDP to the driver, ground truth and /clock to ROS."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        p = declare_parameters(self, PARAMS)
        try:
            plant = PlantParams.from_dict({k: v for k, v in p.items() if k.startswith("plant.")})
            config = LlcConfig(
                cycle_s=p["cycle_s"], estop_q_rad=p["estop_q_rad"], estop_force_n=p["estop_force_n"],
                watchdog_s=p["watchdog_s"], command_latency_s=p["command_latency_s"],
                command_loss_prob=p["command_loss_prob"], state_loss_prob=p["state_loss_prob"], seed=p["seed"],
            )
            self._llc = SimulatedLlc(plant, config, q0_rad=p["initial_q_rad"])
        except (PlantError, LlcError) as exc:
            raise ParameterError(str(exc)) from exc
        self._mode: str = p["clock_mode"]
        self._speed = p["speed_factor"] if self._mode == "scaled" else 1.0
        self._lockstep_timeout_s: float = p["lockstep_timeout_s"]
        self._diag_period_s: float = p["diagnostics_period_s"]
        self._driver_addr = (p["driver_host"], p["driver_port"])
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
            self._sock.bind((p["host"], p["port"]))
        except OSError as exc:
            self._sock.close()
            raise OSError(f"cannot bind UDP {p['host']}:{p['port']}: {exc.strerror or exc}") from exc

        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._send_errors = 0
        self._recv_errors = 0
        self._lockstep_timeouts = 0
        self._overruns = 0
        self._ticks = 0
        self._wall_start = time.monotonic()

        self._truth_pub = self.create_publisher(PlantTruth, "/sea_sim/ground_truth", SENSOR_PUB_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._clock_pub = self.create_publisher(Clock, "/clock", CLOCK_QOS) if self._simulated_time else None
        self.create_service(SetBool, "/sea_sim/estop_switch", self.on_estop_switch)
        # A fault for tests and the soak: the simulated LLC reboots (seq and clock from zero, latches lost).
        self.create_service(Trigger, "/sea_sim/llc_reboot", self.on_llc_reboot)

        self._thread = threading.Thread(target=self._run, name="sea_sim_llc", daemon=True)
        self._thread.start()
        self.get_logger().info(
            f"simulated LLC on udp://{p['host']}:{p['port']} -> {self._driver_addr[0]}:{self._driver_addr[1]}, "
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


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run sea_sim sim``."""
    rclpy.init(args=args)
    try:
        node = SimNode()
    except ParameterError as exc:
        print(f"{NODE_NAME}: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        sys.exit(2)
    except OSError as exc:
        print(f"{NODE_NAME}: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        sys.exit(1)
    except (KeyboardInterrupt, ExternalShutdownException):
        rclpy.try_shutdown()  # Ctrl-C while starting up
        return
    except Exception:
        if not rclpy.ok():
            return  # SIGINT/SIGTERM while starting up: rclpy shut the context down under us
        raise
    executor = make_executor()
    executor.add_node(node)
    try:
        spin_until_shutdown(executor)
    finally:
        node.stop()
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
