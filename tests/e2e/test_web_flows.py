"""Every flow of the web page in a real headless Chromium, against the real service on loopback
with local job workers: sign in, drive, save and find, upload, train, evaluate, run.

Each test saves a screenshot into its tmp_path and, when PERSONA_SCREENSHOTS names a directory,
there too (to look at them).
"""

from __future__ import annotations

import os
import re
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.conftest import ADMIN_KEY, idm_follower, start_service
from tests.e2e.test_web import headless_chromium, wait_for
from tests.support import wait_until

pytestmark = [pytest.mark.browser, pytest.mark.sumo, pytest.mark.slow]

TERMINAL = ("succeeded", "failed", "cancelled")


@pytest.fixture(scope="module")
def web_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """One service for the module (start-up is seconds); every test makes its own account."""
    running = start_service(
        tmp_path_factory.mktemp("web") / "data",
        env={"PERSONA_EXECUTOR": "local", "PERSONA_WORKERS": "2"},
    )
    try:
        yield running
    finally:
        running.stop()


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[Any]:
    """Chromium at 1280x800, the smallest desktop screen the page is made for."""
    with headless_chromium(tmp_path / "chrome", "1280,800") as web:
        yield web


class Account:
    """A fresh account of the service, driven over HTTP for the set-up a flow needs."""

    def __init__(self, service: Any, name: str) -> None:
        with httpx.Client(base_url=service.url, timeout=30) as admin:
            response = admin.post(
                "/v1/accounts",
                json={"name": name},
                headers={"Authorization": f"Bearer {ADMIN_KEY}"},
            )
            assert response.status_code == 201, response.text
        self.name = name
        self.key = response.json()["api_key"]
        self.http = httpx.Client(
            base_url=service.url, headers={"Authorization": f"Bearer {self.key}"}, timeout=60
        )

    def driver(self, name: str) -> str:
        response = self.http.post("/v1/drivers", json={"name": name})
        assert response.status_code == 201, response.text
        return str(response.json()["id"])

    def demonstration(self, driver_id: str, name: str = "following", seed: int = 0) -> str:
        csv = idm_follower(n=400, seed=seed).to_csv(index=False).encode()
        response = self.http.post(
            f"/v1/drivers/{driver_id}/demonstrations",
            params={"name": name},
            content=csv,
            headers={"Content-Type": "text/csv"},
        )
        assert response.status_code == 201, response.text
        return str(response.json()["id"])

    def controller(self, driver_id: str, demo_id: str) -> str:
        response = self.http.post(
            "/v1/jobs",
            json={
                "kind": "train",
                "driver_id": driver_id,
                "demonstration_ids": [demo_id],
                "algorithm": "idm_default",
            },
        )
        assert response.status_code == 202, response.text
        job = self.wait(response.json()["id"])
        assert job["status"] == "succeeded", job
        return str(job["result"]["controller_id"])

    def wait(self, job_id: str, timeout: float = 120) -> dict[str, Any]:
        def ended() -> dict[str, Any] | None:
            job = self.http.get(f"/v1/jobs/{job_id}").json()
            return dict(job) if job["status"] in TERMINAL else None

        return wait_until(ended, timeout, every=0.3)  # type: ignore[no-any-return]


@pytest.fixture
def account(web_service: Any, request: pytest.FixtureRequest) -> Iterator[Account]:
    made = Account(web_service, request.node.name[:60])
    try:
        yield made
    finally:
        made.http.close()


