"""Foxglove live: our topics as CDR channels with their ROS 2 schemas, and a shutoff service that needs the token."""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Mapping
from typing import Any

import foxglove
from foxglove import Channel, Schema
from foxglove.websocket import Capability, MessageSchema, Service, ServiceRequest, ServiceSchema

from sea_data.bags import default_typestore

# The topics offered, with their ROS 2 types (docs/architecture.md). Foxglove's ROS 2 profile:
# message encoding "cdr", schema encoding "ros2msg" (the .msg text with its dependencies appended).
TOPICS: Mapping[str, str] = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/sea/force": "sea_msgs/msg/ForceStamped",
    "/agent/desired_force": "sea_msgs/msg/ForceStamped",
    "/current_cmd": "sea_msgs/msg/CurrentCommand",
    "/safety/status": "sea_msgs/msg/SafetyStatus",
    "/agent/episode": "sea_msgs/msg/EpisodeEvent",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
SHUTOFF_SERVICE = "/sea_console/shutoff"
STATUS_RESEND_S = 1.0  # Foxglove has no latched topics: the safety status goes out at least this often
SHUTOFF_REQUEST_SCHEMA = {
    "type": "object", "properties": {"token": {"type": "string", "description": "the console's token"}},
    "required": ["token"], "additionalProperties": False,
}

log = logging.getLogger("sea_console.audit")


def ros2msg_definition(msgtype: str) -> bytes:
    """The ros2msg schema text of a type: its .msg, then each dependency after a separator line."""
    text, _digest = default_typestore().generate_msgdef(msgtype, ros_version=2)
    return text.encode()


class FoxgloveBridge:
    """A foxglove-sdk WebSocket server with one channel per topic; `publish` logs a message if anyone listens.

    Args:
        host, port: Where the server listens (127.0.0.1 unless the operator says otherwise:
            the Foxglove protocol has no authentication of its own).
        check_token: Whether a token is right (the console's Guard, counted per client).
        shutoff: Calls /remote_shutoff; returns (success, message).
        serialize: A message -> its CDR bytes.
    """

    def __init__(self, host: str, port: int, check_token: Callable[[str, str], bool],
                 shutoff: Callable[[], tuple[bool, str]], serialize: Callable[[Any], bytes]) -> None:
        self._check_token = check_token
        self._shutoff = shutoff
        self._serialize = serialize
        self._channels = {
            topic: Channel(topic, message_encoding="cdr",
                           schema=Schema(name=msgtype, encoding="ros2msg", data=ros2msg_definition(msgtype)))
            for topic, msgtype in TOPICS.items()}
        self._last_status: tuple[float, Any] | None = None
        service = Service(
            SHUTOFF_SERVICE,
            schema=ServiceSchema(SHUTOFF_SERVICE, request=MessageSchema(
                encoding="json", schema=Schema(name="sea_console/ShutoffRequest", encoding="jsonschema",
                                               data=json.dumps(SHUTOFF_REQUEST_SCHEMA).encode()))),
            handler=self._on_shutoff)
        self.server = foxglove.start_server(name="sea_console", host=host, port=port,
                                            capabilities=[Capability.Services], supported_encodings=["json"],
                                            services=[service])
        self.port = self.server.port

    def publish(self, topic: str, msg: Any) -> None:
        """Log msg on its topic's channel (serialized only when a client subscribed)."""
        channel = self._channels.get(topic)
        if channel is None:
            return
        if topic == "/safety/status":
            self._last_status = (time.monotonic(), msg)
        if channel.has_sinks():
            channel.log(self._serialize(msg), log_time=time.time_ns())

    def resend_status(self) -> None:
        """Re-send the newest safety status if it is older than STATUS_RESEND_S (a late client sees it)."""
        if self._last_status is not None and time.monotonic() - self._last_status[0] >= STATUS_RESEND_S:
            self.publish("/safety/status", self._last_status[1])

    def _on_shutoff(self, request: ServiceRequest) -> bytes:
        client = f"foxglove client {request.client_id}"
        try:
            token = json.loads(request.payload).get("token")
        except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
            token = None
        if not isinstance(token, str) or not self._check_token(client, token):
            log.warning(f"{client} {SHUTOFF_SERVICE}: refused (missing or wrong token)")
            raise PermissionError("missing or wrong token")
        ok, message = self._shutoff()
        log.warning(f"{client} {SHUTOFF_SERVICE}: {'done' if ok else 'refused'}: {message}")
        return json.dumps({"success": ok, "message": message}).encode()

    def stop(self) -> None:
        self.server.stop()
        for channel in self._channels.values():
            channel.close()
