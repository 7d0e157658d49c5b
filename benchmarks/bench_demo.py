"""Wall time of `pickplace demo --pattern row`, against the floor of any such command.

Run it with `.venv/bin/python benchmarks/bench_demo.py` (about 30-60 s). It measures:

0. The floor: `python -c "import numpy, pinocchio"` in a fresh interpreter, what every
   command of this kind pays before doing anything.
1. The whole command as a user runs it, in a fresh interpreter (start-up and imports
   included): `python -m pickplace demo --pattern row --no-figures --out DIR`. Runs of 0
   and 1 alternate, so both see the same machine load; each pair gives one ratio.
2. The same command with the four figures.
3. The task alone in this process: `run_demo` (robot, motion server and planner on the
   in-process bus, nothing written), its wall time and simulated-to-wall ratio.
4. The target: the median ratio of (1) to (0) at most 2.0, PASS or FAIL.

First the package's byte code is compiled (`compileall`), as `pip install` does for an
installed package: without it (an editable install run with PYTHONDONTWRITEBYTECODE set,
as on this machine) every start compiles pickplace's ~80 modules from source, which the
floor's packages never do. Each measurement is preceded by one untimed warm-up run (file
caches), then repeated REPEATS times. Every run writes into its own folder under one
temporary directory,
removed at the end. Nothing is random; the numbers depend on the machine and its load
(printed first).
"""

from __future__ import annotations

import compileall
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from importlib.metadata import version
from pathlib import Path

import pickplace
from pickplace import load_pattern, run_demo

PATTERN = "row"
REPEATS = 7  # timed runs of each measurement, after one warm-up run
TARGET_RATIO = 2.0  # whole command without figures / the numpy + pinocchio import
COMMAND_TIMEOUT = 60.0  # [s] wall deadline of one subprocess run
FIGURES = ("joints.png", "torques.png", "scene.png", "statechart.png")
FLOOR = [sys.executable, "-c", "import numpy, pinocchio"]


def demo_command(out: Path, figures: bool) -> list[str]:
    args = [sys.executable, "-m", "pickplace", "demo", "--pattern", PATTERN]
    return args + ([] if figures else ["--no-figures"]) + ["--out", str(out)]


def wall_of(argv: list[str]) -> float:
    """[s] wall time of one run of `argv`; raises if it fails."""
    t0 = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True, timeout=COMMAND_TIMEOUT)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} exited {done.returncode}:\n{done.stderr}")
    return wall


def demo_wall(out: Path, figures: bool) -> float:
    """[s] wall time of the whole demo command; checks what it wrote."""
    wall = wall_of(demo_command(out, figures))
    expected = ["report.json", *(FIGURES if figures else ())]
    missing = [name for name in expected if not (out / name).is_file()]
    if missing:
        raise RuntimeError(f"the demo did not write {', '.join(missing)}")
    return wall


def describe(label: str, runs: list[float]) -> str:
    shown = ", ".join(f"{r:.3f}" for r in runs)
    return f"{label}: median {statistics.median(runs):.3f} s, best {min(runs):.3f} s ({shown})"


def main() -> int:
    print(
        f"bench_demo: pattern {PATTERN!r}, python {platform.python_version()}, "
        f"numpy {version('numpy')}, pin {version('pin')}, {platform.machine()}, "
        f"{os.cpu_count()} CPUs; 1 warm-up + {REPEATS} timed runs per measurement",
        flush=True,
    )
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    package = Path(pickplace.__file__).parent
    compiled = compileall.compile_dir(package, quiet=1)
    print(f"  load average {load}; byte code of {package} compiled: {compiled}", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench_demo-") as tmp:
        root = Path(tmp)
        wall_of(FLOOR)
        demo_wall(root / "warm-up", figures=False)
        floor, command, ratios = [], [], []
        for i in range(REPEATS):  # alternate, so that both see the same load
            floor.append(wall_of(FLOOR))
            command.append(demo_wall(root / f"no-figures-{i}", figures=False))
            ratios.append(command[-1] / floor[-1])
        report = json.loads((root / "no-figures-0" / "report.json").read_text())
        demo_wall(root / "figures-warm-up", figures=True)
        figures = [demo_wall(root / f"figures-{i}", figures=True) for i in range(REPEATS)]

    pattern = load_pattern(PATTERN)
    run_demo(pattern)  # warm-up
    in_process, speed = [], []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        result = run_demo(pattern)
        in_process.append(time.perf_counter() - t0)
        speed.append(result.task_time_s / in_process[-1])

    placed = sum(b["status"] == "placed" for b in report["bricks"])
    print()
    print(f"Task: {len(report['bricks'])} bricks ({placed} placed), {report['task_time_s']:.2f} s")
    print(describe("(0) floor: python -c 'import numpy, pinocchio'", floor))
    print(describe("(1) pickplace demo --pattern row --no-figures", command))
    print(describe("(2) pickplace demo --pattern row (four figures)", figures))
    print(describe("(3) run_demo in process", in_process))
    print(f"    simulated-to-wall ratio in process: median {statistics.median(speed):.1f}")
    print(f"    ratio (1)/(0) per pair: {', '.join(f'{r:.2f}' for r in ratios)}")
    median = statistics.median(ratios)
    verdict = "PASS" if median <= TARGET_RATIO else "FAIL"
    print()
    print(
        f"Target: the whole --no-figures command at most {TARGET_RATIO:g}x the numpy + "
        f"pinocchio import: {verdict} (median ratio {median:.2f})"
    )
    return 0 if verdict == "PASS" else 1


if __name__ == "__main__":
    sys.exit(main())