def screenshot(web: Any, tmp_path: Path, name: str, show: str | None = None) -> Path:
    """A PNG of the window; ``show`` (a CSS selector) is scrolled into view first."""
    if show:
        web.execute_script(
            "document.querySelector(arguments[0]).scrollIntoView({block: 'center'})", show
        )
        wait_for(
            lambda: web.execute_script(
                "const r = document.querySelector(arguments[0]).getBoundingClientRect();"
                "const middle = (r.top + r.bottom) / 2;"
                "return middle >= 0 && middle <= window.innerHeight",
                show,
            )
        )
    folder = tmp_path / "screenshots"
    folder.mkdir(exist_ok=True)
    path = folder / f"{name}.png"
    web.save_screenshot(str(path))
    extra = os.environ.get("PERSONA_SCREENSHOTS")
    if extra:
        Path(extra).mkdir(parents=True, exist_ok=True)
        shutil.copy(path, Path(extra) / path.name)
    return path


def after_refresh(web: Any) -> None:
    """Return once the page's next periodic refresh (every 5 s) has run to its end."""
    before = web.execute_script("return state.refreshes")
    wait_for(lambda: web.execute_script("return state.refreshes") > before, timeout=20)


def by_id(web: Any, element_id: str) -> Any:
    from selenium.webdriver.common.by import By

    return web.find_element(By.ID, element_id)


def text(web: Any, element_id: str) -> str:
    return str(by_id(web, element_id).text)


def sign_in(web: Any, url: str, key: str) -> None:
    web.get(url + "/")
    field = by_id(web, "api-key")
    field.clear()
    field.send_keys(key)
    by_id(web, "sign-in").click()
    wait_for(lambda: "signed in as" in text(web, "whoami"))


def tab(web: Any, name: str) -> None:
    by_id(web, f"tab-{name}").click()
    wait_for(lambda: by_id(web, f"panel-{name}").is_displayed())


def rows(web: Any, table: str) -> list[str]:
    from selenium.webdriver.common.by import By

    return [r.text for r in web.find_elements(By.CSS_SELECTOR, f"#{table} tbody tr")]


def choose(web: Any, select_id: str, *, value: str | None = None, text_: str | None = None) -> None:
    from selenium.webdriver.support.ui import Select

    select = Select(by_id(web, select_id))
    wait_for(lambda: len(select.options) > 0)
    if value is not None:
        wait_for(lambda: any(o.get_attribute("value") == value for o in select.options))
        select.select_by_value(value)
    if text_ is not None:
        wait_for(lambda: any(text_ in o.text for o in select.options))
        for option in select.options:
            if text_ in option.text:
                select.select_by_visible_text(option.text)
                break


def image_loaded(web: Any, css: str) -> bool:
    return bool(
        web.execute_script(
            "const i = document.querySelector(arguments[0]);"
            "return Boolean(i && i.complete && i.naturalWidth > 100);",
            css,
        )
    )


def test_sign_in_and_a_wrong_key_clears_the_screen(  # type: ignore[no-untyped-def]
    web_service, account, browser, tmp_path
) -> None:
    account.driver("alice")
    sign_in(browser, web_service.url, account.key)
    wait_for(lambda: any("alice" in r for r in rows(browser, "drivers")))
    assert account.name in text(browser, "whoami")

    field = by_id(browser, "api-key")
    field.send_keys("pk_not_a_key")
    by_id(browser, "sign-in").click()
    wait_for(lambda: "refused" in text(browser, "status"))
    assert rows(browser, "drivers") == [] and rows(browser, "demos") == []
    assert text(browser, "whoami") == "not signed in"
    assert by_id(browser, "api-key").get_attribute("value") == ""
    assert browser.execute_script("return sessionStorage.getItem('persona.key')") is None
    screenshot(browser, tmp_path, "sign_in_wrong_key")

    # The right key again, then signing out, also leaves nothing on screen.
    sign_in(browser, web_service.url, account.key)
    wait_for(lambda: any("alice" in r for r in rows(browser, "drivers")))
    by_id(browser, "sign-out").click()
    wait_for(lambda: rows(browser, "drivers") == [])


