"""A headless Chromium driven by Selenium, for checking and photographing the HTML pages.

Uses the system browser (Debian's ``chromium`` and ``chromium-driver`` packages, installed by
``.ci/run``) and the ``selenium`` package of the ``dev`` extra; nothing is downloaded. The
flags keep the browser off the network (no updates, sync or background fetches) and
sandbox-free, as it runs as root in CI containers.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from typing import Any, Iterator

__all__ = ["CHROMIUM_FLAGS", "chromium_paths", "headless_chromium"]

CHROMIUM_FLAGS: tuple[str, ...] = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-dev-shm-usage",
)


def chromium_paths() -> tuple[str | None, str | None]:
    """(browser, driver) executables: ``$CHROMIUM`` / ``$CHROMEDRIVER`` or the first of the usual
    names on ``PATH``; None for one that is absent."""
    browser = os.environ.get("CHROMIUM") or next(
        (p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None)
    driver = os.environ.get("CHROMEDRIVER") or shutil.which("chromedriver")
    return browser, driver


@contextlib.contextmanager
def headless_chromium(width: int = 1400, height: int = 900) -> Iterator[Any]:
    """A Selenium WebDriver on a headless Chromium with a ``width`` x ``height`` px window and the
    browser console log kept (``driver.get_log("browser")``). Raises RuntimeError naming what to
    install when the browser, its driver or selenium is missing."""
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        raise RuntimeError("selenium is not installed: pip install -e '.[dev]'") from None
    browser, driver_path = chromium_paths()
    if browser is None or driver_path is None:
        raise RuntimeError("no chromium and chromedriver on PATH: apt-get install chromium chromium-driver "
                           "(or set $CHROMIUM and $CHROMEDRIVER)")
    opts = webdriver.ChromeOptions()
    opts.binary_location = browser
    for flag in CHROMIUM_FLAGS:
        opts.add_argument(flag)
    opts.add_argument(f"--window-size={width},{height}")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    drv = webdriver.Chrome(options=opts, service=Service(executable_path=driver_path))
    try:
        yield drv
    finally:
        drv.quit()
