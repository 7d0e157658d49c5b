"""Fuzz the description loader: does every description it accepts simulate a 2 s step?

Draws descriptions from the shipped crane.toml by changing one field, one joint, or many
fields at once, each value drawn log-uniformly inside the loader's own `PHYSICAL_RANGES`
(with a bias towards both ends of every range, and gains drawn near the pole limits); loads
each with the real loader; and simulates, for each accepted one, a 2 s step (what `pickplace
step --duration 2` does) to several targets within the joint limits. Prints how many were
accepted and how many of those diverged or went non-finite, per kind of change, and writes
every accepted one (its changes and what went wrong, if anything) as JSON lines.

    .venv/bin/python tools/fuzz_descriptions.py --n 2000 --seed 1 --jobs 2 --out fuzz.jsonl
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import multiprocessing
import re
import sys
import time
import tomllib
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np

from pickplace.errors import DescriptionError, SimulationDivergedError
from pickplace.model.arm import Arm
from pickplace.model.description import (
    JOINT_SCALARS,
    PHYSICAL_RANGES,
    RobotDescription,
    default_description_path,
)
from pickplace.model.loader import description_from
from pickplace.sim.closed_loop import ClosedLoop, simulate
from pickplace.sim.reference import ReferenceKind

with default_description_path().open("rb") as _f:
    SEED_RAW: dict[str, Any] = tomllib.load(_f)

DURATION = 2.0  # [s] as `step --duration 2`: long enough for a step to settle or diverge
# alpha stays the seed's: the closed-form IK needs the crane's twists
SCALAR_JOINT_KEYS = tuple(k for k in JOINT_SCALARS if k != "alpha")


def _log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    """Log-uniform in [low, high] (both > 0); a third of the draws within 2x of an end."""
    u = rng.random()
    if u < 1 / 6:
        return float(low * 2.0 ** rng.random())
    if u < 1 / 3:
        return float(high / 2.0 ** rng.random())
    return float(math.exp(rng.uniform(math.log(low), math.log(high))))


def _draw_value(rng: np.random.Generator, key: str) -> float:
    r = PHYSICAL_RANGES[key]
    if r.low < 0:  # signed lengths: a magnitude and a sign
        return float(rng.choice([-1.0, 1.0])) * _log_uniform(rng, 1e-4, r.high)
    low = r.low if r.low > 0 else 1e-4
    value = _log_uniform(rng, low, r.high)
    if r.low == 0.0 and rng.random() < 0.2:
        return 0.0
    return value


def _draw_inertia(rng: np.random.Generator) -> list[float]:
    """Principal moments inside the range that obey the triangle inequality."""
    r = PHYSICAL_RANGES["inertia"]
    big = _log_uniform(rng, r.low * 2, r.high)
    a = big * rng.uniform(0.5, 1.0)
    b = max(big - a, r.low) * rng.uniform(1.0, 1.5)  # a + b >= big
    moments = [a, min(b, big), big]
    rng.shuffle(moments)
    return [float(m) for m in moments]


def _draw_gains(rng: np.random.Generator, rate_hz: float) -> dict[str, float]:
    """kp, kd (and sometimes ki) near the pole limits at `rate_hz`. With a = Kp dt^2 and
    b = Kd dt the PD loop is stable for 0 < a/2 < b < 2 (stability.py): draws near b = 2,
    near a/2 = b, with sqrt(a) (the natural frequency per tick) around 0.3-0.8, or anywhere."""
    dt = 1.0 / rate_hz
    edge = rng.integers(4)
    if edge == 0:  # fast derivative: a real pole near -1
        b = rng.uniform(1.5, 2.05)
        a = 2 * b * rng.uniform(0.05, 1.0)
    elif edge == 1:  # det A near 1: the complex pair near the unit circle
        b = rng.uniform(0.05, 2.0)
        a = 2 * b * rng.uniform(0.8, 1.02)
    elif edge == 2:  # natural frequency near the control rate
        a = rng.uniform(0.3, 0.8) ** 2
        b = rng.uniform(a / 2, 2.0)
    else:  # anywhere in range
        a = _log_uniform(rng, 1e-3, 1e6) * dt * dt
        b = _log_uniform(rng, 1e-3, 1e5) * dt
    ki = 0.0 if rng.random() < 0.6 else _log_uniform(rng, 1e-3, 1e3) * float(np.sqrt(a)) / dt
    return {"kp": float(min(a / dt**2, 1e6)), "kd": float(min(b / dt, 1e5)), "ki": float(ki)}


Changes = dict[str, Any]  # {"joint2.kd": value, ...}


def _draw_field(rng: np.random.Generator, changes: Changes) -> None:
    key = str(rng.choice([*SCALAR_JOINT_KEYS, "rate_hz", "payload"]))
    if key == "rate_hz":
        changes["control.rate_hz"] = _draw_value(rng, key)
    elif key == "payload":
        changes["payload.mass"] = _draw_value(rng, key)
    else:
        changes[f"joint{rng.integers(6)}.{key}"] = _draw_value(rng, key)


def _draw_one_inertia(rng: np.random.Generator, changes: Changes) -> None:
    changes[f"joint{rng.integers(6)}.inertia"] = _draw_inertia(rng)


def _draw_joint_gains(rng: np.random.Generator, changes: Changes, rate: float = 50.0) -> None:
    i = rng.integers(6)
    for key, value in _draw_gains(rng, rate).items():
        changes[f"joint{i}.{key}"] = value


def _draw_rate_gains(rng: np.random.Generator, changes: Changes) -> None:
    rate = _draw_value(rng, "rate_hz")
    changes["control.rate_hz"] = rate
    for i in range(6):
        if rng.random() < 0.5:
            for key, value in _draw_gains(rng, rate).items():
                changes[f"joint{i}.{key}"] = value


def _draw_mass_inertia(rng: np.random.Generator, changes: Changes) -> None:
    """A link's mass and inertia together (mass ratios)."""
    for i in rng.choice(6, size=rng.integers(1, 4), replace=False):
        changes[f"joint{i}.mass"] = _draw_value(rng, "mass")
        changes[f"joint{i}.inertia"] = _draw_inertia(rng)


