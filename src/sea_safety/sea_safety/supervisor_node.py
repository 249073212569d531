"""The sea_safety node: a thin ROS shell around ``supervisor.Supervisor``, the only publisher of /current_cmd.

It joins the three sensor topics of each tick (sea_common.tick_join), hands them and the agent's
requests to the state machine, publishes what it returns on /current_cmd, keeps /safety/status
latched and fresh (the paper's mechanism 5, remote monitoring), and serves /remote_shutoff
(mechanism 6) and /safety/rearm, and reports the agent's answer latency as heard here on /diagnostics
(docs/safety.md). Its timers run on the ROS clock, so in the simulated clock modes
staleness is judged in simulated time. It does not depend on the agent: every tick
that the agent does not answer in time is answered here.

Single-threaded executor: every callback is short and touches the one state machine, so running
them one at a time is both the simplest and the correct choice (no two callbacks may interleave).
It is ``sea_common.executor.LeanExecutor`` (rclpy's single-threaded semantics, timers before
subscriptions, at about half the cost per message); rclpy.experimental.EventsExecutor was tried
first: on this install it spins a core and delivers nothing.
"""

from __future__ import annotations

import math
import os
import socket
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import Bool, Header, UInt32
from std_srvs.srv import Trigger

from sea_common import topics
from sea_common.commanders import CommanderGate, writers_from_graph
from sea_common.deadline import AnswerTimer, DeadlineMonitor, deadline_status
from sea_common.node_main import EXIT_SETUP_ERROR, LateSetupError, run_node
from sea_common.params import ParameterError, declare_config, param, param_specs
from sea_common.qos import COMMAND_PUB_QOS, COMMAND_QOS, DEFAULT_QOS, STATUS_QOS
from sea_common.realtime import RealtimeParams
from sea_common.tick_join import JoinedTick
from sea_common.tick_subscriber import subscribe_ticks
from sea_msgs.msg import CurrentCommand, SafetyStatus
from sea_msgs.srv import Rearm
from sea_safety import lifemark
from sea_safety.driver_watch import DriverWatch
from sea_safety.rival import ElderWatch, LeaseWatch, SupervisorStart, Verdict, must_give_way
from sea_safety.supervisor import (
    Command,
    SafetyConfig,
    SensorTick,
    State,
    Supervisor,
    Transition,
)

NODE_NAME = "sea_safety"
# How long another supervisor may stay listed before it counts as alive: the DDS lease of a dead one
# (3 s in config/fastdds_localhost.xml) and a margin [s].
_DEAD_LEASE_S = 5.0
_ANNOUNCE_PERIOD_S = 1.0  # the start announcement again, for a reader that missed the latched one
_ELDER_SILENT_S = 3.5  # an earlier supervisor not heard for this long is gone (three announcements)
_TICK_GAP_S = 0.1  # wall time without a tick after which the next one's writer is checked
_DRIVER_CHECK_S = 0.5  # the sensor topic's writers are also checked this often (steady clock)

@dataclass(frozen=True)
class SupervisorParams(SafetyConfig, RealtimeParams):
    """Every parameter of the node: the state machine's (SafetyConfig), realtime_priority, the node's own."""

    joint_name: str = param("sea_joint", "Joint to read q from in /joint_states")
    check_period_s: float = param(0.02, "Period of the staleness check (ROS clock)", "s", 0.001, 0.5)
    status_period_s: float = param(0.1, "Liveness period of /safety/status (mechanism 5, remote monitoring; "
                                   "ROS clock); it is also published on every change", "s", 0.01, 10.0)
    restarted: bool = param(False, "This start follows a supervisor that died (the bring-up sets it on every "
                            "respawn): come up latched in SHUTOFF, reason 'supervisor restarted'")
    marker_dir: str = param("", "Folder of the sea_safety.pid marker (the bring-up passes the run folder): a "
                            "marker of a dead process means restarted, of a live one a second supervisor; '' = none")
    discovery_wait_s: float = param(1.0, "At start, look this long (wall clock) for another supervisor on the "
                                    "domain before serving (DDS discovery takes a moment); found: exit with "
                                    "status 2", "s", 0.0, 30.0)
    diagnostics_period_s: float = param(1.0, "Period of /diagnostics (steady clock): the agent's answer latency "
                                        "as heard here while ARMED, tick stamp to arrival, p50/p99/max per window "
                                        "and since start, and the answers later than agent_timeout_s", "s", 0.1,
                                        60.0)


