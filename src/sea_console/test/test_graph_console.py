"""The console in a real browser (Debian's headless Chromium) against a real stand in simulated time.

sea_sim (lockstep) + sea_driver + sea_safety + a scripted agent at 0.1 A + sea_console, and a probe
node that watches /safety/status and /current_cmd, which the console never publishes: what the page
does is checked where the motor sees it.
"""

from __future__ import annotations

import os
import shutil
import socket
from pathlib import Path

import pytest

pytestmark = pytest.mark.graph

WAIT_S = 60.0  # wall-clock patience on this shared, noisy machine
TOKEN = "graph-test-token-0123456789"
CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
SCREENSHOT = Path(__file__).resolve().parents[3] / "docs" / "img" / "console.png"
PHONE = (390, 1500)  # a phone's width; tall enough for the state, controls, live values and a plot


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def probe_qos(latched: bool = False):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


@pytest.fixture
def browser():
    # No skip: `make test` installs these (tools/bootstrap.sh); without them this test fails, saying so.
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not (Path(p).exists() or shutil.which(Path(p).name))]
    if missing:
        pytest.fail(f"{', '.join(missing)} missing: apt-get install -y chromium chromium-driver (as root), "
                    "or run `make test`, which does it")
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    options = Options()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", f"--window-size={PHONE[0]},{PHONE[1]}"):
        options.add_argument(arg)
    driver = webdriver.Chrome(options=options, service=Service(CHROMEDRIVER))
    try:
        yield driver
    finally:
        driver.quit()


def test_the_page_logs_in_shows_live_values_shuts_off_and_explains_a_refused_rearm(
        launch, ros_node, wait_for, browser, tmp_path) -> None:
    from sea_msgs.msg import CurrentCommand, SafetyStatus

    status: list = []
    commands: list = []
    ros_node.create_subscription(SafetyStatus, "/safety/status", status.append, probe_qos(latched=True))
    ros_node.create_subscription(CurrentCommand, "/current_cmd", commands.append, probe_qos())
    llc_port, driver_port, web_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM), free_port()
    procs = [
        launch("sea_sim", "sim", params={"clock_mode": "lockstep", "port": llc_port, "driver_port": driver_port,
                                         "command_loss_prob": 0.0, "state_loss_prob": 0.0}),
        launch("sea_driver", "driver", params={"use_sim_time": True, "llc_port": llc_port,
                                               "local_port": driver_port}),
        launch("sea_safety", "supervisor", params={"use_sim_time": True}),
        launch("sea_bringup", "scripted_agent", params={"use_sim_time": True, "current_a": 0.1}),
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

    wait(lambda: status and status[-1].state_name == "ARMED", "sea_safety ARMED")
    wait(lambda: "console: http://127.0.0.1" in procs[-1].output(), "the console's URL in its output")

    # A wrong token gets nothing: the login page, the reason, and no data anywhere on the page.
    browser.get(url + "#token=wrong-token-0000000000")
    wait(lambda: text("login-error") == "wrong token", "the page to refuse the wrong token")
    assert not browser.find_element("id", "app").is_displayed()
    assert browser.execute_script("return document.getElementById('state-name').textContent") == "…"
    assert "ARMED" not in browser.page_source

    # The right token (as the bring-up prints it): logged in, it leaves the address bar, values move.
    browser.get("about:blank")
    browser.get(url + f"#token={TOKEN}")
    wait(lambda: text("state-name") == "ARMED", "the page to show ARMED")
    assert TOKEN not in browser.current_url
    first = wait(lambda: text("v-time") not in ("", "–") and text("v-time"), "a stand time on the page")
    wait(lambda: text("v-time") != first, "the live stand time to move")
    # A few seconds of plot for the picture (stand time; in lockstep that is about a second of wall time).
    wait(lambda: float(text("v-time")) > float(first) + 5.0, "5 s more of stand time on the page")
    wait(lambda: text("v-applied") == "0.100", "the agent's 0.1 A as the applied current on the page")
    browser.save_screenshot(str(tmp_path / "console.png"))
    if os.environ.get("SEA_CONSOLE_SCREENSHOT"):  # refresh the README's picture on request only
        shutil.copyfile(tmp_path / "console.png", SCREENSHOT)

    # One tap on shutoff: SHUTOFF on /safety/status, zero on /current_cmd, and on the page.
    seen_cmds = len(commands)
    browser.find_element("id", "shutoff").click()
    wait(lambda: status[-1].state_name == "SHUTOFF", "SHUTOFF on /safety/status")
    wait(lambda: any(c.limit == CurrentCommand.LIMIT_SHUTOFF and c.current_a == 0.0 and not c.motor_enable
                     for c in commands[seen_cmds:]), "zero current, motor disabled, on /current_cmd")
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
