"""The console over HTTPS with a self-signed certificate made here (openssl CLI), and bad TLS files refused."""

from __future__ import annotations

import json
import os
import shutil
import socket
import ssl
import subprocess
from pathlib import Path

import httpx
import pytest

TOKEN = "https-test-token-0123456789"
WAIT_S = 60.0
REASON = "published by test_https"  # the status the console must pass on, word for word


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_certificate(folder: Path, name: str = "console") -> tuple[Path, Path]:
    """A self-signed certificate for 127.0.0.1 and its unencrypted key (the `cryptography` package is not here)."""
    if shutil.which("openssl") is None:
        pytest.fail("openssl missing: apt-get install -y openssl")
    cert, key = folder / f"{name}.pem", folder / f"{name}.key"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
                    "-days", "1", "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1",
                    "-keyout", str(key), "-out", str(cert)], check=True, capture_output=True, timeout=30)
    return cert, key


@pytest.mark.graph
def test_https_needs_the_token_serves_the_status_and_the_websocket_and_plain_http_gets_nothing(
        launch, ros_node, wait_for, tmp_path) -> None:
    import websockets.sync.client as ws_client

    from sea_common import topics
    from sea_common.qos import writer_qos
    from sea_msgs.msg import SafetyStatus

    cert, key = make_certificate(tmp_path)
    writer = ros_node.create_publisher(SafetyStatus, "/safety/status", writer_qos(topics.STATUS))
    writer.publish(SafetyStatus(state=SafetyStatus.STATE_ARMED, state_name="ARMED", reason=REASON))
    port = free_port()
    console = launch("sea_console", "console", "--port", str(port), "--no-foxglove", "--certfile", str(cert),
                     "--keyfile", str(key), env={**os.environ, "SEA_CONSOLE_TOKEN": TOKEN})
    wait_for(lambda: f"console: https://127.0.0.1:{port}/" in console.output(), WAIT_S, "the console's https URL")
    base, auth = f"https://127.0.0.1:{port}", {"Authorization": f"Bearer {TOKEN}"}
    trusted = ssl.create_default_context(cafile=str(cert))  # trusts this certificate only

    def status() -> httpx.Response | None:
        try:
            return httpx.get(f"{base}/api/status", headers=auth, verify=trusted, timeout=5)
        except httpx.TransportError:
            return None  # not listening yet

    answer = wait_for(lambda: (r := status()) is not None and r.status_code == 200 and r, WAIT_S,
                      "GET /api/status over https with the token")
    assert answer.json()["reason"] == REASON and answer.json()["state_name"] == "ARMED"
    assert httpx.get(f"{base}/api/status", verify=trusted, timeout=5).status_code == 401
    # The page's live data over wss:// with the same certificate.
    with ws_client.connect(f"wss://127.0.0.1:{port}/ws", ssl=trusted, open_timeout=10) as ws:
        ws.send(json.dumps({"token": TOKEN}))
        snapshot = json.loads(ws.recv(timeout=10))
    assert snapshot["type"] == "snapshot" and snapshot["status"]["reason"] == REASON
    # Really this certificate: a client that trusts only the system's CAs refuses it ...
    with pytest.raises(httpx.ConnectError, match="CERTIFICATE_VERIFY_FAILED"):
        httpx.get(f"{base}/api/status", headers=auth, timeout=5)
    # ... and plain http on the same port gets no answer at all (the token would have crossed in clear).
    with pytest.raises(httpx.TransportError):
        httpx.get(f"http://127.0.0.1:{port}/api/status", headers=auth, timeout=5)
    assert console.alive()


@pytest.mark.parametrize(("case", "message"), [
    ("missing certificate", "no such file"),
    ("missing key", "no such file"),
    ("certificate without its key", "--certfile and --keyfile go together"),
    ("not PEM", "not a PEM certificate and its PEM private key"),
    ("another certificate's key", "the key is not the certificate's"),
    ("key and certificate swapped", "not a PEM certificate and its PEM private key"),
    ("encrypted key", "the key is encrypted"),  # and no passphrase prompt: stdin is closed here
])
def test_bad_tls_files_stop_the_console_with_one_line_and_exit_2(ros_executable, tmp_path, case, message) -> None:
    cert, key = make_certificate(tmp_path)
    _, other_key = make_certificate(tmp_path, "other")
    garbage = tmp_path / "garbage.pem"
    garbage.write_text("not a certificate\n")
    encrypted = tmp_path / "encrypted.key"
    subprocess.run(["openssl", "pkey", "-in", str(key), "-aes256", "-passout", "pass:secret", "-out", str(encrypted)],
                   check=True, capture_output=True, timeout=30)
    options = {
        "missing certificate": ["--certfile", str(tmp_path / "none.pem"), "--keyfile", str(key)],
        "missing key": ["--certfile", str(cert), "--keyfile", str(tmp_path / "none.key")],
        "certificate without its key": ["--certfile", str(cert)],
        "not PEM": ["--certfile", str(garbage), "--keyfile", str(key)],
        "another certificate's key": ["--certfile", str(cert), "--keyfile", str(other_key)],
        "key and certificate swapped": ["--certfile", str(key), "--keyfile", str(cert)],
        "encrypted key": ["--certfile", str(cert), "--keyfile", str(encrypted)],
    }[case]
    run = subprocess.run([str(ros_executable("sea_console", "console")), "--port", str(free_port()), "--no-foxglove",
                          *options], capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL,
                         env={**os.environ, "SEA_CONSOLE_TOKEN": TOKEN})
    assert run.returncode == 2, run.stdout + run.stderr
    lines = run.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("sea_console: error: --") and message in lines[0], run.stderr
    assert "console:" not in run.stdout  # it never started serving