PARAMS = param_specs(SupervisorParams)


class SupervisorNode(Node):
    """Feeds the state machine, publishes its decisions and its status."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        p = declare_config(self, SupervisorParams)  # a SupervisorParams is the SafetyConfig
        self._claim_start(p)
        self._agent_gate = CommanderGate(topics.AGENT_COMMAND.name)
        self._agent_policy: tuple[int, int] = (-1, 0)  # llc_seq, policy_version of the newest request
        self._published: tuple[int, int] | None = None  # state, mechanism last put on /safety/status
        self._status_period_s = p.status_period_s
        self._last_status_s = -math.inf
        self._create_diagnostics(p)
        self._create_motor_path(p)
        self._create_rival_watch()
        self._log_config(p)
        self._publish_status(self._now_s())
        # realtime_priority: applied by sea_common.node_main once the node (and its DDS threads) exists.

    def _claim_start(self, p: SupervisorParams) -> None:
        """The only supervisor on the domain and of its marker, or ParameterError; the state machine,
        latched in SHUTOFF when this start follows a supervisor that died."""
        self._marker_dir = Path(p.marker_dir) if p.marker_dir else None
        self._rivals_heard: set[str] = set()
        self._elder_unlisted_said = False
        self._start = SupervisorStart(time.time_ns(), f"{os.getpid()}@{socket.gethostname()}/{uuid.uuid4().hex[:8]}")
        self._elders = ElderWatch(self._start, _ELDER_SILENT_S)
        _refuse_second_supervisor(self, p.discovery_wait_s)
        try:
            start = lifemark.claim(self._marker_dir, p.restarted)
        except lifemark.SecondSupervisorError as exc:
            raise ParameterError(f"parameter 'marker_dir': {exc}") from exc
        self._sup = Supervisor(p)
        if start.restarted:
            self._sup.latch("supervisor restarted", 0.0)
            self.get_logger().error(f"supervisor restarted ({start.why}): SHUTOFF until an operator re-arms")

    def _create_diagnostics(self, p: SupervisorParams) -> None:
        """/diagnostics on the steady clock: the agent's answer latency as the motor path sees it."""
        # The answered tick's stamp to its arrival here, for the answers that come while ARMED (the agent
        # drives the motor). 16 ticks of stamps kept (160 ms): far past the STALE.
        self._answers = AnswerTimer(DeadlineMonitor(p.agent_timeout_s), kept=16)
        self._pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS.name, 10)
        self.create_timer(p.diagnostics_period_s, self.on_diagnostics_timer,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _create_motor_path(self, p: SupervisorParams) -> None:
        """/current_cmd and /safety/status, the sensor ticks and the agent's requests, the LLC's reports,
        the shutoff and re-arm services, and the staleness check."""
        self._pub_cmd = self.create_publisher(CurrentCommand, topics.MOTOR_COMMAND.name, COMMAND_PUB_QOS)
        self._pub_status = self.create_publisher(SafetyStatus, topics.SAFETY_STATUS.name, STATUS_QOS)
        # The driver's writer: checked on the first tick after a silence (a restarted driver's first tick
        # comes after one) and every _DRIVER_CHECK_S on the steady clock.
        self._driver = DriverWatch()
        self._last_tick_wall_s = -math.inf
        self.create_timer(_DRIVER_CHECK_S, self.on_driver_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._ticks = subscribe_ticks(self, self.on_tick, joint_name=p.joint_name)
        self._sub_agent = self.create_subscription(CurrentCommand, topics.AGENT_COMMAND.name, self.on_agent_cmd,
                                                   COMMAND_QOS)
        self.create_subscription(UInt32, topics.LLC_RESTART.name, self.on_llc_restart, DEFAULT_QOS)
        self.create_subscription(Bool, topics.LLC_ESTOP_SWITCH.name, self.on_estop_switch, STATUS_QOS)
        self.create_service(Trigger, topics.REMOTE_SHUTOFF.name, self.on_remote_shutoff)
        self.create_service(Rearm, topics.REARM.name, self.on_rearm)
        # On the ROS clock: simulated time in the simulated modes, so a paused graph is not "stale".
        self.create_timer(p.check_period_s, self.on_check_timer)

    def _create_rival_watch(self) -> None:
        """One supervisor per domain, whenever discovery finds the other one (sea_safety.rival).

        Latched, and again every second on the steady clock (a stalled /clock must not stop it): Fast DDS does
        not always hand a late reader the latched sample (eProsima/Fast-DDS#3822; seen in CI: 60 s without it).
        """
        self.create_subscription(Header, topics.SUPERVISOR_START.name, self.on_supervisor_start, STATUS_QOS)
        self._start_pub = self.create_publisher(Header, topics.SUPERVISOR_START.name, STATUS_QOS)
        self._announce_start()
        self.create_timer(_ANNOUNCE_PERIOD_S, self.on_announce_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _log_config(self, config: SupervisorParams) -> None:
        """The mechanisms disabled by parameter (a warning), and the limits in force."""
        disabled = [name for name in ("saturation_enabled", "boundary_enabled", "estop_enabled",
                                      "current_monitor_enabled", "stale_enabled", "shutoff_enabled")
                    if not getattr(config, name)]
        if disabled:
            self.get_logger().warning("safety mechanisms DISABLED by parameter: " + ", ".join(disabled))
        self.get_logger().info(
            f"agent limit {config.agent_limit_a} A, boundary {config.boundary_rad} rad "
            f"(-{config.boundary_hysteresis_rad}) with {config.restoring_current_a} A, e-stop "
            f"{config.estop_q_rad} rad / {config.estop_force_n} N, clamp {config.current_limit_a} A, "
            f"timeouts sensor {config.sensor_timeout_s} s / agent {config.agent_timeout_s} s"
        )

    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # ---- sensors ------------------------------------------------------------------------------------
    def on_tick(self, tick: JoinedTick) -> None:
        now_s = self._now_s()
        wall_s = time.monotonic()
        if wall_s - self._last_tick_wall_s > _TICK_GAP_S:  # first tick after a silence: whose is it?
            self._check_driver(now_s)
        self._last_tick_wall_s = wall_s
        self._answers.tick(tick.llc_seq, tick.stamp_ns * 1e-9)
        self._emit(self._sup.on_tick(SensorTick.from_joined(tick), now_s), now_s)

    def on_driver_timer(self) -> None:
        self._check_driver(self._now_s())

    def _check_driver(self, now_s: float) -> None:
        """Latch SHUTOFF when the sensor topic has a writer not seen before (sea_safety.driver_watch)."""
        gids = [bytes(i.endpoint_gid) for i in self.get_publishers_info_by_topic(topics.FORCE.name)]
        if self._driver.new_writer(gids):
            self.get_logger().error(f"a new writer of {topics.FORCE.name} (sea_driver restarted?): SHUTOFF "
                                    "until an operator re-arms")
            self._emit(self._sup.latch("driver restarted", now_s), now_s)

    # ---- agent --------------------------------------------------------------------------------------
    def on_agent_cmd(self, msg: CurrentCommand, info: dict) -> None:
        now_s = self._now_s()
        self._check_agents(now_s)
        if not self._agent_gate.admit(self._sub_agent.handle.get_publisher_count()):
            return  # two agents: neither is heard (any single agent is, whatever its node's name)
        if msg.limit == CurrentCommand.LIMIT_DISARMED:  # the agent stops: its sign-off, no request
            self.get_logger().info(f"the agent signed off after tick {msg.llc_seq}")
            self._emit(self._sup.agent_signed_off(msg.llc_seq, now_s), now_s)
            return
        self._agent_policy = (msg.llc_seq, msg.policy_version)
        if self._sup.state is State.ARMED:  # the answers that drive the motor (not the first, which arms)
            self._answers.answer(msg.llc_seq, now_s)
        self._emit(self._sup.on_agent_command(msg.llc_seq, msg.current_a, now_s), now_s)

    def _check_agents(self, now_s: float) -> None:
        """Two writers on /agent/current_cmd: refuse both until one is gone (logged once each way)."""
        gate = self._agent_gate
        writers = writers_from_graph(self.get_publishers_info_by_topic(topics.AGENT_COMMAND.name))
        if not gate.update(writers, self._sub_agent.handle.get_publisher_count()):
            return
        reason = f"{gate.describe()}: refusing all until one is gone" if gate.contested else None
        if reason:
            self.get_logger().error(reason)
        self._emit(self._sup.set_agents_contested(reason, now_s), now_s)

    def on_llc_restart(self, msg: UInt32) -> None:
        now_s = self._now_s()
        self.get_logger().error(f"the driver reports an LLC restart (#{msg.data}): SHUTOFF until re-armed")
        self._emit(self._sup.llc_restarted(now_s), now_s)

    def on_estop_switch(self, msg: Bool) -> None:
        now_s = self._now_s()
        if msg.data:
            self.get_logger().error("the LLC's e-stop switch is pressed: SHUTOFF until released and re-armed")
        self._emit(self._sup.estop_switch(msg.data, now_s), now_s)

    # ---- timer and services -------------------------------------------------------------------------
    def on_check_timer(self) -> None:
        now_s = self._now_s()
        self._check_agents(now_s)
        self._sup.check_timeouts(now_s)
        self._emit(None, now_s)

    def on_remote_shutoff(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        now_s = self._now_s()
        ok, message, command = self._sup.remote_shutoff(now_s)
        self._emit(command, now_s)
        response.success, response.message = ok, message
        return response

    def on_rearm(self, request: Rearm.Request, response: Rearm.Response) -> Rearm.Response:
        now_s = self._now_s()
        result = self._sup.rearm(request.area_clear, request.encoder_recalibrated, request.operator_note,
                                 now_s)
        note = f" (operator: {request.operator_note!r})" if request.operator_note else ""
        if result.success:
            self.get_logger().warning(f"re-arm accepted{note}: {result.message}")
        else:
            self.get_logger().error(f"re-arm refused{note}: {result.message}")
        self._emit(None, now_s)
        response.success, response.message, response.state = result.success, result.message, int(result.state)
        return response

    # ---- outputs ------------------------------------------------------------------------------------
    def _emit(self, command: Command | None, now_s: float) -> None:
        """Publish the command (if any), log transitions once, publish status on change or when due."""
        if command is not None:
            self._pub_cmd.publish(self._command_msg(command, now_s))
        for transition in self._sup.pop_transitions():
            self._log_transition(transition)
        status = self._sup.status()
        key = (int(status.state), int(status.mechanism))
        if key != self._published or now_s - self._last_status_s >= self._status_period_s or now_s < \
                self._last_status_s:
            self._publish_status(now_s)

    def _command_msg(self, command: Command, now_s: float) -> CurrentCommand:
        msg = CurrentCommand()
        msg.header.stamp = _stamp(now_s)
        msg.llc_seq = command.llc_seq
        msg.source = CurrentCommand.SOURCE_SAFETY
        msg.current_a = command.current_a
        msg.requested_a = command.requested_a
        msg.limit = int(command.limit)
        msg.motor_enable = command.motor_enable
        msg.llc_rearm = command.llc_rearm
        seq, version = self._agent_policy
        msg.policy_version = version if seq == command.llc_seq else 0
        return msg

    def _publish_status(self, now_s: float) -> None:
        status = self._sup.status()
        c = status.counters
        msg = SafetyStatus()
        msg.header.stamp = _stamp(now_s)
        msg.state = int(status.state)
        msg.state_name = status.state.name
        msg.mechanism = int(status.mechanism)
        msg.reason = status.reason
        msg.last_change = _stamp(status.last_change_s)
        msg.transitions = c.transitions
        msg.estop_count = c.estop
        msg.shutoff_count = c.shutoff
        msg.boundary_count = c.boundary
        msg.stale_count = c.stale
        msg.saturation_count = c.saturation
        msg.clamp_count = c.clamp
        msg.rearm_count = c.rearm
        msg.rearm_refused_count = c.rearm_refused
        msg.motor_enabled = status.motor_enabled
        msg.q_rad = status.q_rad
        msg.force_n = status.force_n
        self._pub_status.publish(msg)
        self._published = (int(status.state), int(status.mechanism))
        self._last_status_s = now_s

    def on_diagnostics_timer(self) -> None:
        monitor = self._answers.monitor
        status = deadline_status(f"{NODE_NAME}: agent answers", monitor.report(), monitor.deadline_s,
                                 "agent answers heard")
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(array)

    def on_announce_timer(self) -> None:
        self._announce_start()
        self._give_way_to_elder()

    def _give_way_to_elder(self) -> None:
        """Stop (status 2) for an earlier supervisor, once the graph also lists its /remote_shutoff.

        An announcement alone is any writer's word (sea_safety.rival.ElderWatch). Discovery of the
        service may lag the announcement: looked at again every announcement period.
        """
        elder = self._elders.elder
        if elder is None:
            return
        servers = self.count_services(topics.REMOTE_SHUTOFF.name)
        verdict = self._elders.decide(time.monotonic(), servers)
        apart_s = (self._start.wall_ns - elder.wall_ns) * 1e-9
        if verdict is Verdict.GIVE_WAY:
            raise LateSetupError(f"another supervisor is on this domain ({elder.token}, started "
                                 f"{apart_s:.1f} s before this one): stop it first, or use another "
                                 "ROS_DOMAIN_ID (one supervisor per domain)")
        if verdict is Verdict.UNLISTED and not self._elder_unlisted_said:
            self._elder_unlisted_said = True
            self.get_logger().warn(
                f"{topics.SUPERVISOR_START.name} names a supervisor started {apart_s:.1f} s before this one "
                f"({elder.token}), but no other server of {topics.REMOTE_SHUTOFF.name} is on the graph: "
                "not a supervisor yet; this one serves on (and stops once one is listed)")
        elif verdict is Verdict.FORGOTTEN:
            if self._elder_unlisted_said:
                self.get_logger().info(f"{elder.token} not heard for {_ELDER_SILENT_S:g} s: forgotten")
            self._elder_unlisted_said = False

    def _announce_start(self) -> None:
        self._start_pub.publish(Header(
            stamp=Time(sec=self._start.wall_ns // 1_000_000_000, nanosec=self._start.wall_ns % 1_000_000_000),
            frame_id=self._start.token))

    def on_supervisor_start(self, msg: Header) -> None:
        """Another supervisor's start: the later of the two stops (status 2), the earlier says so once."""
        other = SupervisorStart(msg.stamp.sec * 1_000_000_000 + msg.stamp.nanosec, msg.frame_id)
        if other.token == self._start.token:
            return
        apart_s = abs(self._start.wall_ns - other.wall_ns) * 1e-9
        if must_give_way(self._start, other):
            self._elders.heard(other, time.monotonic())
            self._give_way_to_elder()
            return
        if other.token in self._rivals_heard:
            return  # its announcement again (every second)
        self._rivals_heard.add(other.token)
        self.get_logger().error(
            f"a second supervisor started on this domain ({other.token}, {apart_s:.1f} s after this one); it "
            f"stops itself, and while both write {topics.MOTOR_COMMAND.name} the driver sends zero current")

    def _log_transition(self, t: Transition) -> None:
        text = f"{t.from_state.name} -> {t.to_state.name}: {t.reason}"
        logger = self.get_logger()
        if t.to_state in (State.ESTOP, State.SHUTOFF):
            logger.error(text)
        elif t.to_state in (State.STALE, State.BOUNDARY):
            logger.warning(text)
        else:
            logger.info(text)


def _refuse_second_supervisor(node: Node, wait_s: float) -> None:
    """Another node already serves /remote_shutoff or writes /current_cmd: one supervisor per domain.

    Looked for before this node creates its own: discovery of a running graph takes a moment, so the
    graph is polled for ``wait_s`` (a time, not an event: absence cannot be waited on; a rival found only
    later is settled by the start announcements, ``SupervisorNode.on_supervisor_start``). One found is
    given the DDS lease more to vanish (``LeaseWatch``).
    """
    watch = LeaseWatch(_DEAD_LEASE_S)
    deadline = time.monotonic() + wait_s
    while True:
        now = time.monotonic()
        servers = node.count_services(topics.REMOTE_SHUTOFF.name)
        writers = node.count_publishers(topics.MOTOR_COMMAND.name)
        if watch.observe(now, bool(servers or writers)):
            raise ParameterError(
                f"another supervisor is on this domain ({servers} server(s) of {topics.REMOTE_SHUTOFF.name}, "
                f"{writers} writer(s) of {topics.MOTOR_COMMAND.name}): stop it first, or use another "
                "ROS_DOMAIN_ID (one supervisor per domain)")
        if not (servers or writers) and now >= deadline:
            return
        time.sleep(0.05)


def _stamp(t_s: float) -> Time:
    ns = max(0, round(t_s * 1e9)) if math.isfinite(t_s) else 0
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run sea_safety supervisor``."""
    markers: list[Path | None] = []

    def make() -> SupervisorNode:
        node = SupervisorNode()
        markers.append(node._marker_dir)
        return node

    status = run_node(make, args, name=NODE_NAME)
    if status in (0, EXIT_SETUP_ERROR) and markers:
        # A clean stop, or one for a rival found after the start: the next start is a fresh one (a crash
        # keeps the marker; a start-up error before the node existed claimed none).
        lifemark.release(markers[0])
    return status


if __name__ == "__main__":
    sys.exit(main())
