"""Does the live view slow the simulation? `pickplace demo --speed 1`, with and without it.

Run it with `.venv/bin/python benchmarks/bench_view.py` (about 1 minute; needs the test
extra and Debian's chromium). It runs `pickplace demo --pattern row --speed 1 --no-figures`
twice in a fresh interpreter: once plain, once with `--view --view-for 0` and a headless
Chromium (driven by playwright) showing the page for the whole task, so that the view
really renders and streams. Each report's `task_time_s / wall_time_s` is the ratio of
simulated to wall time of the task (1.0 is real time; the robot is paced to it). Target:
with the view, at least 0.98. PASS or FAIL.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import free_port

TARGET = 0.98
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--disable-gpu",
                 "--disable-background-networking", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader"]  # fmt: skip
TIMEOUT = 120.0  # [s] wall per run


def demo(out: Path, *extra: str) -> subprocess.Popen[str]:
    argv = [sys.executable, "-m", "pickplace", "demo", "--pattern", "row", "--speed", "1"]
    argv += ["--no-figures", "--out", str(out), *extra]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def ratio(out: Path) -> tuple[float, float, float]:
    report = json.loads((out / "report.json").read_text())
    return (
        report["task_time_s"],
        report["wall_time_s"],
        report["task_time_s"] / report["wall_time_s"],
    )


def with_view(out: Path) -> tuple[float, float, float]:
    from playwright.sync_api import sync_playwright

    port = free_port()
    proc = demo(out, "--view", "--view-port", str(port), "--view-for", "0")
    assert proc.stdout is not None
    try:
        url = ""
        deadline = time.monotonic() + TIMEOUT
        while not url and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                raise RuntimeError("the demo ended before serving the view")
            if line.startswith("live view at "):
                url = line.split()[-1]
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1200, "height": 800})
            page.goto(url)
            page.wait_for_selector("canvas", timeout=60_000)
            frames = 0
            while proc.poll() is None and time.monotonic() < deadline:
                page.screenshot()  # keep the page rendering, as a person watching would
                frames += 1
            browser.close()
        proc.wait(TIMEOUT)
        print(f"  (the browser took {frames} screenshots while the task ran)")
    finally:
        if proc.poll() is None:
            proc.kill()
    return ratio(out)


def main() -> int:
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"bench_view: {os.cpu_count()} CPUs, load average {load}", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench_view-") as tmp:
        root = Path(tmp)
        plain = demo(root / "plain")
        plain.communicate(timeout=TIMEOUT)
        sim_p, wall_p, r_plain = ratio(root / "plain")
        sim_v, wall_v, r_view = with_view(root / "view")
    print(f"  plain:  {sim_p:.2f} s simulated in {wall_p:.2f} s wall: ratio {r_plain:.4f}")
    print(f"  --view: {sim_v:.2f} s simulated in {wall_v:.2f} s wall: ratio {r_view:.4f}")
    verdict = "PASS" if r_view >= TARGET else "FAIL"
    print(f"  simulated / wall with the view: {r_view:.4f} (target >= {TARGET}): {verdict}")
    return 0 if verdict == "PASS" else 1


if __name__ == "__main__":
    sys.exit(main())
