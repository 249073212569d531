"""The console in a real browser (Debian's headless Chromium) against a real stand in simulated time.

sea_sim (lockstep) + sea_driver + sea_safety + a scripted agent at 0.1 A + sea_console, and a probe
node that watches /safety/status, /current_cmd and the simulator's /sea_sim/ground_truth, which the
console never publishes: what the page does is checked where the motor sees it.
"""

from __future__ import annotations

import io
import os
import shutil
import socket
import struct
from pathlib import Path

import pytest

from sea_console.browser import PHONE_WIDTH_PX, BrowserMissingError, open_phone_browser

pytestmark = pytest.mark.graph

WAIT_S = 60.0  # wall-clock patience on this shared, noisy machine
TOKEN = "graph-test-token-0123456789"
SCREENSHOT = Path(__file__).resolve().parents[3] / "docs" / "img" / "console.png"
PHONE_HEIGHT_PX = 1500  # tall enough for the state, controls, live values, the camera and a plot
MIN_SCREENSHOT_BYTES = 10_000  # the page with its plots; a blank or login-only page is a few kB
CAMERA_TOPIC = "/stand_camera/image/compressed"
CAMERA_SIZE_PX = (320, 180)
CAMERA_PERIOD_S = 0.1
AGENT_A = 0.1  # the scripted agent's current
NO_CURRENT_A = 0.005  # "zero" for the motor current, as bench_console judges it


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def probe_qos(latched: bool = False):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def camera_jpeg() -> bytes:
    """A small test picture as JPEG (made here: a gradient and a pendulum-like bar)."""
    import numpy as np
    from PIL import Image, ImageDraw

    w, h = CAMERA_SIZE_PX
    ramp = np.linspace(40, 200, w, dtype=np.uint8)
    pixels = np.stack([np.tile(ramp, (h, 1)), np.full((h, w), 90, np.uint8), np.tile(ramp[::-1], (h, 1))], -1)
    image = Image.fromarray(pixels, "RGB")
    draw = ImageDraw.Draw(image)
    draw.line([(w // 2, 10), (w // 2 + 30, h - 40)], fill=(20, 20, 20), width=6)
    draw.ellipse([w // 2 + 14, h - 56, w // 2 + 46, h - 24], fill=(31, 95, 191))
    draw.text((8, h - 18), "test camera", fill=(255, 255, 255))
    out = io.BytesIO()
    image.save(out, "JPEG", quality=85)
    return out.getvalue()


def png_width_px(data: bytes) -> int:
    """Width from a PNG's IHDR chunk (which the format puts first)."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR", "not a PNG"
    return struct.unpack(">I", data[16:20])[0]


@pytest.fixture
def browser():
    # No skip: `make test` installs Chromium (tools/bootstrap.sh); without it this test fails, saying so.
    try:
        driver = open_phone_browser(PHONE_HEIGHT_PX)
    except BrowserMissingError as exc:
        pytest.fail(str(exc))
    try:
        yield driver
    finally:
        driver.quit()


def trainer_progress(run_id: str, done: int, total: int, seconds_per_episode: float):
    """The trainer's /diagnostics entry (sea_common.eta.progress_status) after 10 episodes at this pace."""
    from diagnostic_msgs.msg import DiagnosticArray

    from sea_common.eta import STAND_TIME, EtaEstimator, progress_status

    eta = EtaEstimator(total)
    for k in range(11):
        eta.episode_done(done - 10 + k, k * seconds_per_episode)
    return DiagnosticArray(status=[progress_status("trainer: progress", run_id, done, eta, STAND_TIME)])


def test_the_page_logs_in_shows_live_values_and_the_camera_shuts_off_rearms_and_works_the_estop_switch(
        launch, ros_node, wait_for, browser, tmp_path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import CompressedImage

    from sea_common.qos import EVENT_QOS
    from sea_msgs.msg import CurrentCommand, EpisodeEvent, PlantTruth, SafetyStatus

    status: list = []
    commands: list = []
    truth: list = []
    ros_node.create_subscription(SafetyStatus, "/safety/status", status.append, probe_qos(latched=True))
    ros_node.create_subscription(CurrentCommand, "/current_cmd", commands.append, probe_qos())
    ros_node.create_subscription(PlantTruth, "/sea_sim/ground_truth", truth.append, probe_qos())
    llc_port, driver_port, web_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM), free_port()
    procs = [
        launch("sea_sim", "sim", params={"clock_mode": "lockstep", "port": llc_port, "driver_port": driver_port,
                                         "command_loss_prob": 0.0, "state_loss_prob": 0.0}),
        launch("sea_driver", "driver", params={"use_sim_time": True, "llc_port": llc_port,
                                               "local_port": driver_port}),
        launch("sea_safety", "supervisor", params={"use_sim_time": True}),
        launch("sea_bringup", "scripted_agent", params={"use_sim_time": True, "current_a": AGENT_A}),
        launch("sea_console", "console", "--port", str(web_port), "--no-foxglove", params={"use_sim_time": True},
               env={**os.environ, "SEA_CONSOLE_TOKEN": TOKEN}),
    ]
    url = f"http://127.0.0.1:{web_port}/"

    def wait(predicate, what: str):
        try:
            return wait_for(predicate, WAIT_S, what)
        except pytest.fail.Exception:
            for proc in procs:
                print(f"---- {proc.name} ----\n" + "\n".join(proc.output().splitlines()[-15:]))
            raise

    def text(element_id: str) -> str:
        return browser.find_element("id", element_id).text

    def shown(element_id: str) -> bool:
        return browser.find_element("id", element_id).is_displayed()

    def motor_current_since(mark: int, pred) -> bool:
        return any(pred(t) for t in truth[mark:])

    wait(lambda: status and status[-1].state_name == "ARMED", "sea_safety ARMED")
    wait(lambda: "console: http://127.0.0.1" in procs[-1].output(), "the console's URL in its output")

    # A wrong token gets nothing: the login page, the reason, and no data anywhere on the page.
    browser.get(url + "#token=wrong-token-0000000000")
    wait(lambda: text("login-error") == "wrong token", "the page to refuse the wrong token")
    assert not shown("app")
    assert browser.execute_script("return document.getElementById('state-name').textContent") == "…"
    assert "ARMED" not in browser.page_source

    # The right token (as the bring-up prints it): logged in, it leaves the address bar, values move.
    browser.get("about:blank")
    browser.get(url + f"#token={TOKEN}")
    wait(lambda: text("state-name") == "ARMED", "the page to show ARMED")
    assert TOKEN not in browser.current_url
    assert browser.execute_script("return window.innerWidth") == PHONE_WIDTH_PX  # laid out at a phone's width
    first = wait(lambda: text("v-time") not in ("", "–") and text("v-time"), "a stand time on the page")
    wait(lambda: text("v-time") != first, "the live stand time to move")

    # The console's discovery has seen the simulator's switch service (the control appears), and in the
    # same pass found no CompressedImage topic: no camera panel, and the API has no image.
    wait(lambda: shown("estop-box"), "the e-stop switch control (the console saw /sea_sim/estop_switch)")
    wait(lambda: text("estop-state") == "released", "the switch state as the LLC reports it")
    assert not shown("camera-box")
    assert "404" in browser.execute_async_script(
        "const done = arguments[0]; fetch('/api/camera').then((r) => done(String(r.status)));")

    # A camera topic appears: the panel shows that very picture.
    jpeg = camera_jpeg()
    camera = ros_node.create_publisher(CompressedImage, CAMERA_TOPIC, 1)
    ros_node.create_timer(CAMERA_PERIOD_S, lambda: camera.publish(CompressedImage(format="jpeg", data=jpeg)))
    wait(lambda: shown("camera-box"), f"the camera panel for {CAMERA_TOPIC}")
    size = wait(lambda: browser.execute_script(
        "const i = document.getElementById('camera'); return i.complete && i.naturalWidth && "
        "[i.naturalWidth, i.naturalHeight];"), "the camera image decoded in the page")
    assert tuple(size) == CAMERA_SIZE_PX

    # A trainer's episode and its progress on /diagnostics: the ETA it computed is shown beside the counter.
    ros_node.create_publisher(EpisodeEvent, "/agent/episode", EVENT_QOS).publish(
        EpisodeEvent(run_id="run-eta", episode=12, event=EpisodeEvent.EVENT_START, trajectory="sine 0.10 Hz"))
    diagnostics = ros_node.create_publisher(DiagnosticArray, "/diagnostics", 10)
    progress = trainer_progress("run-eta", 12, 2048, 58.7)  # 2036 episodes left x 58.7 s: 33.2 h
    progress_timer = ros_node.create_timer(1.0, lambda: diagnostics.publish(progress))  # the trainer's period
    eta_text = "const e = document.getElementById('training-eta'); return e ? e.textContent : '';"
    wait(lambda: browser.execute_script(eta_text) == "ETA 1 d 09 h (stand time)", "the trainer's ETA on the page")
    assert shown("training-eta")
    assert "episode 12" in text("training-info") and "progress 12/2048" in text("training-info")
    ros_node.destroy_timer(progress_timer)

    # A few seconds of plot for the picture (stand time; in lockstep that is about a second of wall time).
    wait(lambda: float(text("v-time")) > float(first) + 5.0, "5 s more of stand time on the page")
    wait(lambda: text("v-applied") == f"{AGENT_A:.3f}", "the agent's current as the applied current on the page")
    shot = tmp_path / "console.png"
    assert browser.save_screenshot(str(shot))
    data = shot.read_bytes()
    assert png_width_px(data) == PHONE_WIDTH_PX and len(data) > MIN_SCREENSHOT_BYTES, (png_width_px(data), len(data))
    if os.environ.get("SEA_CONSOLE_SCREENSHOT"):  # refresh the README's picture on request only
        shutil.copyfile(shot, SCREENSHOT)

    # One tap on shutoff: SHUTOFF on /safety/status, zero on /current_cmd and at the motor, and on the page.
    seen_cmds, seen_truth = len(commands), len(truth)
    browser.find_element("id", "shutoff").click()
    wait(lambda: status[-1].state_name == "SHUTOFF", "SHUTOFF on /safety/status")
    wait(lambda: any(c.limit == CurrentCommand.LIMIT_SHUTOFF and c.current_a == 0.0 and not c.motor_enable
                     for c in commands[seen_cmds:]), "zero current, motor disabled, on /current_cmd")
    wait(lambda: motor_current_since(seen_truth, lambda t: t.commanded_current_a == 0.0
                                     and abs(t.motor_current_a) < NO_CURRENT_A), "no motor current at the LLC")
    wait(lambda: text("state-name") == "SHUTOFF", "the page to show SHUTOFF")
    assert status[-1].shutoff_count == 1

    # Re-arm with the area confirmed but not the encoder: refused, and the page says why.
    browser.find_element("id", "area-clear").click()
    browser.find_element("id", "rearm").click()
    wait(lambda: text("rearm-result").startswith("refused"), "the refusal on the page")
    assert "encoder" in text("rearm-result")
    # The refusal reaches /safety/status with its next periodic report (the state did not change).
    wait(lambda: status[-1].rearm_refused_count == 1, "the refused re-arm counted on /safety/status")
    assert status[-1].state_name == "SHUTOFF"
    later = [c for c in commands[seen_cmds:] if c.limit == CurrentCommand.LIMIT_SHUTOFF]
    assert later and all(c.current_a == 0.0 for c in commands[commands.index(later[0]):])

    # Both confirmations: ARMED again, and the agent's current reaches the motor.
    browser.find_element("id", "encoder-recalibrated").click()
    seen_truth = len(truth)
    browser.find_element("id", "rearm").click()
    wait(lambda: status[-1].state_name == "ARMED" and status[-1].rearm_count == 1, "ARMED after the re-arm")
    wait(lambda: motor_current_since(seen_truth, lambda t: abs(t.motor_current_a - AGENT_A) < NO_CURRENT_A),
         "the agent's current at the motor again")

    # The simulator's e-stop switch (mechanism 4): pressed, the LLC severs motor power, and the
    # supervisor, told by the driver, latches SHUTOFF; the page shows both.
    seen_truth = len(truth)
    browser.find_element("id", "estop-press").click()
    wait(lambda: motor_current_since(seen_truth, lambda t: not t.power_switch_on
                                     and abs(t.motor_current_a) < NO_CURRENT_A), "no motor power at the LLC")
    wait(lambda: shown("power-off") and text("estop-state").startswith("PRESSED"),
         "the page to show the pressed switch (LLC status)")
    wait(lambda: status[-1].state_name == "SHUTOFF" and "e-stop switch pressed" in status[-1].reason,
         "SHUTOFF latched on the press")
    wait(lambda: text("state-name") == "SHUTOFF", "the page to show SHUTOFF")
    # Re-arm while the switch is pressed: refused, and the page says why.
    browser.find_element("id", "rearm").click()
    wait(lambda: "still pressed" in text("rearm-result"), "the refusal (switch pressed) on the page")
    # Released: the motor has power again but stays at zero: a release is no restart.
    seen_truth = len(truth)
    browser.find_element("id", "estop-release").click()
    wait(lambda: not shown("power-off") and text("estop-state") == "released", "the page to show the release")
    assert text("estop-result") == "switch released: motor power available"
    wait(lambda: sum(t.power_switch_on for t in truth[seen_truth:]) >= 50, "half a second of power after release")
    after = [t for t in truth[seen_truth:] if t.power_switch_on]
    assert all(t.commanded_current_a == 0.0 and abs(t.motor_current_a) < NO_CURRENT_A for t in after[5:])
    assert status[-1].state_name == "SHUTOFF"
    # The operator re-arms: the agent's current flows again.
    seen_truth = len(truth)
    browser.find_element("id", "rearm").click()
    wait(lambda: status[-1].state_name == "ARMED" and status[-1].rearm_count == 2, "ARMED after the second re-arm")
    wait(lambda: motor_current_since(seen_truth, lambda t: t.power_switch_on
                                     and abs(t.motor_current_a - AGENT_A) < NO_CURRENT_A),
         "the agent's current at the motor after the re-arm")
