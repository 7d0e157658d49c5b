"""Make the README's pictures with the project's own commands: `make pictures`.

- docs/images/task.gif: `pickplace demo --pattern row --out DIR` writes it; copied here.
- docs/images/live-view.png: `pickplace demo --view` on the row pattern, photographed by
  Debian's headless Chromium (driven by playwright, the test extra) while the arm places
  the third brick.
Nothing is drawn by hand; rerun after a change to the view or the animation.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
IMAGES = ROOT / "docs" / "images"
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--disable-gpu",
                 "--disable-background-networking", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader"]  # fmt: skip
MOMENT = "PLACE b3"  # what the page shows when it is photographed (15-18 s into the task)
TIMEOUT = 120.0  # [s] wall


def pickplace(*args: str, **popen: object) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "pickplace", *args], text=True, **popen)  # type: ignore[call-overload]


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def animation(tmp: Path) -> Path:
    done = pickplace("demo", "--pattern", "row", "--out", str(tmp / "demo"),
                     stdout=subprocess.DEVNULL)  # fmt: skip
    if done.wait(TIMEOUT) not in (0, 1):
        raise SystemExit("pickplace demo failed")
    target = IMAGES / "task.gif"
    shutil.copyfile(tmp / "demo" / "task.gif", target)
    return target


def live_view(tmp: Path) -> Path:
    from playwright.sync_api import sync_playwright

    port = free_port()
    proc = pickplace("demo", "--pattern", "row", "--view", "--view-port", str(port),
                     "--view-for", "1", "--speed", "1", "--no-figures", "--out",
                     str(tmp / "view"), stdout=subprocess.PIPE)  # fmt: skip
    assert proc.stdout is not None
    target = IMAGES / "live-view.png"
    try:
        url = ""
        while not url:
            line = proc.stdout.readline()
            if not line:
                raise SystemExit("pickplace demo --view ended before serving")
            if line.startswith("live view at "):
                url = line.split()[-1]
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(url)
            page.wait_for_selector("canvas", timeout=60_000)
            deadline = time.monotonic() + TIMEOUT
            while MOMENT not in page.inner_text("body"):
                if time.monotonic() > deadline:
                    raise SystemExit(f"the page never showed {MOMENT!r}")
                page.wait_for_timeout(100)
            close = page.locator(".mantine-Notification-closeButton")
            if close.count():  # the "software WebGL" notice is about this machine, not us
                close.first.click()
            page.wait_for_timeout(600)
            page.screenshot(path=str(target))
            browser.close()
    finally:
        proc.kill()
        proc.wait()
    return target


def main() -> int:
    IMAGES.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="readme-pictures-") as tmp:
        for made in (animation(Path(tmp)), live_view(Path(tmp))):
            print(f"wrote {made.relative_to(ROOT)} ({made.stat().st_size // 1024} kB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
