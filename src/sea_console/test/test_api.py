"""The console's API with FastAPI's test client: auth on every route, the service mapping, bad input."""

from __future__ import annotations

import logging

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from sea_console.api import (
    COOKIE_NAME,
    MAX_BODY_BYTES,
    WS_CLOSE_POLICY,
    WS_CLOSE_UNAUTHORIZED,
    WS_MAX_MESSAGES_PER_S,
    ServiceResult,
    ServiceUnavailableError,
    create_app,
)
from sea_console.live import LiveModel
from sea_console.security import MAX_FAILURES, Guard

TOKEN = "test-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


class FakeServices:
    """Records every call; answers as told."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []
        self.rearm_answer = ServiceResult(True, "armed", 1)
        self.unavailable = False

    def shutoff(self) -> ServiceResult:
        self.calls.append(("shutoff",))
        if self.unavailable:
            raise ServiceUnavailableError("/remote_shutoff is not offered")
        return ServiceResult(True, "remote shutoff latched")

    def rearm(self, area_clear: bool, encoder_recalibrated: bool, operator_note: str) -> ServiceResult:
        self.calls.append(("rearm", area_clear, encoder_recalibrated, operator_note))
        return self.rearm_answer

    def estop_switch(self, pressed: bool) -> ServiceResult:
        self.calls.append(("estop_switch", pressed))
        return ServiceResult(True, "pressed" if pressed else "released")


@pytest.fixture
def services() -> FakeServices:
    return FakeServices()


@pytest.fixture
def model() -> LiveModel:
    m = LiveModel()
    m.on_status({"state": 1, "state_name": "ARMED", "reason": "armed by the operator", "counters": {}})
    m.on_force(12.0, 3.5)
    return m


@pytest.fixture
def client(model: LiveModel, services: FakeServices):
    with TestClient(create_app(model, services, Guard(TOKEN), frame_period_s=0.01)) as c:
        yield c


PROTECTED = [("get", "/api/status", None), ("get", "/api/camera", None), ("post", "/api/shutoff", None),
             ("post", "/api/rearm", {"area_clear": True, "encoder_recalibrated": True}),
             ("post", "/api/estop_switch", {"pressed": True})]


@pytest.mark.parametrize(("method", "path", "body"), PROTECTED)
@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer wrong-token-000000000"},
                                     {"Authorization": TOKEN}, {"Authorization": "Basic " + TOKEN}])
def test_every_route_needs_the_token(client, services, method, path, body, headers) -> None:
    response = getattr(client, method)(path, headers=headers, **({"json": body} if body else {}))
    assert response.status_code == 401
    assert response.headers["www-authenticate"] == "Bearer"
    assert "token" in response.json()["detail"]
    assert services.calls == []


def test_the_page_itself_is_public_but_holds_no_data(client) -> None:
    page = client.get("/")
    assert page.status_code == 200 and "SEA stand console" in page.text
    assert "ARMED" not in page.text
    assert "default-src 'self'" in page.headers["content-security-policy"]
    assert client.get("/static/vendor/uplot/uPlot.iife.min.js").status_code == 200


def test_status_with_the_token_in_the_header_or_the_cookie(client) -> None:
    answer = client.get("/api/status", headers=AUTH)
    assert answer.status_code == 200
    assert answer.json()["state_name"] == "ARMED" and answer.json()["reason"] == "armed by the operator"
    assert answer.headers["cache-control"] == "no-store"
    client.cookies.set(COOKIE_NAME, TOKEN)
    assert client.get("/api/status").status_code == 200


def test_status_before_any_status_is_503(services) -> None:
    with TestClient(create_app(LiveModel(), services, Guard(TOKEN))) as c:
        answer = c.get("/api/status", headers=AUTH)
    assert answer.status_code == 503 and "/safety/status" in answer.json()["detail"]


def test_a_cookie_alone_cannot_change_anything(client, services) -> None:
    # What a forged cross-site request could carry: the cookie, never the header.
    client.cookies.set(COOKIE_NAME, TOKEN)
    assert client.post("/api/shutoff").status_code == 401
    assert client.post("/api/rearm", json={"area_clear": True, "encoder_recalibrated": True}).status_code == 401
    assert services.calls == []


def test_no_state_change_on_get(client, services) -> None:
    for path in ("/api/shutoff", "/api/rearm", "/api/estop_switch"):
        assert client.get(path, headers=AUTH).status_code == 405
    assert services.calls == []


def test_shutoff_maps_to_the_service_and_is_logged(client, services, caplog) -> None:
    caplog.set_level(logging.INFO, logger="sea_console.audit")
    answer = client.post("/api/shutoff", headers=AUTH)
    assert answer.status_code == 200 and answer.json()["success"] is True
    assert services.calls == [("shutoff",)]
    assert client.post("/api/shutoff", headers=AUTH, json={}).status_code == 200
    assert any("testclient POST /api/shutoff: done" in r.getMessage() for r in caplog.records)


def test_rearm_maps_both_confirmations_and_a_refusal_is_409_with_the_reason(client, services) -> None:
    services.rearm_answer = ServiceResult(False, "refused: encoder_recalibrated must be confirmed after SHUTOFF", 4)
    answer = client.post("/api/rearm", headers=AUTH, json={"area_clear": True, "encoder_recalibrated": False})
    assert answer.status_code == 409
    assert answer.json() == {"success": False, "state": 4,
                             "message": "refused: encoder_recalibrated must be confirmed after SHUTOFF"}
    assert services.calls == [("rearm", True, False, "sea_console from testclient")]


def test_estop_switch_maps_to_the_simulator_service(client, services) -> None:
    assert client.post("/api/estop_switch", headers=AUTH, json={"pressed": False}).status_code == 200
    assert services.calls == [("estop_switch", False)]


def test_a_service_that_is_not_there_is_503_with_the_reason(client, services, caplog) -> None:
    services.unavailable = True
    caplog.set_level(logging.INFO, logger="sea_console.audit")
    answer = client.post("/api/shutoff", headers=AUTH)
    assert answer.status_code == 503 and "/remote_shutoff" in answer.json()["detail"]
    assert any("FAILED" in r.getMessage() for r in caplog.records)


BAD_REARM = [
    (b"{not json", 400, "malformed JSON"),
    (b"", 400, "empty body"),
    (b"[true, true]", 400, "expected an object"),
    (b'{"area_clear": true}', 422, "missing field 'encoder_recalibrated'"),
    (b'{"area_clear": true, "encoder_recalibrated": true, "force": 1}', 422, "unknown field 'force'"),
    (b'{"area_clear": "yes", "encoder_recalibrated": true}', 422, "area_clear"),
    (b'{"area_clear": 1, "encoder_recalibrated": true}', 422, "area_clear"),
    (b"\xff\xfe", 400, "malformed JSON"),
]


@pytest.mark.parametrize(("body", "code", "reason"), BAD_REARM)
def test_bad_rearm_bodies_are_refused_with_a_reason_and_never_reach_the_service(client, services, body, code,
                                                                                 reason) -> None:
    answer = client.post("/api/rearm", headers={**AUTH, "Content-Type": "application/json"}, content=body)
    assert answer.status_code == code
    assert reason in answer.json()["detail"]
    assert services.calls == []


def test_shutoff_with_fields_is_refused(client, services) -> None:
    answer = client.post("/api/shutoff", headers=AUTH, json={"now": True})
    assert answer.status_code == 400 and "takes no fields" in answer.json()["detail"]
    assert services.calls == []


def test_huge_bodies_are_413_declared_or_streamed(client, services) -> None:
    big = b'{"area_clear": true, "encoder_recalibrated": true, "x": "' + b"a" * MAX_BODY_BYTES + b'"}'
    answer = client.post("/api/rearm", headers={**AUTH, "Content-Type": "application/json"}, content=big)
    assert answer.status_code == 413 and str(MAX_BODY_BYTES) in answer.json()["detail"]

    def chunks():  # no Content-Length: counted as it arrives
        for _ in range(8):
            yield b"a" * 512

    answer = client.post("/api/rearm", headers=AUTH, content=chunks())
    assert answer.status_code == 413
    assert services.calls == []


def test_repeated_wrong_tokens_lock_the_client_out(client, services, caplog) -> None:
    caplog.set_level(logging.INFO, logger="sea_console.audit")
    wrong = {"Authorization": "Bearer not-the-token-at-all"}
    codes = [client.post("/api/shutoff", headers=wrong).status_code for _ in range(MAX_FAILURES)]
    assert codes == [401] * MAX_FAILURES
    locked = client.post("/api/shutoff", headers=AUTH)  # even the right token now
    assert locked.status_code == 429 and "locked out" in locked.json()["detail"]
    assert int(locked.headers["retry-after"]) > 0
    assert client.get("/api/status", headers=AUTH).status_code == 429
    assert services.calls == []
    assert sum("refused (401, wrong token)" in r.getMessage() for r in caplog.records) == MAX_FAILURES


def test_websocket_needs_the_token_first(client) -> None:
    with client.websocket_connect("/ws") as ws:
        ws.send_text('{"token": "wrong-token-000000000"}')
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_text()
    assert closed.value.code == WS_CLOSE_UNAUTHORIZED
    with client.websocket_connect("/ws") as ws:
        ws.send_text("not json")
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_text()
    assert closed.value.code == WS_CLOSE_UNAUTHORIZED


def test_websocket_sends_a_snapshot_then_frames(client, model) -> None:
    with client.websocket_connect("/ws") as ws:
        ws.send_text(f'{{"token": "{TOKEN}"}}')
        snapshot = ws.receive_json()
        assert snapshot["type"] == "snapshot" and snapshot["status"]["state_name"] == "ARMED"
        model.on_force(12.5, 4.0)
        for _ in range(50):
            frame = ws.receive_json()
            if frame.get("rows"):
                break
        assert frame["type"] == "frame" and frame["rows"][-1][:2] == [12.5, 4.0]


def test_websocket_flood_is_closed(client) -> None:
    with client.websocket_connect("/ws") as ws:
        ws.send_text(f'{{"token": "{TOKEN}"}}')
        assert ws.receive_json()["type"] == "snapshot"
        for _ in range(WS_MAX_MESSAGES_PER_S + 5):
            ws.send_text("x")
        with pytest.raises(WebSocketDisconnect) as closed:
            while True:
                ws.receive_json()
    assert closed.value.code == WS_CLOSE_POLICY and "flood" in closed.value.reason


def test_camera_is_404_until_an_image_arrives_then_served_with_its_type(client, model) -> None:
    assert client.get("/api/camera", headers=AUTH).status_code == 404
    model.on_camera("/camera/image/compressed", "jpeg", b"\xff\xd8jpeg-bytes")
    answer = client.get("/api/camera", headers=AUTH)
    assert answer.status_code == 200 and answer.headers["content-type"] == "image/jpeg"
    assert answer.content == b"\xff\xd8jpeg-bytes"
    assert model.frame()["camera_seq"] == 1  # the page fetches a new picture when this changes
