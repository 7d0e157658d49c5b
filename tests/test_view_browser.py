"""The live view in a real browser: Debian's headless Chromium, driven by playwright.

One `pickplace demo --view` at real time; the page is checked from screenshots (kept in the
test's temporary folder): the arm is drawn, the view changes while the arm moves, the
slider taken back shows the earlier pose, the state label names a task state, and the
Cancel button cancels the task as Ctrl-C does.

Chromium is Debian's package (`.ci/run` installs it); playwright only drives it, through
its executable path (playwright's own browser download cannot work offline). Without it
the test fails under CI (CI=true) and is skipped, saying why, elsewhere.
"""

from __future__ import annotations

import io
import json
import os
import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from nodes_helpers import free_port

pytestmark = [pytest.mark.browser, pytest.mark.slow]

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-default-apps",
    "--disable-sync",
    "--no-first-run",
    "--use-angle=swiftshader",  # WebGL in software
    "--enable-unsafe-swiftshader",
]
VIEWPORT = {"width": 1200, "height": 800}
SCENE = (slice(170, 780), slice(40, 840))  # rows, columns of the 3D scene (left of the panel)
BLOCK = 8  # [px] squares compared
THRESHOLD = 12.0  # [0-255] mean colour change of a square that counts
WAIT = 60.0  # [s] wall, for the page to show a change
# [ms] for each of playwright's actions and screenshots (30 s by default): under load, the
# software WebGL can take that long to draw the frame a screenshot waits for
PAGE_TIMEOUT = 120_000
STATE = re.compile(r"state: (SELECT|PICK|PLACE|PLACED|SETDOWN|REST|FINISHED)\b")
TIME = re.compile(r"t = ([0-9.]+) s")


def _browser_or_reason() -> str:
    if not Path(CHROMIUM).exists():
        return f"no Chromium at {CHROMIUM} (apt-get install chromium)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install playwright; the test extra has it)"
    return ""


@pytest.fixture(scope="module")
def chromium_ready() -> None:
    why = _browser_or_reason()
    if why and os.environ.get("CI") == "true":
        pytest.fail(f"the browser test cannot run under CI: {why}")
    if why:
        pytest.skip(why)


