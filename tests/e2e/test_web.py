"""The web page in a real headless Chromium: log in, add a driver, drive, save."""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import ADMIN_KEY, require
from tests.support import wait_until

pytestmark = [pytest.mark.browser, pytest.mark.sumo, pytest.mark.slow]


def chromium() -> tuple[str, str]:
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if not (browser and driver):
        require("chromium and chromedriver", "apt-get install chromium chromium-driver")
    assert browser and driver
    return browser, driver


@contextlib.contextmanager
def headless_chromium(profile: Path, size: str = "1280,900") -> Iterator[Any]:
    """A headless Chromium driven by selenium, with its profile in ``profile``."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    binary, driver = chromium()
    options = webdriver.ChromeOptions()
    options.binary_location = binary
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--window-size={size}",
        f"--user-data-dir={profile}",
    ):
        options.add_argument(flag)
    web = webdriver.Chrome(service=Service(driver), options=options)
    web.set_page_load_timeout(30)
    try:
        yield web
    finally:
        web.quit()


@pytest.fixture
def browser(tmp_path):  # type: ignore[no-untyped-def]
    with headless_chromium(tmp_path / "chrome") as web:
        yield web


def wait_for(predicate, timeout: float = 20.0):  # type: ignore[no-untyped-def]
    """:func:`tests.support.wait_until`, polling at the page's pace."""
    return wait_until(predicate, timeout, every=0.1)


def test_drive_in_the_browser(service, browser, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.ui import Select

    browser.get(service.url + "/")
    browser.find_element(By.ID, "api-key").send_keys(ADMIN_KEY)
    browser.find_element(By.ID, "sign-in").click()
    wait_for(lambda: "admin" in browser.find_element(By.ID, "whoami").text)

    browser.find_element(By.ID, "driver-name").send_keys("browser-driver")
    browser.find_element(By.CSS_SELECTOR, "#new-driver button").click()
    wait_for(lambda: "browser-driver" in browser.find_element(By.ID, "drivers").text)
    browser.find_element(By.ID, "tab-drive").click()
    wait_for(lambda: len(Select(browser.find_element(By.ID, "scenario")).options) >= 5)
    Select(browser.find_element(By.ID, "scenario")).select_by_value("leader_replay")
    Select(browser.find_element(By.ID, "session-driver")).select_by_visible_text("browser-driver")
    browser.find_element(By.ID, "start").click()
    wait_for(lambda: "driving" in browser.find_element(By.ID, "drive-status").text, timeout=60)

    body = browser.find_element(By.TAG_NAME, "body")

    def speed() -> float:
        return float(browser.find_element(By.ID, "r-speed").text.split()[0] or 0)

    def driven() -> float:
        return float(browser.execute_script("return state.session ? state.session.driven : 0"))

    # Throttle held until the car is moving and 2 s of driving are recorded, then released.
    ActionChains(browser).key_down(Keys.ARROW_UP, body).perform()
    wait_for(lambda: speed() > 0.5 and driven() >= 2.0, timeout=30)
    ActionChains(browser).key_up(Keys.ARROW_UP, body).perform()
    assert speed() > 0.5
    browser.save_screenshot(str(tmp_path / "drive.png"))

    browser.find_element(By.ID, "save").click()
    wait_for(lambda: "saved demonstration" in browser.find_element(By.ID, "drive-status").text)
    demos = service.client().list_demonstrations()
    assert demos.count == 1 and demos.data[0].source == "session" and demos.data[0].rows >= 15
    browser.find_element(By.ID, "stop").click()
    wait_for(lambda: service.client().list_sessions().count == 0)
