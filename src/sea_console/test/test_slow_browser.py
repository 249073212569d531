"""A browser that stops reading: the others keep their frames, and it is dropped (a real uvicorn server)."""

from __future__ import annotations

import base64
import json
import logging
import os
import socket
import threading
import time

import uvicorn
import websockets.sync.client as ws_client

from sea_console.api import create_app
from sea_console.live import LiveModel
from sea_console.security import Guard

TOKEN = "slow-browser-token-0123456789"
SEND_TIMEOUT_S = 1.0


class FakeServices:
    def shutoff(self):  # pragma: no cover - not called here
        raise AssertionError

    rearm = estop_switch = shutoff


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stalled_client(port: int) -> socket.socket:
    """A WebSocket client that sends its token and then never reads (tiny receive buffer)."""
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                  f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    handshake = b""
    while b"\r\n\r\n" not in handshake:
        handshake += sock.recv(1)  # byte by byte: nothing after the handshake is read
    assert b" 101 " in handshake.split(b"\r\n")[0]
    payload = json.dumps({"token": TOKEN}).encode()
    mask = os.urandom(4)
    sock.sendall(bytes([0x81, 0x80 | len(payload)]) + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))
    return sock


def test_a_browser_that_stops_reading_is_dropped_and_costs_the_others_nothing(caplog) -> None:
    caplog.set_level(logging.WARNING, logger="sea_console")
    model = LiveModel()
    app = create_app(model, FakeServices(), Guard(TOKEN), frame_period_s=0.01, send_timeout_s=SEND_TIMEOUT_S)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    stop = threading.Event()

    def feed() -> None:  # big frames, every frame: the stalled client's socket fills in well under a second
        k = 0
        while not stop.is_set():
            k += 1
            model.on_force(k * 0.01, float(k))
            model.on_diagnostics([{"name": "big", "level": 0, "message": str(k), "values": {"x": "y" * 50000}}])
            time.sleep(0.005)

    try:
        deadline = time.monotonic() + 10
        while not server.started:
            assert time.monotonic() < deadline, "uvicorn did not start"
            time.sleep(0.01)
        threading.Thread(target=feed, daemon=True).start()
        stalled = stalled_client(port)
        gaps = []
        with ws_client.connect(f"ws://127.0.0.1:{port}/ws", max_size=None) as good:
            good.send(json.dumps({"token": TOKEN}))
            last = time.monotonic()
            end = last + 3 * SEND_TIMEOUT_S
            while time.monotonic() < end:
                good.recv(timeout=5)
                now = time.monotonic()
                gaps.append(now - last)
                last = now
        dropped = [r.getMessage() for r in caplog.records if "WebSocket dropped" in r.getMessage()]
        assert len(dropped) == 1, dropped
        assert max(gaps) < SEND_TIMEOUT_S / 2, f"the reading browser waited {max(gaps):.2f} s for a frame"
        stalled.close()
    finally:
        stop.set()
        server.should_exit = True
        thread.join(10)
