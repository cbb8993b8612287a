"""The browser console of `rdsl serve`, clicked through a whole arm game in headless Chromium (Selenium)."""

from __future__ import annotations

import os
import random
import shutil
from pathlib import Path

import pytest

pytest.importorskip("fastapi")
webdriver = pytest.importorskip("selenium.webdriver")

from rdsl.runtime import dialogue_log as L  # noqa: E402

from runtime_helpers import ARM, game  # noqa: E402
from serve_helpers import MOVES, Server, wizard  # noqa: E402


def executable(*names: str) -> str | None:
    for name in names:
        found = shutil.which(name) or (f"/usr/bin/{name}" if os.access(f"/usr/bin/{name}", os.X_OK) else None)
        if found:
            return found
    return None


def browser():
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    chromium, driver = executable("chromium", "chromium-browser"), executable("chromedriver")
    if chromium is None or driver is None:
        pytest.skip("chromium or chromedriver not found: `apt-get install chromium chromium-driver` "
                    "(.ci/run does, as root)")
    options = Options()
    options.binary_location = chromium
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1280,1100",
                 "--disable-dev-shm-usage"):
        options.add_argument(flag)
    return webdriver.Chrome(service=Service(driver), options=options)


class Console:
    """The page as a person uses it, each wait bounded."""

    def __init__(self, driver):
        from selenium.webdriver.support.ui import WebDriverWait

        self.d = driver
        self.wait = WebDriverWait(driver, 15)

    def css(self, selector):
        from selenium.webdriver.common.by import By

        return self.d.find_elements(By.CSS_SELECTOR, selector)

    def status(self) -> str:
        return self.css("#status")[0].text

    def turn_number(self) -> str:
        return self.css("#turn-no")[0].text

    def allowed(self) -> list[str]:
        return [b.get_attribute("data-robot-act") for b in self.css("#allowed button")]

    def say(self, label: str) -> None:
        from selenium.webdriver.support.ui import Select

        name = label.split("(")[0]
        plain = self.css(f'button[data-act="{label}"]')
        if plain:
            plain[0].click()
            return
        Select(self.css(f'select[data-act-menu="{name}"]')[0]).select_by_value(label)
        self.css(f'button[data-act-name="{name}"]')[0].click()

    def send(self, robot_act: str, user_acts: list[str]) -> None:
        before = self.turn_number()
        [b for b in self.css("#allowed button") if b.get_attribute("data-robot-act") == robot_act][0].click()
        for label in user_acts:
            self.say(label)
        (self.css("#silence") if not user_acts else self.css("#send"))[0].click()
        self.wait.until(lambda d: self.turn_number() != before)


def child_turn(act: str, seq: list[str], memory: list[str], rng) -> tuple[list[str], list[str]]:
    """What the child does for a robot act, as labels; updates what it knows."""
    if act == "Move(NodYes)" or act[5:-1] in MOVES:
        if act[5:-1] in MOVES:
            seq.append(act[5:-1])
        memory[:] = seq
    if act in ("Request(ContinuePlaying)", "Apology(ContinuePlaying)"):
        return ["Confirm(ContinuePlaying)"], seq
    if act not in ("Request(Movement)", "Provide(YourTurn)"):
        return [], seq
    if len(seq) == len(memory) and len(seq) < 7:
        seq.append(rng.choice(MOVES))
    return [f"Move({m})" for m in seq] + ["Provide(YourTurn)"], seq


def test_a_person_plays_the_child_through_a_whole_arm_game(tmp_path):
    server = Server(str(ARM), "--log", str(tmp_path / "logs"))
    driver = None
    try:
        driver = browser()
        driver.set_page_load_timeout(15)
        driver.get(server.url + "/")
        page = Console(driver)
        page.wait.until(lambda d: "ready" in page.status())
        page.css("#operator")[0].click()
        page.css("#new")[0].click()
        page.wait.until(lambda d: page.status().startswith("session 000001"))
        seq, memory, rng, said = [], [], random.Random(2), []
        for _ in range(60):  # 23 turns are enough
            if "goal reached" in page.status():
                break
            act = wizard(page.allowed(), rng)
            acts, seq = child_turn(act, seq, memory, rng)
            said.append(acts)
            page.send(act, acts)
        assert "goal reached" in page.status()
        assert page.css("#form")[0].text == "l26" and page.turn_number() == "23"
        assert "estimate [" + " ".join(seq) + "]" in page.css("#beliefs")[0].text
        assert len(page.css("#log")[0].text.splitlines()) == 23
        driver.save_screenshot(str(tmp_path / "console.png"))
    finally:
        if driver is not None:
            driver.quit()
        server.stop()
    log = L.read_log(Path(tmp_path / "logs" / "000001.jsonl"), game("arm"))
    assert len(log.turns) == 23 and log.done
    assert [r["said"] for r in log.turns] == said  # the person's acts, annotated
    assert all(h["confidence"] == 0.9 for r in log.turns for h in r["heard"])  # the sliders' default


def test_a_session_already_there_opens_with_the_page(tmp_path):
    """After a restart, the sessions the server resumed are there when the page loads: the one shown
    in the menu is shown on the page, and a turn can be sent at once."""
    server = Server(str(ARM))
    driver = None
    try:
        status, out = server.request("POST", "/api/sessions", {})
        driver = browser()
        driver.get(server.url + "/")
        page = Console(driver)
        page.wait.until(lambda d: page.status().startswith("session 000001"))
        assert page.css("#act")[0].text == out["step"]["act"]["label"]
        page.css("#silence")[0].click()
        page.wait.until(lambda d: page.turn_number() == "1")
    finally:
        if driver is not None:
            driver.quit()
        server.stop()
