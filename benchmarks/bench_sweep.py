"""Throughput of `pickplace sweep` on randomised `row` tasks.

Run it with `.venv/bin/python benchmarks/bench_sweep.py [--runs N]` (1000 runs: about a
minute on 2 cores). Every task draws mass_scale 0.8-1.2, unknown_payload 0-0.5 kg,
brick_jitter 0-1 cm and brick_yaw_jitter 0-0.2 rad and runs the robust controller (so it
succeeds in about 25 s simulated, as a real study's runs mostly do). It measures:

1. The single-run path: SINGLE_RUNS of those tasks one after another in this process
   (`run_chunk`, the direct bus-free port), tasks per second.
2. The full demo stack for comparison: DEMO_RUNS tasks through `run_demo` in process
   (robot, motion server and planner on the local bus).
3. The sweep engine as `pickplace sweep` runs it: `--runs N` tasks on the local process
   pool with one worker per CPU (start-up of the workers included), tasks per second and
   the ratio to the single-run path measured in step 1.
4. Pinocchio's batched forward dynamics against one call at a time (what a lockstep
   batched plant would pay per configuration), for the record of why the sweep does not
   use it (see docs/performance.md, "Sweeps").
5. The target: N = 1000 tasks in at most 15 s wall, PASS or FAIL.
"""

from __future__ import annotations

import argparse
import os
import time
import tomllib

import numpy as np
import pinocchio as pin

from pickplace.model.arm import Arm
from pickplace.model.controller_kind import ControllerKind
from pickplace.model.loader import load_arm
from pickplace.run.demo import run_demo
from pickplace.run.options import RobotOptions
from pickplace.sim.plant import PlantOptions
from pickplace.sweep.backends import ProcessPool
from pickplace.sweep.runs import SweepConfig, parse_vary, run_chunk, run_sweep
from pickplace.task.pattern import load_pattern, resolve_pattern

SINGLE_RUNS = 40
DEMO_RUNS = 8
TARGET_RUNS = 1000
TARGET_WALL = 15.0  # [s]
VARY = (
    "mass_scale=0.8:1.2",
    "unknown_payload=0:0.5",
    "brick_jitter=0:0.01",
    "brick_yaw_jitter=0:0.2",
)
BATCH = 1000  # configurations per batched dynamics call
PER_RUN_MODELS = 16  # runs (and threads) in the one-model-per-run measurement


def _config(runs: int) -> SweepConfig:
    arm = load_arm()
    path = resolve_pattern("row")
    return SweepConfig(
        description=arm.description,
        pattern_raw=tomllib.loads(path.read_text(encoding="utf-8")),
        pattern_source=str(path),
        runs=runs,
        ranges=tuple(parse_vary(v) for v in VARY),
        controller=ControllerKind.ROBUST,
        seed=1,
    )


def _single(config: SweepConfig) -> float:
    run_chunk(config, (0,))  # warm-up
    t0 = time.perf_counter()
    run_chunk(config, tuple(range(SINGLE_RUNS)))
    return SINGLE_RUNS / (time.perf_counter() - t0)


def _demo() -> float:
    arm = load_arm()
    pattern = load_pattern("row", arm)
    robot = RobotOptions(
        arm.description,
        plant_options=PlantOptions(mass_scale=1.1, unknown_payload=0.2),
        controller=ControllerKind.ROBUST,
    )
    run_demo(pattern, robot=robot)
    t0 = time.perf_counter()
    for _ in range(DEMO_RUNS):
        run_demo(pattern, robot=robot)
    return DEMO_RUNS / (time.perf_counter() - t0)


def _pool(config: SweepConfig, jobs: int) -> float:
    size = max(1, min(50, -(-config.runs // (4 * jobs))))
    t0 = time.perf_counter()
    rows = run_sweep(config, ProcessPool(jobs), size)
    wall = time.perf_counter() - t0
    assert len(rows) == config.runs
    return wall


def _dynamics() -> tuple[float, float, float, float]:
    """[us] per configuration: abaInParallel on one shared model with 1 and 2 threads; with
    one model per run (threads = runs, the only way its models[thread_id] gives each column
    its own masses); one pin.aba call from Python."""
    description = load_arm().description
    arm = Arm(description)
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 1, (6, BATCH))
    v = rng.uniform(-1, 1, (6, BATCH))
    tau = rng.uniform(-10, 10, (6, BATCH))
    pool = pin.ModelPool(arm.model, 2)
    per = []
    for threads in (1, 2):
        pin.abaInParallel(threads, pool, q, v, tau)
        t0 = time.perf_counter()
        for _ in range(20):
            pin.abaInParallel(threads, pool, q, v, tau)
        per.append((time.perf_counter() - t0) / (20 * BATCH) * 1e6)
    runs = PER_RUN_MODELS
    own = pin.ModelPool(arm.model, runs)
    for i in range(runs):
        scaled = Arm(description.scaled(0.8 + 0.4 * i / runs)).model
        for j in range(1, scaled.njoints):
            own.getModel(i).inertias[j] = scaled.inertias[j]
    pin.abaInParallel(runs, own, q[:, :runs], v[:, :runs], tau[:, :runs])
    t0 = time.perf_counter()
    for _ in range(50):
        pin.abaInParallel(runs, own, q[:, :runs], v[:, :runs], tau[:, :runs])
    own_models = (time.perf_counter() - t0) / (50 * runs) * 1e6
    model, data = arm.model, arm.data
    t0 = time.perf_counter()
    for i in range(BATCH):
        pin.aba(model, data, q[:, i], v[:, i], tau[:, i])
    single = (time.perf_counter() - t0) / BATCH * 1e6
    return per[0], per[1], own_models, single


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=TARGET_RUNS)
    args = parser.parse_args()
    jobs = os.cpu_count() or 1
    print(f"{jobs} CPUs, load average {os.getloadavg()[0]:.2f}")

    single = _single(_config(SINGLE_RUNS))
    print(f"single-run path (direct port, one process): {single:.1f} tasks/s")
    demo = _demo()
    print(
        f"full demo stack in process (local bus): {demo:.1f} tasks/s "
        f"(direct port {single / demo:.1f}x faster)"
    )
    wall = _pool(_config(args.runs), jobs)
    rate = args.runs / wall
    print(
        f"sweep engine, {args.runs} tasks on {jobs} worker processes: {wall:.1f} s wall, "
        f"{rate:.1f} tasks/s, {rate / single:.2f}x the single-run path"
    )
    one, two, own, alone = _dynamics()
    print(
        f"forward dynamics per configuration: abaInParallel on one shared model {one:.2f} us "
        f"(1 thread), {two:.2f} us (2 threads); with one model per run ({PER_RUN_MODELS} runs, "
        f"{PER_RUN_MODELS} threads) {own:.2f} us; one pin.aba call from Python {alone:.2f} us"
    )
    projected = TARGET_RUNS / rate
    verdict = "PASS" if projected <= TARGET_WALL else "FAIL"
    print(
        f"target: {TARGET_RUNS} tasks in <= {TARGET_WALL:g} s wall: "
        f"{projected:.1f} s at this rate: {verdict}"
    )


if __name__ == "__main__":
    main()
