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
                "--speed",
                "1",
                "--pattern",
                "pyramid",  # 6 bricks, about 40 s: time for every check before it ends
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
    demo = Demo(tmp_path / "out", port)
    try:
        url = demo.wait_for(r"live view at (http://127\.0\.0\.1:\d+)", 60).group(1)
        assert url == f"http://127.0.0.1:{port}"
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport=VIEWPORT)
            page.goto(url)
            page.wait_for_selector("canvas", timeout=60_000)

            def text() -> str:
                return page.inner_text("body")

            def shot(name: str) -> np.ndarray:
                data = page.screenshot(path=str(tmp_path / f"{name}.png"))
                return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))

            def settle() -> None:  # a few render periods and frames
                page.wait_for_timeout(700)

            _until(lambda: STATE.search(text()) is not None, 60, "a task state on the page")
            settle()
            # the view changes while the arm moves (following live)
            first = shot("live-1")
            page.wait_for_timeout(1500)
            second = shot("live-2")
            assert _difference(first, second) > 0.001, "the scene did not change"

            # pause: the page holds one moment; the arm drawn against the scene without it
            page.get_by_label("Follow live").click()
            settle()
            held = shot("paused")
            t_held = float(TIME.search(text()).group(1))
            assert "replaying" in text()
            page.get_by_label("Show arm").click()
            settle()
            no_arm = shot("paused-no-arm")
            page.get_by_label("Show arm").click()
            settle()
            assert _difference(held, no_arm) > 0.002, "no arm in the scene"
            # the same moment drawn again: at most 0.1 % of the squares differ (a square or two
            # where the re-shown arm's edges land), against > 0.2 % for the arm itself
            assert _difference(held, shot("paused-again")) < 0.001, "paused view moved"

            # follow again, let the arm move on, then take the slider back to t_held
            page.get_by_label("Follow live").click()
            page.wait_for_timeout(3000)
            later = shot("later")
            assert float(TIME.search(text()).group(1)) > t_held + 1.0
            page.get_by_label("Follow live").click()  # pause, then take the slider back
            settle()
            number = page.locator("input.mantine-NumberInput-input").first  # the slider's box
            number.fill(f"{t_held:.2f}")
            number.press("Enter")
            settle()
            back = shot("slider-back")
            assert f"t = {t_held:.2f} s" in text()
            assert _difference(back, held) < 0.25 * _difference(later, held), (
                "the slider back does not show the earlier pose"
            )
            assert STATE.search(text()) is not None

            # Cancel cancels the task as Ctrl-C does: a held brick is set down, the arm rests
            page.get_by_role("button", name="Cancel task").click()
            demo.wait_for(r"-> REST", 60)
            demo.wait_for(r"the view keeps serving", 60)
            browser.close()
        assert demo.proc.wait(30) in (0, 1)  # 1: not every brick was placed
        report = json.loads((tmp_path / "out" / "report.json").read_text())
        assert report["canceled"] is True
        assert any(b["status"] == "skipped" for b in report["bricks"])
    finally:
        demo.close()


def test_replay_view_plays_a_recording(chromium_ready: None, tmp_path: Path) -> None:
    from PIL import Image
    from playwright.sync_api import sync_playwright

    from pickplace.run.demo import OutputOptions, run_demo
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
            page.wait_for_timeout(700)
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
        demo = subprocess.Popen(
            [sys.executable, "-m", "pickplace", "demo", "--connect", endpoint, "--no-figures",
             "--out", str(tmp_path / "out")],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport=VIEWPORT)
            page.goto(f"http://127.0.0.1:{port}")
            page.wait_for_selector("canvas", timeout=60_000)

            def shot(name: str) -> np.ndarray:
                data = page.screenshot(path=str(tmp_path / f"{name}.png"))
                return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))

            _until(lambda: "ROBOT (no task here)" in page.inner_text("body"), 60, "the robot")
            page.wait_for_timeout(3000)  # the demo's first goal is under way by then
            first = shot("robot-1")
            page.wait_for_timeout(1500)
            assert _difference(first, shot("robot-2")) > 0.001, "the robot's arm did not move"
            assert page.get_by_role("button", name="Cancel task").count() == 0 or not (
                page.get_by_role("button", name="Cancel task").is_visible()
            )  # no task on the robot's side to cancel
            browser.close()
    finally:
        for proc in (demo, robot):
            if proc is not None:
                proc.kill()
                proc.wait(10)
