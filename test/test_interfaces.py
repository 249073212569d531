"""sea_msgs: the interfaces build, and every type round-trips between two processes over DDS."""

import math
import subprocess
import sys
import threading
from pathlib import Path

import pytest

import sea_msgs.msg
import sea_msgs.srv

PEER = Path(__file__).parent / "peers" / "echo_peer.py"
MESSAGE_TYPES = ["ForceStamped", "JointDerivatives", "CurrentCommand", "SafetyStatus", "EpisodeEvent", "PlantTruth"]


def distinctive(msg_type: type) -> object:
    """A message whose every field holds a value different from its default."""
    msg = msg_type()
    for index, (field, kind) in enumerate(msg.get_fields_and_field_types().items()):
        if kind == "std_msgs/Header":
            msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id = 1700 + index, 123456789, "sea"
        elif kind == "builtin_interfaces/Time":
            getattr(msg, field).sec = 42 + index
        elif kind in ("float64", "double"):
            setattr(msg, field, 0.5 + index * math.pi)
        elif kind in ("uint8", "uint32", "int32"):
            setattr(msg, field, 3 + index)
        elif kind == "boolean":
            setattr(msg, field, True)
        elif kind == "string":
            setattr(msg, field, f"value of {field} ✓")
        else:
            raise AssertionError(f"{msg_type.__name__}.{field}: no sample for type {kind}")
    return msg


def test_interfaces_have_units_and_constants() -> None:
    assert sea_msgs.msg.CurrentCommand.SOURCE_SAFETY != sea_msgs.msg.CurrentCommand.SOURCE_AGENT
    assert sea_msgs.msg.SafetyStatus.STATE_SHUTOFF != sea_msgs.msg.SafetyStatus.STATE_ARMED
    fields = sea_msgs.msg.ForceStamped.get_fields_and_field_types()
    assert fields["force_n"] == "double"
    assert "encoder_recalibrated" in sea_msgs.srv.Rearm.Request.get_fields_and_field_types()


@pytest.mark.graph
def test_every_message_and_the_service_round_trip_between_processes(ros_node, tmp_path, wait_for) -> None:
    from sea_common.qos import EVENT_QOS

    log = open(tmp_path / "peer.log", "wb")  # noqa: SIM115
    peer = subprocess.Popen([sys.executable, str(PEER)], stdout=log, stderr=subprocess.STDOUT)
    try:
        received: dict[str, object] = {}
        lock = threading.Lock()
        pubs = {}
        for name in MESSAGE_TYPES:
            msg_type = getattr(sea_msgs.msg, name)
            pubs[name] = ros_node.create_publisher(msg_type, f"/echo_in/{name}", EVENT_QOS)

            def store(msg: object, n: str = name) -> None:
                with lock:
                    received[n] = msg
            ros_node.create_subscription(msg_type, f"/echo_out/{name}", store, EVENT_QOS)

        client = ros_node.create_client(sea_msgs.srv.Rearm, "/echo/rearm")
        assert client.wait_for_service(timeout_sec=30), "echo peer's service did not appear"
        wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 30, "peer subscriptions")
        sent = {name: distinctive(getattr(sea_msgs.msg, name)) for name in MESSAGE_TYPES}
        for name, msg in sent.items():
            pubs[name].publish(msg)
        wait_for(lambda: len(received) == len(MESSAGE_TYPES), 30, "all echoes")
        for name in MESSAGE_TYPES:
            assert received[name] == sent[name], name

        request = sea_msgs.srv.Rearm.Request(encoder_recalibrated=True, area_clear=True, operator_note="abc")
        future = client.call_async(request)
        wait_for(future.done, 30, "Rearm response")
        response = future.result()
        assert response.success is True
        assert response.message == "cba"
        assert response.state == 7
    finally:
        peer.terminate()
        peer.wait(10)
        log.close()