def _draw_strong_motors(rng: np.random.Generator, changes: Changes) -> None:
    """Heavy links, with motors strong enough to move them."""
    _draw_mass_inertia(rng, changes)
    limit = PHYSICAL_RANGES["torque_limit"].high
    for i in range(6):
        changes[f"joint{i}.torque_limit"] = _log_uniform(rng, limit / 1e3, limit)
    if rng.random() < 0.5:
        _draw_joint_gains(rng, changes)


def _draw_joint(rng: np.random.Generator, changes: Changes) -> None:
    i = rng.integers(6)
    for key in SCALAR_JOINT_KEYS:
        if rng.random() < 0.5:
            changes[f"joint{i}.{key}"] = _draw_value(rng, key)
    changes[f"joint{i}.inertia"] = _draw_inertia(rng)


def _draw_many(rng: np.random.Generator, changes: Changes) -> None:
    """Many fields of many joints."""
    for _ in range(rng.integers(2, 12)):
        i = rng.integers(6)
        if rng.random() < 0.2:
            changes[f"joint{i}.inertia"] = _draw_inertia(rng)
        else:
            key = str(rng.choice(SCALAR_JOINT_KEYS))
            changes[f"joint{i}.{key}"] = _draw_value(rng, key)
    if rng.random() < 0.3:
        changes["control.rate_hz"] = _draw_value(rng, "rate_hz")
    if rng.random() < 0.3:
        changes["payload.mass"] = _draw_value(rng, "payload")


# each kind of change and how it is drawn, in the order the kind is chosen from
_DRAWS: dict[str, Callable[[np.random.Generator, Changes], None]] = {
    "field": _draw_field,
    "inertia": _draw_one_inertia,
    "gains": _draw_joint_gains,
    "joint": _draw_joint,
    "many": _draw_many,
    "mass-inertia": _draw_mass_inertia,
    "rate-gains": _draw_rate_gains,
    "strong-motors": _draw_strong_motors,
}


def draw(rng: np.random.Generator) -> tuple[str, Changes]:
    """(kind of change, changes as {"joint2.kd": value, ...})."""
    kind = str(rng.choice(list(_DRAWS)))
    changes: Changes = {}
    _DRAWS[kind](rng, changes)
    if rng.random() < 0.25:  # the robust controller runs the same loader-accepted arms
        changes["control.controller"] = "robust"
    return kind, changes


