"""The console's ROS side: reads the graph without slowing it, and calls the stand's services for the web app.

Off the control path by construction:
- the 100 Hz topics are read by a second node that no executor spins: its best-effort, depth-1
  readers are drained by a 20 Hz timer (the newest sample of each; DDS overwrites the rest in
  C++), so the graph's writers never wait for this process and it pays no wake-up per message;
- /current_cmd is drained the same way from a deeper queue, so a one-tick safety limit is still seen;
- the low-rate topics (/safety/status, /agent/episode, /diagnostics) are ordinary subscriptions
  with the contracts of their writers (latched status and events).
Single-threaded executor on the node's own thread; the web server calls the services from its
worker threads (rclpy clients are safe to call from another thread; the executor takes the answer).
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Callable
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CompressedImage, JointState
from std_srvs.srv import SetBool, Trigger

from sea_common.qos import EVENT_QOS, STATUS_QOS
from sea_console.api import ServiceResult, ServiceUnavailableError
from sea_console.live import LiveModel
from sea_msgs.msg import CurrentCommand, EpisodeEvent, ForceStamped, SafetyStatus
from sea_msgs.srv import Rearm

NODE_NAME = "sea_console"
DRAIN_PERIOD_S = 0.05  # 20 Hz of wall time: the frame rate of the page
SERVICE_TIMEOUT_S = 3.0  # a service call from the page gives up after this long [s]
DISCOVERY_PERIOD_S = 2.0  # how often camera topics and service availability are looked for [s]
CAMERA_TYPE = "sensor_msgs/msg/CompressedImage"
EVENT_NAMES = {EpisodeEvent.EVENT_START: "START", EpisodeEvent.EVENT_END: "END", EpisodeEvent.EVENT_PAUSE: "PAUSE",
               EpisodeEvent.EVENT_RESUME: "RESUME", EpisodeEvent.EVENT_ABORT: "ABORT",
               EpisodeEvent.EVENT_UPDATE: "UPDATE"}

# Readers of the 100 Hz topics: best effort (the writer sends each sample once and never waits for
# or repairs this reader) and depth 1 (only the newest is wanted).
LATEST_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
# /current_cmd: every command between two drains (50 ms; 15 ticks in lockstep at 3x), for the limit marks.
COMMANDS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=32, reliability=ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)


def stamp_s(stamp: Any) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def status_to_dict(msg: SafetyStatus) -> dict[str, Any]:
    """/safety/status as the JSON of GET /api/status."""
    now_s, change_s = stamp_s(msg.header.stamp), stamp_s(msg.last_change)
    return {
        "state": msg.state, "state_name": msg.state_name, "mechanism": msg.mechanism, "reason": msg.reason,
        "stamp_s": now_s, "last_change_s": change_s, "since_change_s": max(0.0, now_s - change_s),
        "motor_enabled": msg.motor_enabled, "q_rad": _num(msg.q_rad), "force_n": _num(msg.force_n),
        "counters": {name: getattr(msg, f"{name}_count") for name in (
            "estop", "shutoff", "boundary", "stale", "saturation", "clamp", "rearm", "rearm_refused")}
        | {"transitions": msg.transitions},
    }


def episode_to_dict(msg: EpisodeEvent) -> dict[str, Any]:
    keys = ("run_id", "episode", "end_reason", "trajectory", "policy_version", "used_for_learning", "steps",
            "episode_reward", "mae_n", "entropy", "approx_kl", "wall_time_s", "sim_time_s")
    out = {k: _num(getattr(msg, k)) if isinstance(getattr(msg, k), float) else getattr(msg, k) for k in keys}
    out["event"] = EVENT_NAMES.get(msg.event, str(msg.event))
    return out


def diagnostics_to_dicts(msg: DiagnosticArray) -> list[dict[str, Any]]:
    return [{"name": s.name, "level": int.from_bytes(s.level, "little") if isinstance(s.level, bytes) else int(s.level),
             "message": s.message, "values": {kv.key: kv.value for kv in s.values}} for s in msg.status]


def _num(value: float) -> float | None:
    return value if math.isfinite(value) else None


class RosServiceCaller:
    """sea_console.api.ServiceCaller over rclpy clients of the node."""

    def __init__(self, node: Node, timeout_s: float = SERVICE_TIMEOUT_S) -> None:
        self._timeout_s = timeout_s
        self.shutoff_client = node.create_client(Trigger, "/remote_shutoff")
        self.rearm_client = node.create_client(Rearm, "/safety/rearm")
        self.estop_client = node.create_client(SetBool, "/sea_sim/estop_switch")

    def _call(self, client: Any, request: Any) -> Any:
        # A console that just started may not have matched the service yet: wait for it, bounded.
        if not client.service_is_ready() and not client.wait_for_service(timeout_sec=self._timeout_s):
            raise ServiceUnavailableError(f"{client.srv_name} is not offered (is its node running?)")
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(self._timeout_s):
            with contextlib.suppress(Exception):
                client.remove_pending_request(future)
            raise ServiceUnavailableError(f"{client.srv_name} did not answer in {self._timeout_s:g} s")
        return future.result()

    def shutoff(self) -> ServiceResult:
        answer = self._call(self.shutoff_client, Trigger.Request())
        return ServiceResult(answer.success, answer.message)

    def rearm(self, area_clear: bool, encoder_recalibrated: bool, operator_note: str) -> ServiceResult:
        answer = self._call(self.rearm_client, Rearm.Request(
            area_clear=area_clear, encoder_recalibrated=encoder_recalibrated, operator_note=operator_note))
        return ServiceResult(answer.success, answer.message, int(answer.state))

    def estop_switch(self, pressed: bool) -> ServiceResult:
        answer = self._call(self.estop_client, SetBool.Request(data=pressed))
        return ServiceResult(answer.success, answer.message)

    def availability(self) -> dict[str, bool]:
        return {"shutoff": self.shutoff_client.service_is_ready(), "rearm": self.rearm_client.service_is_ready(),
                "estop_switch": self.estop_client.service_is_ready()}


# (topic, type) of each drained reader; the Foxglove bridge offers the same topics.
DRAINED = (("/sea/force", ForceStamped), ("/agent/desired_force", ForceStamped), ("/joint_states", JointState))


class ConsoleNode(Node):
    """Feeds a LiveModel (and, if given, a Foxglove sink: topic, message -> None)."""

    def __init__(self, model: LiveModel, foxglove: Callable[[str, Any], None] | None = None) -> None:
        super().__init__(NODE_NAME)
        # Always the system clock: every stand time shown comes from the messages' stamps, and
        # following /clock would cost a callback per tick (300 a second in lockstep at 3x).
        self.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, False)])
        self.model = model
        self.foxglove_sink = foxglove
        # Not added to any executor: its readers are only drained by on_drain.
        self._reader = Node(f"{NODE_NAME}_reader", context=self.context, start_parameter_services=False,
                            enable_rosout=False)
        self._reader.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, False)])
        self._latest = [(topic, self._reader.create_subscription(msg_type, topic, _never, LATEST_QOS))
                        for topic, msg_type in DRAINED]
        self._commands = self._reader.create_subscription(CurrentCommand, "/current_cmd", _never, COMMANDS_QOS)
        self._cameras: dict[str, Any] = {}
        self.stand_services = RosServiceCaller(self)
        self.create_subscription(SafetyStatus, "/safety/status", self.on_status, STATUS_QOS)
        self.create_subscription(EpisodeEvent, "/agent/episode", self.on_episode, EVENT_QOS)
        self.create_subscription(DiagnosticArray, "/diagnostics", self.on_diagnostics, DIAGNOSTICS_QOS)
        # The wall clock: frames follow the browser's time, whatever the stand's clock does.
        self.create_timer(DRAIN_PERIOD_S, self.on_drain, clock=_steady_clock())
        self.create_timer(DISCOVERY_PERIOD_S, self.on_discovery, clock=_steady_clock())

    # ---- low-rate topics ------------------------------------------------------------------------
    def on_status(self, msg: SafetyStatus) -> None:
        self.model.on_status(status_to_dict(msg))
        self._forward("/safety/status", msg)

    def on_episode(self, msg: EpisodeEvent) -> None:
        self.model.on_episode_event(episode_to_dict(msg))
        self._forward("/agent/episode", msg)

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        self.model.on_diagnostics(diagnostics_to_dicts(msg))
        self._forward("/diagnostics", msg)

    # ---- the 100 Hz topics, drained ---------------------------------------------------------------
    def on_drain(self) -> None:
        for topic, sub in self._latest:
            msg = _take_newest(sub)
            if msg is None:
                continue
            if topic == "/sea/force":
                self.model.on_force(stamp_s(msg.header.stamp), msg.force_n)
            elif topic == "/agent/desired_force":
                self.model.on_desired(msg.force_n)
            elif msg.position:
                self.model.on_joint(msg.position[0])
            self._forward(topic, msg)
        newest = None
        for msg in _take_all(self._commands):
            self.model.on_command(msg.requested_a, msg.current_a, msg.limit)
            newest = msg
        if newest is not None:
            self._forward("/current_cmd", newest)
        for topic, sub in self._cameras.items():
            image = _take_newest(sub)
            if image is not None:
                self.model.on_camera(topic, image.format, bytes(image.data))

    def on_discovery(self) -> None:
        self.model.on_services(self.stand_services.availability())
        for topic, types in self.get_topic_names_and_types():
            if CAMERA_TYPE in types and topic not in self._cameras:
                self.get_logger().info(f"camera topic {topic}: shown on the page")
                self._cameras[topic] = self._reader.create_subscription(CompressedImage, topic, _never, LATEST_QOS)

    def _forward(self, topic: str, msg: Any) -> None:
        if self.foxglove_sink is not None:
            self.foxglove_sink(topic, msg)

    def destroy_node(self) -> None:
        self._reader.destroy_node()
        super().destroy_node()


def _never(_msg: Any) -> None:
    """Callback of the drained readers: never called (no executor spins their node)."""


def _take_all(sub: Any) -> list[Any]:
    out = []
    with sub.handle:
        while True:
            taken = sub.handle.take_message(sub.msg_type, sub.raw)
            if taken is None:
                return out
            out.append(taken[0])


def _take_newest(sub: Any) -> Any:
    taken = _take_all(sub)
    return taken[-1] if taken else None


def _steady_clock() -> Any:
    from rclpy.clock import Clock, ClockType

    return Clock(clock_type=ClockType.STEADY_TIME)


def serialize(msg: Any) -> bytes:
    """A message as CDR, as it travels on the wire (for Foxglove's `cdr` encoding)."""
    return serialize_message(msg)
