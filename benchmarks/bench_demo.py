"""Wall time of `pickplace demo --pattern row`, as a user runs it and in process.

Run it with `.venv/bin/python benchmarks/bench_demo.py` (about 30-60 s). It measures:

1. The whole command as a user runs it, in a fresh interpreter (start-up and imports
   included): `python -m pickplace demo --pattern row --no-figures --out DIR`.
2. The same with the four figures (no `--no-figures`).
3. The task alone in this process: `pickplace.app.demo.run_demo` with figures off and quiet
   (robot, motion server and planner on the in-process bus), its wall time and the
   simulated-to-wall ratio, `report["task_time_s"] / wall`.
4. The target: the whole command without figures under 1.5 s wall (median of the runs,
   what a user typically waits), PASS or FAIL.

Each measurement is preceded by one untimed warm-up run (byte-code and font caches, file
cache), then repeated REPEATS times; best and median are printed. Every run writes into its
own folder under one temporary directory, removed at the end. Nothing is random (goal ids
are UUIDs but play no part in the timing); the numbers depend on the machine and its load
(printed first, with whether Python may cache byte code: without it every start compiles
pickplace from source).
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path

from common import timed

from pickplace.app.demo import DemoOptions, run_demo
from pickplace.model.arm import Arm
from pickplace.task.pattern import load_pattern

PATTERN = "row"
REPEATS = 5  # timed runs of each measurement, after one warm-up run
TARGET_S = 1.5  # [s] wall, the whole command without figures
COMMAND_TIMEOUT = 60.0  # [s] wall deadline of one subprocess run
FIGURES = ("joints.png", "torques.png", "scene.png", "statechart.png")


@dataclass(frozen=True)
class Timing:
    """Wall times [s] of the timed runs (the warm-up run kept apart)."""

    warmup: float
    runs: tuple[float, ...]

    @property
    def best(self) -> float:
        return min(self.runs)

    @property
    def median(self) -> float:
        return statistics.median(self.runs)

    def line(self) -> str:
        shown = ", ".join(f"{r:.3f}" for r in self.runs)
        return (
            f"best {self.best:.3f} s, median {self.median:.3f} s "
            f"(runs: {shown}; warm-up {self.warmup:.3f} s)"
        )


def repeat(run: Callable[[int], float], count: int) -> Timing:
    """`run(i)` -> wall seconds, once untimed (i = 0) and then `count` times."""
    warmup = run(0)
    return Timing(warmup, tuple(run(i + 1) for i in range(count)))


def command(out: Path, figures: bool) -> list[str]:
    args = [sys.executable, "-m", "pickplace", "demo", "--pattern", PATTERN]
    return args + ([] if figures else ["--no-figures"]) + ["--out", str(out)]


def run_command(root: Path, label: str, figures: bool) -> Callable[[int], float]:
    """A runner of the whole command in a fresh interpreter; checks what it wrote."""

    def run(i: int) -> float:
        out = root / f"{label}-{i}"
        argv = command(out, figures)
        t0 = time.perf_counter()
        done = subprocess.run(argv, capture_output=True, text=True, timeout=COMMAND_TIMEOUT)
        wall = time.perf_counter() - t0
        if done.returncode != 0:
            raise RuntimeError(
                f"{' '.join(argv)} exited {done.returncode}:\n{done.stdout}{done.stderr}"
            )
        expected = ["report.json", *(FIGURES if figures else ())]
        missing = [name for name in expected if not (out / name).is_file()]
        if missing:
            raise RuntimeError(f"{' '.join(argv)} did not write {', '.join(missing)}")
        return wall

    return run


@dataclass(frozen=True)
class InProcess:
    """In-process runs: wall times and the simulated-to-wall ratio of each timed run."""

    timing: Timing
    ratios: tuple[float, ...]
    task_time: float  # [s] simulated, the same every run
    report_wall: tuple[float, ...]  # [s] the report's own wall_time_s (run_task only)


def run_in_process(root: Path, arm: Arm, count: int) -> InProcess:
    pattern = load_pattern(PATTERN, arm)
    reports: list[dict] = []

    def run(i: int) -> float:
        options = DemoOptions(
            pattern=pattern, arm=arm, out=root / f"in-process-{i}", figures=False, quiet=True
        )
        t0 = time.perf_counter()
        report = run_demo(options)
        wall = time.perf_counter() - t0
        if i > 0:
            reports.append({**report, "bench_wall_s": wall})
        return wall

    timing = repeat(run, count)
    task_times = {r["task_time_s"] for r in reports}
    if len(task_times) != 1:
        raise RuntimeError(f"simulated task time differs between runs: {sorted(task_times)}")
    return InProcess(
        timing,
        tuple(r["task_time_s"] / r["bench_wall_s"] for r in reports),
        task_times.pop(),
        tuple(r["wall_time_s"] for r in reports),
    )


def main() -> int:
    print(
        f"bench_demo: pattern {PATTERN!r}, python {platform.python_version()}, "
        f"numpy {version('numpy')}, pin {version('pin')}, {platform.machine()}, "
        f"{os.cpu_count()} CPUs; 1 warm-up + {REPEATS} timed runs per measurement",
        flush=True,
    )
    # both change the numbers: a busy machine, and start-up compiling pickplace from source
    cache = "off (PYTHONDONTWRITEBYTECODE set)" if sys.dont_write_bytecode else "on"
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"  load average {load}; bytecode cache {cache}", flush=True)
    arm = Arm.default()
    with tempfile.TemporaryDirectory(prefix="bench_demo-") as tmp:
        root = Path(tmp)
        no_figures = timed(
            "command, --no-figures",
            lambda: repeat(run_command(root, "no-figures", False), REPEATS),
        )
        with_figures = timed(
            "command, with figures",
            lambda: repeat(run_command(root, "figures", True), REPEATS),
        )
        local = timed("in process", lambda: run_in_process(root, arm, REPEATS))
        report = json.loads((root / f"no-figures-{REPEATS}" / "report.json").read_text())

    placed = sum(b["status"] == "placed" for b in report["bricks"])
    print()
    print(
        f"Task: {len(report['bricks'])} bricks ({placed} placed), "
        f"{report['task_time_s']:.2f} s simulated"
    )
    print()
    print("(a) whole command, --no-figures (interpreter start-up and imports included)")
    print(f"    {' '.join(command(Path('DIR'), False)[1:])}")
    print(f"    {no_figures.line()}")
    print("(b) whole command, with figures")
    print(f"    {with_figures.line()}")
    print(
        f"    figures cost {with_figures.median - no_figures.median:.3f} s "
        f"(difference of the medians)"
    )
    print("(c) in process: pickplace.app.demo.run_demo(figures=False, quiet=True)")
    print(f"    {local.timing.line()}")
    ratios = sorted(local.ratios, reverse=True)
    print(
        f"    simulated-to-wall ratio: best {ratios[0]:.1f}, "
        f"median {statistics.median(ratios):.1f} "
        f"({local.task_time:.2f} s simulated per run)"
    )
    print(
        f"    of which run_task (report wall_time_s): best {min(local.report_wall):.3f} s, "
        f"median {statistics.median(local.report_wall):.3f} s"
    )
    print(
        f"    start-up, imports, set-up and exit of the command: "
        f"{no_figures.median - local.timing.median:.3f} s (median (a) minus median (c))"
    )
    print()
    verdict = "PASS" if no_figures.median < TARGET_S else "FAIL"
    print(
        f"Target: `pickplace demo --pattern {PATTERN} --no-figures` under {TARGET_S:g} s wall "
        f"(whole command, median of {REPEATS}): {verdict} "
        f"(median {no_figures.median:.3f} s, best {no_figures.best:.3f} s)"
    )
    return 0 if verdict == "PASS" else 1


if __name__ == "__main__":
    sys.exit(main())