def apply(changes: dict[str, Any]) -> dict[str, Any]:
    """The seed's raw description with `changes` ({"joint2.kd": 1e6, ...}) applied."""
    raw = copy.deepcopy(SEED_RAW)
    for name, value in changes.items():
        where, key = name.split(".")
        table = raw["joint"][int(where[5:])] if where.startswith("joint") else raw[where]
        table[key] = value
    return raw


def targets(desc: RobotDescription, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """n step targets within the limits: rest + 0.5 rad, each joint's far limit, random."""
    lower = np.where(desc.limited, desc.lower, -np.pi)
    upper = np.where(desc.limited, desc.upper, np.pi)
    chosen = [np.clip(desc.rest_q + 0.5, lower, upper)]
    far = np.where(upper - desc.rest_q > desc.rest_q - lower, upper, lower)
    chosen.append(far)
    while len(chosen) < n:
        chosen.append(rng.uniform(lower, upper))
    return chosen[:n]


def step_outcome(desc: RobotDescription, target: np.ndarray) -> str | None:
    """None if a 2 s step to `target` stays finite; else what went wrong."""
    loop = ClosedLoop(desc, desc.rest_q.copy())
    try:
        log = simulate(
            loop, [target], reference=ReferenceKind.STEP, hold=math.inf, timeout=DURATION
        )
    except SimulationDivergedError as error:
        return str(error)
    for name in ("q", "qd", "tau", "ee"):
        if not np.all(np.isfinite(getattr(log, name))):
            return f"non-finite {name} in the log"
    return None


def run_one(job: tuple[int, int, int]) -> dict[str, Any]:
    """Draw description number `index` of the run seeded `seed`, load it, simulate it."""
    seed, index, n_targets = job
    rng = np.random.default_rng([seed, index])
    kind, changes = draw(rng)
    record: dict[str, Any] = {"index": index, "kind": kind, "changes": changes}
    try:
        desc = description_from(apply(changes), "fuzz.toml")
        Arm(desc)  # what every command builds next (model and IK)
    except DescriptionError as error:
        record["refused"] = str(error)
        return record
    record["refused"] = None
    failures = []
    for target in targets(desc, rng, n_targets):
        problem = step_outcome(desc, target)
        if problem is not None:
            failures.append({"target": [round(float(x), 4) for x in target], "error": problem})
    record["failures"] = failures
    return record


def _refusal_kind(message: str) -> str:
    """'joint[2].kp/kd/ki: unstable' from the loader's one line (indices dropped)."""
    parts = message.split(": ")
    field = re.sub(r"\[\d+\]", "", parts[1]) if len(parts) > 1 else "?"
    words = parts[2].split() if len(parts) > 2 else ["?"]
    return f"{field}: {words[0]}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=500, help="descriptions to draw")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--targets", type=int, default=4, help="step targets per description")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument(
        "--out", default=None, help="JSON lines of every accepted description and its failures"
    )
    args = parser.parse_args()
    jobs = [(args.seed, i, args.targets) for i in range(args.n)]
    start = time.perf_counter()
    with multiprocessing.Pool(args.jobs) as pool:
        records = pool.map(run_one, jobs, chunksize=8)
    accepted = [r for r in records if r["refused"] is None]
    diverged = [r for r in accepted if r["failures"]]
    by_kind = Counter(r["kind"] for r in accepted)
    bad_kind = Counter(r["kind"] for r in diverged)
    print(
        f"drawn {len(records)}, accepted {len(accepted)}, accepted and diverged "
        f"{len(diverged)} ({args.targets} targets each, seed {args.seed}, "
        f"{time.perf_counter() - start:.0f} s)"
    )
    for kind in sorted(by_kind):
        print(f"  {kind:<13} accepted {by_kind[kind]:>5}  diverged {bad_kind[kind]:>4}")
    refusals = Counter(_refusal_kind(r["refused"]) for r in records if r["refused"] is not None)
    print("  refusals by field:", dict(refusals.most_common(12)))
    if args.out:
        with open(args.out, "w") as f:
            for r in accepted:
                f.write(json.dumps(r) + "\n")
    return 1 if diverged else 0


if __name__ == "__main__":
    sys.exit(main())
