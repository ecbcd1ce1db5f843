"""Regenerate the README's picture of the teleop page: docs/teleop/teleop_river.png.

    python experiments/teleop_screenshot.py [--out docs/teleop/teleop_river.png] [--keys iiiia...]

Starts `python -m synjax.teleop --env River-v0 --img-size 128 --port 0` on a scratch file,
opens the page in headless Chromium (`synjax.teleop.browser`, Debian's chromium and
chromium-driver), flies a few steps by key presses (mid-flight, a trajectory under way) and
saves a screenshot of the window.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "teleop" / "teleop_river.png"))
    ap.add_argument("--keys", default="iiiiaiiiidiiiii", help="keys pressed one after another")
    ap.add_argument("--seed", type=int, default=3)
    a = ap.parse_args(argv)
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    from synjax.teleop import browser
    from synjax.teleop.cli import read_address

    if browser.missing():
        print(f"error: {browser.missing()}", file=sys.stderr)
        return 2
    scratch = Path(tempfile.mkdtemp(prefix="synjax-teleop-shot-"))
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "synjax.teleop",
            "--env",
            "River-v0",
            "--img-size",
            "128",
            "--port",
            "0",
            "--seed",
            str(a.seed),
            "--out",
            str(scratch / "demos.npz"),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    driver = None
    try:
        url = read_address(server.stdout)
        if url is None:
            print("error: the teleop server ended without an address", file=sys.stderr)
            return 1
        driver = browser.headless_chromium(1320, 940)
        driver.get(url)
        body = driver.find_element(By.TAG_NAME, "body")
        while body.get_attribute("data-ready") != "1":
            time.sleep(0.1)
        for key in a.keys:
            n = int(body.get_attribute("data-steps"))
            ActionChains(driver).send_keys(key).perform()
            while int(body.get_attribute("data-steps")) == n:
                time.sleep(0.02)
        time.sleep(0.5)
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        driver.save_screenshot(a.out)
        print(
            f"wrote {a.out} ({driver.find_element(By.ID, 'traj').text}, "
            f"{driver.find_element(By.ID, 'message').text or 'no message'})"
        )
    finally:
        if driver is not None:
            driver.quit()
        server.terminate()
        server.wait(timeout=30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
