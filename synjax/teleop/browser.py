"""Debian's Chromium under Selenium, headless, for the teleop page's test and its screenshot.
Selenium (the `test` extra) is imported only here; the driver is Debian's, given explicitly,
so Selenium Manager downloads nothing; every profile is a fresh directory.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
CHROMIUM_ARGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


def missing() -> str | None:
    """Why a browser cannot be started here (None when it can)."""
    for p in (CHROMIUM, CHROMEDRIVER):
        if not p.exists():
            return f"no {p} (apt-get install chromium chromium-driver; .ci/run does)"
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install -e '.[test]')"
    return None


def headless_chromium(width: int = 1280, height: int = 900) -> Any:
    """A Selenium `webdriver.Chrome` on Debian's Chromium, headless, with a fresh profile."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for arg in CHROMIUM_ARGS:
        options.add_argument(arg)
    options.add_argument(f"--window-size={width},{height}")
    options.add_argument(f"--user-data-dir={tempfile.mkdtemp(prefix='synjax-chromium-')}")
    return webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
