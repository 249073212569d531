"""Debian's headless Chromium at a phone's width, under Selenium: for the browser test and the bench, not the node."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
PHONE_WIDTH_PX = 390  # a phone's CSS width (the page is laid out for it)
HOW_TO_INSTALL = "apt-get install -y chromium chromium-driver (as root), or run `make test`, which does it"


class BrowserMissingError(RuntimeError):
    """Chromium or its driver is not installed; the message says how to install them."""


def missing() -> list[str]:
    """The browser's executables that are not there."""
    return [p for p in (CHROMIUM, CHROMEDRIVER) if not (Path(p).exists() or shutil.which(Path(p).name))]


def open_phone_browser(height_px: int, width_px: int = PHONE_WIDTH_PX) -> Any:
    """A new headless Chromium (selenium WebDriver) with a window of width_px x height_px; quit() it."""
    absent = missing()
    if absent:
        raise BrowserMissingError(f"{', '.join(absent)} missing: {HOW_TO_INSTALL}")
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    options = Options()
    options.binary_location = CHROMIUM
    # --no-sandbox: the tests run as root, where Chromium's sandbox refuses to start.
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", f"--window-size=600,{height_px}"):
        options.add_argument(arg)
    # A window is never narrower than 500 px (--window-size=390 gives 500): the phone's viewport is
    # emulated instead, at one device pixel per CSS pixel so that a screenshot is width_px wide.
    options.add_experimental_option("mobileEmulation", {"deviceMetrics": {
        "width": width_px, "height": height_px, "pixelRatio": 1.0, "touch": True}})
    return webdriver.Chrome(options=options, service=Service(CHROMEDRIVER))