def test_drive_20_s_in_ring_road_save_and_find_it(  # type: ignore[no-untyped-def]
    web_service, account, browser, tmp_path
) -> None:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    sign_in(browser, web_service.url, account.key)
    by_id(browser, "driver-name").send_keys("browser-driver")
    by_id(browser, "new-driver").submit()
    wait_for(lambda: any("browser-driver" in r for r in rows(browser, "drivers")))

    tab(browser, "drive")
    choose(browser, "scenario", value="ring_road")
    choose(browser, "session-driver", text_="browser-driver")
    choose(browser, "session-rate", value="2")  # 20 s of SUMO in ~10 s of wall time
    by_id(browser, "start").click()
    wait_for(lambda: "driving" in text(browser, "drive-status"), timeout=60)

    # A careful driver: throttle while the gap is long, brake when it closes (the ring's
    # cars start at rest, so flooring it ends in a collision).
    road = by_id(browser, "road")
    held, fastest = None, 0.0
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        driven = browser.execute_script("return state.session ? state.session.driven : 0")
        if driven >= 20:
            break
        gap_text = text(browser, "r-gap").split()[0]
        gap = 1e9 if gap_text in ("free", "–") else float(gap_text)
        speed = float(text(browser, "r-speed").split()[0])
        fastest = max(fastest, speed)
        want = (
            Keys.ARROW_UP
            if speed < 6 and gap > 2 * speed + 8
            else Keys.ARROW_DOWN
            if gap < 1.5 * speed + 5
            else None
        )
        if want != held:
            chain = ActionChains(browser)
            if held is not None:
                chain.key_up(held, road)
            if want is not None:
                chain.key_down(want, road)
            chain.perform()
            held = want
        time.sleep(0.05)  # the driver's reaction time: how often it looks and acts
    if held is not None:
        ActionChains(browser).key_up(held, road).perform()
    screenshot(browser, tmp_path, "drive_ring_road")
    assert browser.execute_script("return state.session.driven") >= 20, text(
        browser, "drive-status"
    )
    assert "Collision" not in text(browser, "drive-status")
    assert fastest > 2.0

    # The drop-down survives the page's periodic refresh (it used to reset every 5 s).
    after_refresh(browser)
    chosen = browser.execute_script("return document.querySelector('#session-driver').value")
    assert chosen.startswith("drv_")

    # Saving without a driver says so, and stores nothing.
    choose(browser, "session-driver", value="")
    by_id(browser, "save").click()
    wait_for(lambda: "Choose the driver" in text(browser, "drive-status"))
    assert account.http.get("/v1/demonstrations").json()["count"] == 0

    choose(browser, "session-driver", text_="browser-driver")
    by_id(browser, "save").click()
    wait_for(lambda: "saved demonstration" in text(browser, "drive-status"))
    demos = account.http.get("/v1/demonstrations").json()
    assert demos["count"] == 1 and demos["data"][0]["rows"] >= 200
    demo = demos["data"][0]
    by_id(browser, "stop").click()
    wait_for(lambda: account.http.get("/v1/sessions").json()["count"] == 0)

    # ...and find it: the demonstrations list, with its plots.
    tab(browser, "data")
    wait_for(lambda: any(demo["id"] in r for r in rows(browser, "demos")))
    browser.find_element("css selector", f'#demos tr[data-id="{demo["id"]}"] button').click()
    wait_for(lambda: "rows" in text(browser, "demo-plot-note"))
    screenshot(browser, tmp_path, "drive_saved_and_found")


