"""Headless Chromium through Selenium, for the report's browser test and benchmark.

Debian's ``chromium`` and ``chromium-driver`` packages; the driver path is given explicitly so
Selenium Manager never tries to download a browser or driver. Selenium is an optional
dependency (the ``test`` extra): it is imported inside ``headless_chromium``.
"""
from __future__ import annotations

import shutil
from pathlib import Path

from pipeline.errors import SettingsError

CHROMEDRIVER = "/usr/bin/chromedriver"
CHROMIUM = "/usr/bin/chromium"


def find_chromium() -> tuple[str, str]:
    """(chromium binary, chromedriver) or SettingsError naming what is missing."""
    browser = CHROMIUM if Path(CHROMIUM).exists() else shutil.which("chromium")
    driver = CHROMEDRIVER if Path(CHROMEDRIVER).exists() else shutil.which("chromedriver")
    if not browser or not driver:
        raise SettingsError("headless Chromium needs the Debian packages chromium and "
                            "chromium-driver (apt-get install chromium chromium-driver)")
    return browser, driver


def headless_chromium(width: int = 1400, height: int = 1000):
    """A Selenium Chrome WebDriver on headless Chromium, with the browser console log kept
    (``driver.get_log("browser")``). The caller quits it."""
    from selenium import webdriver  # optional heavy dependency (test extra)
    from selenium.webdriver.chrome.service import Service

    browser, driver = find_chromium()
    opts = webdriver.ChromeOptions()
    opts.binary_location = browser
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                f"--window-size={width},{height}", "--allow-file-access-from-files",
                "--no-first-run", "--disable-extensions", "--disable-background-networking"):
        opts.add_argument(arg)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(executable_path=driver), options=opts)