class Demo:
    """`pickplace demo --view` in a subprocess, its stdout read by a thread."""

    def __init__(self, out: Path, port: int) -> None:
        self.out = out
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "pickplace",
                "demo",
                "--view",
                "--view-port",
                str(port),
                "--view-for",
                "3",
                # a quarter of real time: the pyramid's 6 bricks take about 160 s, which the
                # checks need on a loaded machine (Chromium draws the scene in software, and
                # a screenshot can take seconds); they cancel the task when done
                "--speed",
                "0.25",
                "--pattern",
                "pyramid",
                "--no-figures",
                "--out",
                str(out),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line)

    def wait_for(self, pattern: str, timeout: float) -> re.Match[str]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    break
                continue
            self.seen.append(line)
            if match := re.search(pattern, line):
                return match
        raise AssertionError(f"no {pattern!r} from the demo; it said:\n{''.join(self.seen)}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)


def _until(condition: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def _blocks(image: np.ndarray) -> np.ndarray:
    """The scene's mean colour in BLOCK x BLOCK squares."""
    a = image[SCENE].astype(np.float64)
    h, w = (a.shape[0] // BLOCK) * BLOCK, (a.shape[1] // BLOCK) * BLOCK
    return a[:h, :w].reshape(h // BLOCK, BLOCK, w // BLOCK, BLOCK, 3).mean(axis=(1, 3))


def _difference(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of the scene's squares whose mean colour differs by more than THRESHOLD in a
    channel. Squares, not pixels: the software renderer moves edges by a pixel between two
    frames of the same scene."""
    return float(np.mean(np.abs(_blocks(a) - _blocks(b)).max(axis=2) > THRESHOLD))


def test_live_view_in_chromium(chromium_ready: None, tmp_path: Path) -> None:
    from PIL import Image
    from playwright.sync_api import sync_playwright

    port = free_port()
    with sync_playwright() as pw:
        # the browser starts before the demo: its start-up is not on the task's clock
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        demo = Demo(tmp_path / "out", port)
        try:
            url = demo.wait_for(r"live view at (http://127\.0\.0\.1:\d+)", 60).group(1)
            assert url == f"http://127.0.0.1:{port}"
            page = browser.new_page(viewport=VIEWPORT)
            page.set_default_timeout(PAGE_TIMEOUT)
            page.goto(url)
            page.wait_for_selector("canvas", timeout=60_000)

            def text() -> str:
                return page.inner_text("body")

            def shown_t() -> float:
                match = TIME.search(text())
                assert match is not None, text()
                return float(match.group(1))

            def shot(name: str) -> np.ndarray:
                data = page.screenshot(path=str(tmp_path / f"{name}.png"))
                return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))

            def still(name: str) -> np.ndarray:
                """A screenshot of a view at rest, once two in a row agree: the browser has
                drawn the last change it was sent, however slow its software WebGL is."""
                last = shot(name)
                deadline = time.monotonic() + WAIT
                while True:
                    page.wait_for_timeout(200)
                    image = shot(name)
                    if _difference(last, image) < 0.001:
                        return image
                    assert time.monotonic() < deadline, f"the view never came to rest: {name}"
                    last = image

            _until(lambda: STATE.search(text()) is not None, 60, "a task state on the page")
            # the view changes while the arm moves (following live)
            first = shot("live-1")
            _until(lambda: _difference(first, shot("live-2")) > 0.001, WAIT, "the scene moving")

            # pause: the page holds one moment; the arm drawn against the scene without it
            page.get_by_label("Follow live").click()
            _until(lambda: "replaying" in text(), WAIT, "the view paused")
            held = still("paused")
            t_held = shown_t()
            page.get_by_label("Show arm").click()
            _until(
                lambda: _difference(held, shot("paused-no-arm")) > 0.002,
                WAIT,
                "the arm gone from the scene",
            )
            page.get_by_label("Show arm").click()
            # the same moment drawn again: at most 0.1 % of the squares differ (a square or two
            # where the re-shown arm's edges land), against > 0.2 % for the arm itself
            _until(
                lambda: _difference(held, shot("paused-again")) < 0.001,
                WAIT,
                "the paused view drawn again as it was",
            )

            # follow again, let the arm move on 3 s, then take the slider back to t_held
            page.get_by_label("Follow live").click()
            _until(lambda: "(live)" in text() and shown_t() > t_held + 3.0, 2 * WAIT, "3 s on")
            later = shot("later")
            page.get_by_label("Follow live").click()  # pause, then take the slider back
            _until(lambda: "replaying" in text(), WAIT, "the view paused")
            number = page.locator("input.mantine-NumberInput-input").first  # the slider's box
            number.fill(f"{t_held:.2f}")
            number.press("Enter")
            _until(lambda: f"t = {t_held:.2f} s" in text(), WAIT, f"the page at {t_held:.2f} s")
            back = still("slider-back")
            assert _difference(back, held) < 0.25 * _difference(later, held), (
                "the slider back does not show the earlier pose"
            )
            assert STATE.search(text()) is not None

            # Cancel cancels the task as Ctrl-C does: a held brick is set down, the arm rests
            cancel = page.get_by_role("button", name="Cancel task")
            assert cancel.is_enabled(), "the task ended before the checks reached Cancel"
            cancel.click()
            demo.wait_for(r"-> REST", 120)
            demo.wait_for(r"the view keeps serving", 60)
            assert demo.proc.wait(30) == 1  # not every brick was placed
        finally:
            demo.close()
            browser.close()
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["canceled"] is True
    assert any(b["status"] == "skipped" for b in report["bricks"])


def test_replay_view_plays_a_recording(chromium_ready: None, tmp_path: Path) -> None:
    from PIL import Image
    from playwright.sync_api import sync_playwright

    from pickplace.run.demo import run_demo
    from pickplace.run.options import OutputOptions
    from pickplace.task.pattern import load_pattern

    record = tmp_path / "row.mcap"
    run_demo(load_pattern("row"), outputs=OutputOptions(record=record))
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "pickplace", "replay", str(record), "--out", str(tmp_path / "o"),
         "--view", "--view-port", str(port), "--view-for", "120"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 60
        line = ""
        while "replay view at" not in line and time.monotonic() < deadline:
            line = proc.stdout.readline()
            assert line or proc.poll() is None, "replay ended before serving"
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport=VIEWPORT)
            page.set_default_timeout(PAGE_TIMEOUT)
            page.goto(f"http://127.0.0.1:{port}")
            page.wait_for_selector("canvas", timeout=60_000)

            def text() -> str:
                return page.inner_text("body")

            def shot(name: str) -> np.ndarray:
                data = page.screenshot(path=str(tmp_path / f"{name}.png"))
                return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))

            _until(lambda: "(paused)" in text(), 30, "the replay, paused at its start")
            assert float(TIME.search(text()).group(1)) < 0.1  # the first recorded tick
            start = shot("replay-start")
            page.get_by_label("Play").click()
            _until(lambda: float(TIME.search(text()).group(1)) > 2.0, 30, "the replay playing")
            page.get_by_label("Play").click()  # pause
            _until(lambda: "(paused)" in text(), WAIT, "the replay paused")
            t_paused = float(TIME.search(text()).group(1))
            paused = shot("replay-paused")
            page.wait_for_timeout(1000)
            assert float(TIME.search(text()).group(1)) == t_paused  # paused stays put
            assert _difference(start, paused) > 0.002, "the arm did not move in the replay"
            assert STATE.search(text()) is not None
            browser.close()
    finally:
        proc.kill()
        proc.wait(10)


@pytest.mark.zenoh
def test_robot_view_shows_the_robots_own_ticks(chromium_ready: None, tmp_path: Path) -> None:
    from nodes_helpers import loopback_endpoint
    from PIL import Image
    from playwright.sync_api import sync_playwright

    endpoint, port = loopback_endpoint(free_port()), free_port()
    robot = subprocess.Popen(
        [sys.executable, "-m", "pickplace", "robot", "--listen", endpoint, "--speed", "1",
         "--view", "--view-port", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    demo = None
    try:
        assert robot.stdout is not None
        line = ""
        deadline = time.monotonic() + 60
        while "Ctrl-C stops" not in line and time.monotonic() < deadline:
            line = robot.stdout.readline()
            assert line or robot.poll() is None, "the robot ended at start-up"
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport=VIEWPORT)
            page.set_default_timeout(PAGE_TIMEOUT)
            page.goto(f"http://127.0.0.1:{port}")
            page.wait_for_selector("canvas", timeout=60_000)

            def shot(name: str) -> np.ndarray:
                data = page.screenshot(path=str(tmp_path / f"{name}.png"))
                return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))

            _until(lambda: "ROBOT (no task here)" in page.inner_text("body"), 60, "the robot")
            first = shot("robot-1")
            # the task starts once the page shows the robot, so the page sees it move
            demo = subprocess.Popen(
                [sys.executable, "-m", "pickplace", "demo", "--connect", endpoint, "--no-figures",
                 "--out", str(tmp_path / "out")],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )  # fmt: skip
            _until(
                lambda: _difference(first, shot("robot-2")) > 0.001,
                60,
                "the robot's arm moving on the page",
            )
            assert page.get_by_role("button", name="Cancel task").count() == 0 or not (
                page.get_by_role("button", name="Cancel task").is_visible()
            )  # no task on the robot's side to cancel
            browser.close()
    finally:
        for proc in (demo, robot):
            if proc is not None:
                proc.kill()
                proc.wait(10)
