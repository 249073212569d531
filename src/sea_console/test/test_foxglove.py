"""Foxglove live: a plain client on the published protocol subscribes to a channel, decodes it, calls shutoff."""

from __future__ import annotations

import asyncio
import json
import socket
import struct

import pytest
import websockets
from rclpy.serialization import deserialize_message, serialize_message

from sea_console.foxglove_bridge import SHUTOFF_SERVICE, TOPICS, FoxgloveBridge
from sea_msgs.msg import ForceStamped

TOKEN = "foxglove-test-token-0123"
SUBPROTOCOL = "foxglove.sdk.v1"
OP_MESSAGE_DATA, OP_SERVICE_CALL_REQUEST, OP_SERVICE_CALL_RESPONSE = 1, 2, 3


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def bridge():
    calls: list[str] = []

    def shutoff() -> tuple[bool, str]:
        calls.append("shutoff")
        return True, "SHUTOFF latched"

    b = FoxgloveBridge("127.0.0.1", free_port(), lambda _client, token: token == TOKEN, shutoff, serialize_message)
    b.calls = calls  # type: ignore[attr-defined]
    yield b
    b.stop()


async def _hello(ws) -> tuple[dict, dict]:
    """Until the channels and the services are advertised: topic -> channel, name -> service."""
    channels: dict = {}
    services: dict = {}
    while not (channels and services):
        message = json.loads(await asyncio.wait_for(ws.recv(), 10))
        if message["op"] == "advertise":
            channels.update({c["topic"]: c for c in message["channels"]})
        elif message["op"] == "advertiseServices":
            services.update({s["name"]: s for s in message["services"]})
    return channels, services


async def _binary(ws, opcode: int) -> bytes:
    while True:
        message = await asyncio.wait_for(ws.recv(), 10)
        if isinstance(message, bytes) and message[0] == opcode:
            return message
        if isinstance(message, str) and json.loads(message)["op"] == "serviceCallFailure":
            return message.encode()


def _call_request(service_id: int, call_id: int, payload: bytes) -> bytes:
    encoding = b"json"
    return struct.pack("<BIII", OP_SERVICE_CALL_REQUEST, service_id, call_id, len(encoding)) + encoding + payload


def test_a_client_subscribes_decodes_and_needs_the_token_to_shut_off(bridge) -> None:
    async def session() -> None:
        async with websockets.connect(f"ws://127.0.0.1:{bridge.port}", subprotocols=[SUBPROTOCOL]) as ws:
            channels, services = await _hello(ws)
            assert set(channels) == set(TOPICS)
            force = channels["/sea/force"]
            assert (force["encoding"], force["schemaName"], force["schemaEncoding"]) == (
                "cdr", "sea_msgs/msg/ForceStamped", "ros2msg")
            assert "MSG: std_msgs/Header" in force["schema"]  # dependencies carried, as Foxglove needs
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": force["id"]}]}))
            msg = ForceStamped(llc_seq=4242, force_n=123.5)
            msg.header.stamp.sec = 9
            for _ in range(200):  # until the server has registered the subscription
                bridge.publish("/sea/force", msg)
                try:
                    data = await asyncio.wait_for(_binary(ws, OP_MESSAGE_DATA), 0.05)
                    break
                except TimeoutError:
                    continue
            else:
                pytest.fail("no message data on the subscribed channel")
            subscription_id, _log_time_ns = struct.unpack_from("<IQ", data, 1)
            decoded = deserialize_message(data[13:], ForceStamped)
            assert subscription_id == 7 and decoded.llc_seq == 4242 and decoded.force_n == 123.5
            assert decoded.header.stamp.sec == 9

            service_id = services[SHUTOFF_SERVICE]["id"]
            await ws.send(_call_request(service_id, 1, json.dumps({"token": "wrong"}).encode()))
            refused = await _binary(ws, OP_SERVICE_CALL_RESPONSE)
            assert b"serviceCallFailure" in refused and b"wrong token" in refused
            assert bridge.calls == []
            await ws.send(_call_request(service_id, 2, json.dumps({"token": TOKEN}).encode()))
            answer = await _binary(ws, OP_SERVICE_CALL_RESPONSE)
            _op, sid, call_id, enc_len = struct.unpack_from("<BIII", answer)
            assert (sid, call_id) == (service_id, 2)
            assert json.loads(answer[13 + enc_len:]) == {"success": True, "message": "SHUTOFF latched"}
            assert bridge.calls == ["shutoff"]

    asyncio.run(session())
