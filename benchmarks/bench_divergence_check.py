"""What the plant's per-tick divergence check costs, against the tick it guards.

Run it with `.venv/bin/python benchmarks/bench_divergence_check.py` (a few seconds). It
measures:

1. The check itself, the exact expression `Plant.step` evaluates once per tick
   (`qd @ qd <= DIVERGED_SPEED**2 and math.isfinite(q @ q)`), on the state arrays of a real
   run: best of REPEATS timeit runs of 100 000 evaluations, in microseconds.
2. One closed-loop tick of the seed's controller and plant (`ClosedLoop.tick`, 1000 ticks
   through a six-joint step), best of REPEATS runs, in microseconds.
3. PASS or FAIL: the check costs at most 2 us a tick (a microsecond or two, a small share
   of a tick of tens of microseconds), and its share of the tick is printed.

No randomness. Timings depend on the machine and its load: compare runs on one machine at
rest.
"""

from __future__ import annotations

import math
import time
import timeit

import numpy as np

from pickplace.model.loader import load_description
from pickplace.sim.closed_loop import ClosedLoop
from pickplace.sim.plant import DIVERGED_SPEED

REPEATS = 5
TICKS = 1000
BUDGET_US = 2.0  # [us] per tick
QA = np.array([-1.0, 0.8, -1.6, -1.0, -0.8, -1.0])  # [rad] start of the six-joint step
QB = np.array([1.0, 1.3, -0.9, 1.0, 0.8, 1.0])  # [rad] its target


def tick_us() -> float:
    """Best time of one closed-loop tick [us] over REPEATS runs of TICKS ticks."""
    description = load_description()
    best = math.inf
    for _ in range(REPEATS):
        loop = ClosedLoop(description, QA)
        loop.set_target(QB)
        t0 = time.perf_counter()
        for _ in range(TICKS):
            loop.tick()
        best = min(best, (time.perf_counter() - t0) / TICKS)
    return best * 1e6


def check_us() -> float:
    """Best time of the check expression [us] on a mid-run state."""
    loop = ClosedLoop(load_description(), QA)
    loop.set_target(QB)
    for _ in range(25):  # mid-motion: non-zero speeds
        loop.tick()
    namespace = {
        "q": loop.plant.q,
        "qd": loop.plant.qd,
        "bound": DIVERGED_SPEED**2,
        "isfinite": math.isfinite,
    }
    number = 100_000
    runs = timeit.repeat(
        "qd @ qd <= bound and isfinite(q @ q)", globals=namespace, number=number, repeat=REPEATS
    )
    return min(runs) / number * 1e6


def main() -> int:
    check = check_us()
    tick = tick_us()
    ok = check <= BUDGET_US
    print(f"divergence check: {check:.2f} us per tick (best of {REPEATS} x 100000)")
    print(f"closed-loop tick: {tick:.1f} us (best of {REPEATS} x {TICKS} ticks, check included)")
    print(f"check / tick: {check / tick * 100:.1f} %")
    print(f"target: check <= {BUDGET_US:g} us per tick: {'PASS' if ok else 'FAIL'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