def test_upload_a_bad_file_shows_the_api_message(  # type: ignore[no-untyped-def]
    web_service, account, browser, tmp_path
) -> None:
    account.driver("carol")
    sign_in(browser, web_service.url, account.key)
    wait_for(lambda: any("carol" in r for r in rows(browser, "drivers")))
    browser.find_element("css selector", "#drivers tbody tr button").click()
    wait_for(lambda: "carol" in text(browser, "demos-filter"))

    bad = tmp_path / "bad.csv"
    bad.write_text("t,velocity\n0,1\n0.1,2\n")
    by_id(browser, "upload-file").send_keys(str(bad))
    by_id(browser, "upload-button").click()
    wait_for(lambda: "refused" in text(browser, "upload-message"))
    message = text(browser, "upload-message")
    assert "speed" in message, message  # the API names what is missing
    screenshot(browser, tmp_path, "upload_bad_file")

    good = tmp_path / "good.csv"
    good.write_text(idm_follower(n=300).to_csv(index=False))
    by_id(browser, "upload-file").send_keys(str(good))
    by_id(browser, "upload-button").click()
    wait_for(lambda: "stored" in text(browser, "upload-message"))
    wait_for(lambda: any("good.csv" in r for r in rows(browser, "demos")))


def test_train_and_see_progress_reach_100(  # type: ignore[no-untyped-def]
    web_service, account, browser, tmp_path
) -> None:
    browser.set_window_size(1366, 768)  # a laptop screen
    driver = account.driver("dave")
    account.demonstration(driver, "morning")
    account.demonstration(driver, "evening", seed=1)
    sign_in(browser, web_service.url, account.key)
    tab(browser, "train")
    choose(browser, "train-driver", value=driver)
    choose(browser, "train-algorithm", value="idm")
    choose(browser, "train-demos", text_="morning")
    choose(browser, "train-demos", text_="evening")
    by_id(browser, "train-button").click()
    wait_for(lambda: text(browser, "job-percent") == "100 %", timeout=150)
    wait_for(lambda: "succeeded" in text(browser, "job-phase"), timeout=30)
    wait_for(lambda: by_id(browser, "controller-detail").is_displayed())
    assert "idm" in text(browser, "controller-title")
    # the lineage says which form the controller took (a GBIRL fit may become Krauss)
    assert re.search(r"controller kind\s+idm", text(browser, "controller-lineage"))
    assert len(browser.execute_script("return state.live.losses")) >= 1
    screenshot(browser, tmp_path, "train_done", show="#job-live")


def test_cancel_a_training(  # type: ignore[no-untyped-def]
    web_service, account, browser, tmp_path
) -> None:
    driver = account.driver("erin")
    account.demonstration(driver, "long")
    sign_in(browser, web_service.url, account.key)
    tab(browser, "train")
    choose(browser, "train-driver", value=driver)
    choose(browser, "train-algorithm", value="gbirl")
    choose(browser, "train-demos", text_="long")
    by_id(browser, "train-button").click()
    wait_for(lambda: by_id(browser, "cancel-job").is_enabled())
    by_id(browser, "cancel-job").click()
    wait_for(lambda: "cancelled" in text(browser, "job-phase"), timeout=60)
    screenshot(browser, tmp_path, "train_cancelled")


def test_open_an_evaluation_and_see_its_plots(  # type: ignore[no-untyped-def]
    web_service, account, browser, tmp_path
) -> None:
    driver = account.driver("frank")
    demo = account.demonstration(driver, "commute")
    controller = account.controller(driver, demo)
    sign_in(browser, web_service.url, account.key)
    tab(browser, "results")
    choose(browser, "eval-controllers", value=controller)
    choose(browser, "eval-demos", value=demo)
    choose(browser, "eval-loop", value="numpy")
    by_id(browser, "eval-button").click()
    wait_for(lambda: image_loaded(browser, "#result-plots img"), timeout=120)
    assert "spacing RMSPE" in text(browser, "result-metrics")
    wait_for(lambda: "plot(s)" in text(browser, "result-status"))
    screenshot(browser, tmp_path, "evaluation_plots", show="#result-plots img")


