"""A screenshot of the leaderboard page in headless Chromium, for the documentation.

python scripts/leaderboard_screenshot.py [--page PAGE.html] [--out PNG]

By default leaderboard/index.html into docs/leaderboard-page.png. Needs the ``docs``
extra (Selenium) and Debian's ``chromium`` and ``chromium-driver`` (``apt-get install
chromium chromium-driver``); ``CHROMIUM`` and ``CHROMEDRIVER`` name other binaries.
:func:`chromium` is also the browser of ``tests/test_webpage.py``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
WINDOW = (1280, 1000)  # px, the screenshot's size


def browser_paths() -> tuple[str | None, str | None]:
    """The Chromium and chromedriver binaries: ``$CHROMIUM``/``$CHROMEDRIVER`` or on PATH."""
    browser = os.environ.get("CHROMIUM") or shutil.which("chromium")
    browser = browser or shutil.which("chromium-browser")
    driver = os.environ.get("CHROMEDRIVER") or shutil.which("chromedriver")
    return browser, driver


def chromium(width: int = WINDOW[0], height: int = WINDOW[1]) -> Any:
    """A headless Chromium under Selenium with the browser console log kept.

    Raises:
        RuntimeError: Chromium or chromedriver not found (nothing is downloaded).
    """
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    browser, driver = browser_paths()
    if browser is None or driver is None:
        raise RuntimeError(
            "Chromium and chromedriver are needed: apt-get install chromium chromium-driver"
        )
    options = webdriver.ChromeOptions()
    options.binary_location = browser
    # --no-sandbox: CI runs as root, where Chromium's sandbox refuses to start.
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 f"--window-size={width},{height}", "--hide-scrollbars"):  # fmt: skip
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(options=options, service=Service(executable_path=driver))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--page", default=str(ROOT / "leaderboard" / "index.html"))
    parser.add_argument("--out", default=str(ROOT / "docs" / "leaderboard-page.png"))
    args = parser.parse_args(argv)
    from cable_env.bench.files import write_atomic

    driver = chromium()
    try:
        driver.get(Path(args.page).resolve().as_uri())
        png = driver.get_screenshot_as_png()
    finally:
        driver.quit()
    write_atomic(args.out, png)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