def test_start_a_run_and_see_its_space_time_plot(  # type: ignore[no-untyped-def]
    web_service, account, browser, tmp_path
) -> None:
    driver = account.driver("grace")
    controller = account.controller(driver, account.demonstration(driver))
    sign_in(browser, web_service.url, account.key)
    tab(browser, "results")
    choose(browser, "run-scenario", value="ring_road")
    choose(browser, "run-controller", value=controller)
    count, duration = by_id(browser, "run-count"), by_id(browser, "run-duration")
    count.clear()
    count.send_keys("5")
    duration.clear()
    duration.send_keys("30")
    by_id(browser, "run-button").click()
    wait_for(lambda: image_loaded(browser, 'img[data-name="space_time.png"]'), timeout=120)
    assert "mean speed" in text(browser, "result-metrics")
    screenshot(browser, tmp_path, "run_space_time", show='img[data-name="space_time.png"]')


def test_drive_with_a_gamepad(  # type: ignore[no-untyped-def]
    web_service, account, browser, tmp_path
) -> None:
    sign_in(browser, web_service.url, account.key)
    # Headless Chromium has no gamepad: the Gamepad API is stood in for by a pad whose left
    # stick is pushed fully forward (axis 1 at -1 is throttle).
    browser.execute_script(
        "const pad = {id: 'test pad', connected: true, axes: [0, -1, 0, 0],"
        " buttons: Array.from({length: 17}, () => ({pressed: false, value: 0}))};"
        "navigator.getGamepads = () => [pad];"
    )
    tab(browser, "drive")
    choose(browser, "scenario", value="leader_replay")
    by_id(browser, "start").click()
    wait_for(lambda: "driving" in text(browser, "drive-status"), timeout=60)
    wait_for(lambda: "test pad" in text(browser, "gamepad"))
    start = float(text(browser, "r-speed").split()[0])
    wait_for(lambda: float(text(browser, "r-speed").split()[0]) > start + 1.0)
    screenshot(browser, tmp_path, "drive_gamepad")
    by_id(browser, "stop").click()
    wait_for(lambda: account.http.get("/v1/sessions").json()["count"] == 0)


def test_lists_are_paginated_and_keep_the_keyboard_focus(  # type: ignore[no-untyped-def]
    web_service, account, browser, tmp_path
) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    for i in range(12):
        account.driver(f"driver-{i:02d}")
    sign_in(browser, web_service.url, account.key)
    pager = '.pager[data-list="drivers"]'
    wait_for(lambda: "1–10 of 12" in browser.find_element(By.CSS_SELECTOR, pager).text)
    assert len(rows(browser, "drivers")) == 10

    # Keyboard only: focus "next page", press Enter.
    following = browser.find_element(By.CSS_SELECTOR, f"{pager} button[aria-label^='next']")
    browser.execute_script("arguments[0].focus()", following)
    following.send_keys(Keys.ENTER)
    wait_for(lambda: "11–12 of 12" in browser.find_element(By.CSS_SELECTOR, pager).text)
    assert len(rows(browser, "drivers")) == 2

    # A button in a list keeps the focus through the page's periodic refresh.
    choose_button = browser.find_element(By.CSS_SELECTOR, "#drivers tbody tr button")
    browser.execute_script("arguments[0].focus()", choose_button)
    after_refresh(browser)
    assert browser.execute_script("return document.activeElement === arguments[0]", choose_button)
    choose_button.send_keys(Keys.ENTER)
    wait_for(lambda: "driver-" in text(browser, "demos-filter"))
    # The table is rebuilt to mark the chosen row; the focus stays on that row's button.
    wait_for(
        lambda: browser.execute_script(
            "const a = document.activeElement;"
            "return a.tagName === 'BUTTON' && a.closest('#drivers tbody tr') !== null"
        )
    )
    screenshot(browser, tmp_path, "pagination")

    # Every form control has a label the screen reader can read.
    unlabelled = browser.execute_script(
        "return [...document.querySelectorAll('input, select')].filter((e) =>"
        " !(e.labels && e.labels.length) && !e.getAttribute('aria-label')).map((e) => e.id)"
    )
    assert unlabelled == []
