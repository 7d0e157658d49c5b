"""`pickplace sweep`: a Monte Carlo study of the task under model error and perturbed bricks.

Each run draws its parameters from its own random stream, seeded by (seed, run index) alone,
so a run's numbers do not depend on how the runs are split across processes or machines:
the same `--seed` gives the same `runs.csv`, byte for byte, for any `--jobs` and backend.
A run is the real TaskRunner and motion logic on a direct, bus-free port (`task.direct_port`).

Outputs: `runs.csv` (one row a run), `summary.json` (success rates with 95 % Wilson
intervals, percentiles, sensitivity of success to each varied parameter), `sweep.png`.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pickplace.errors import ConfigError
from pickplace.model.arm import Arm
from pickplace.model.controller_kind import ControllerKind
from pickplace.model.description import N_JOINTS, RobotDescription
from pickplace.model.reference_kind import ReferenceKind
from pickplace.run.direct_run import DirectRun, RunSpec
from pickplace.sim.plant import PlantOptions
from pickplace.sweep.variation import BOUNDS, NOMINAL, Variation
from pickplace.task.pattern import Pattern, PatternError, parse_pattern

SUMMARY_SCHEMA_VERSION = 1
JITTER_ATTEMPTS = 100  # redraws of a run's brick jitter before the sweep gives up on it
WILSON_Z = 1.959963984540054  # two-sided 95 % normal quantile
PERCENTILES = (5, 50, 95, 99)
SENSITIVITY_BINS = 5


@dataclass(frozen=True)
class VaryRange:
    """One `--vary NAME=LO:HI`: each run draws the parameter uniformly in [low, high]."""

    variation: Variation
    low: float
    high: float


def parse_vary(text: str) -> VaryRange:
    """`NAME=LO:HI` as a VaryRange; ConfigError (one line) for anything else."""
    names = ", ".join(v.value for v in Variation)
    name, sep, bounds = text.partition("=")
    if not sep:
        raise ConfigError(f"--vary {text!r}: expected NAME=LO:HI")
    try:
        variation = Variation(name.strip())
    except ValueError:
        raise ConfigError(f"--vary {text!r}: unknown parameter {name!r} (one of {names})") from None
    low_text, sep, high_text = bounds.partition(":")
    if not sep:
        raise ConfigError(f"--vary {text!r}: expected NAME=LO:HI")
    try:
        low, high = float(low_text), float(high_text)
    except ValueError:
        raise ConfigError(f"--vary {text!r}: LO and HI must be numbers") from None
    if not (math.isfinite(low) and math.isfinite(high)):
        raise ConfigError(f"--vary {text!r}: LO and HI must be finite (no NaN or inf)")
    if low > high:
        raise ConfigError(f"--vary {text!r}: LO {low:g} is above HI {high:g}")
    least, most = BOUNDS[variation]
    if not least <= low <= high <= most:
        raise ConfigError(f"--vary {text!r}: {variation.value} must lie in [{least:g}, {most:g}]")
    if variation is Variation.MASS_SCALE and low <= 0:
        raise ConfigError(f"--vary {text!r}: mass_scale must be > 0")
    return VaryRange(variation, low, high)


@dataclass(frozen=True)
class SweepConfig:
    """Everything a run needs; small and picklable, so workers rebuild the rest."""

    description: RobotDescription
    pattern_raw: dict[str, Any]  # the pattern as parsed TOML (jittered copies are re-checked)
    pattern_source: str
    runs: int
    ranges: tuple[VaryRange, ...] = ()
    controller: ControllerKind = ControllerKind.SEED
    seed: int = 0
    reference: ReferenceKind = ReferenceKind.STEP
    max_retries: int = 2

    def __post_init__(self) -> None:
        if self.runs < 1:
            raise ConfigError(f"--runs must be >= 1, got {self.runs}")
        if self.seed < 0:
            raise ConfigError(f"--seed must be >= 0, got {self.seed}")
        seen = [r.variation for r in self.ranges]
        if len(set(seen)) != len(seen):
            raise ConfigError("--vary: each parameter may be given once")


@dataclass(frozen=True)
class RunParameters:
    """The drawn parameters of one run and the pattern they perturbed."""

    index: int
    values: dict[Variation, float]  # every Variation, varied or nominal
    pattern: Pattern  # the pattern with its start poses jittered (checked)


def _range_of(config: SweepConfig, variation: Variation) -> tuple[float, float]:
    for r in config.ranges:
        if r.variation is variation:
            return r.low, r.high
    nominal = NOMINAL[variation]
    return nominal, nominal


def draw_parameters(config: SweepConfig, index: int, arm: Arm) -> RunParameters:
    """Run `index`'s parameters, from its own stream (seed, index): independent of the split.

    One uniform number per Variation is drawn in enum order whether varied or not, so adding
    a `--vary` does not change the other parameters' draws. Jittered start poses are checked
    as a pattern file is (reach, overlaps, support); a refused draw is redrawn.
    """
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, index]))
    uniforms = rng.random(len(Variation))
    values = {}
    for u, variation in zip(uniforms, Variation, strict=True):
        low, high = _range_of(config, variation)
        values[variation] = float(low + u * (high - low)) if high > low else float(low)
    pattern = _jittered(config, values, rng, arm)
    return RunParameters(index, values, pattern)


def _jittered(
    config: SweepConfig, values: dict[Variation, float], rng: np.random.Generator, arm: Arm
) -> Pattern:
    shift, turn = values[Variation.BRICK_JITTER], values[Variation.BRICK_YAW_JITTER]
    raw = config.pattern_raw
    bricks = raw["brick"]
    if shift == 0.0 and turn == 0.0:
        return parse_pattern(raw, arm, config.pattern_source)
    last = ""
    for _ in range(JITTER_ATTEMPTS):
        offsets = rng.uniform(-1.0, 1.0, size=(len(bricks), 3)) * (shift, shift, turn)
        moved = []
        for brick, (dx, dy, dyaw) in zip(bricks, offsets, strict=True):
            x, y, z, yaw = brick["from"]
            moved.append({**brick, "from": [x + dx, y + dy, z, yaw + dyaw]})
        try:
            return parse_pattern({**raw, "brick": moved}, arm, config.pattern_source)
        except PatternError as exc:
            last = str(exc)
    raise ConfigError(
        f"brick jitter {shift:g} m / {turn:g} rad: no valid start poses in "
        f"{JITTER_ATTEMPTS} draws (last refusal: {last})"
    )


def run_spec(config: SweepConfig, params: RunParameters) -> RunSpec:
    """The direct run of one set of parameters."""
    v = params.values
    options = PlantOptions(
        viscous_friction=(v[Variation.VISCOUS_FRICTION],) * N_JOINTS,
        coulomb_friction=(v[Variation.COULOMB_FRICTION],) * N_JOINTS,
        motor_time_constant=v[Variation.MOTOR_LAG],
        mass_scale=v[Variation.MASS_SCALE],
        unknown_payload=v[Variation.UNKNOWN_PAYLOAD],
    )
    return RunSpec(
        params.pattern,
        config.description,
        options,
        config.controller,
        config.reference,
        config.max_retries,
    )


# -- one row a run -------------------------------------------------------------------------


def run_row(config: SweepConfig, params: RunParameters, report: dict) -> dict[str, Any]:
    """The runs.csv row of one run (values as Python numbers, strings and None)."""
    threshold = config.description.reach_threshold
    row: dict[str, Any] = {"run": params.index}
    for variation in Variation:
        row[variation.value] = params.values[variation]
    bricks = report["bricks"]
    ok = [b["status"] == "placed" and b["placement_error_m"] < threshold for b in bricks]
    row["bricks_ok"] = sum(ok)
    row["bricks"] = len(bricks)
    row["task_ok"] = all(ok) and not (
        report["joint_limit_violations"] or report["clearance_violations"]
    )
    row["task_time_s"] = report["task_time_s"]
    row["retries"] = sum(b["attempts"] - 1 for b in bricks if b["attempts"] > 0)
    for j, peak in enumerate(report["peak_torque_nm"], start=1):
        row[f"peak_torque_j{j}_nm"] = peak
    row["saturated_ticks"] = report["saturated_ticks"]
    row["joint_limit_violations"] = report["joint_limit_violations"]
    row["clearance_violations"] = report["clearance_violations"]
    row["rest_failed"] = bool(report["rest_error"])
    for b in bricks:
        row[f"{b['name']}_status"] = b["status"]
        row[f"{b['name']}_error_m"] = b["placement_error_m"]
        row[f"{b['name']}_attempts"] = b["attempts"]
    return row


def run_chunk(config: SweepConfig, indices: Sequence[int]) -> list[dict[str, Any]]:
    """The rows of the runs `indices` (what one worker does with one chunk)."""
    arm = Arm(config.description)
    params = [draw_parameters(config, i, arm) for i in indices]
    specs = [run_spec(config, p) for p in params]
    reports = [DirectRun(spec).run().to_json() for spec in specs]
    return [run_row(config, p, r) for p, r in zip(params, reports, strict=True)]


def chunks(runs: int, size: int) -> list[tuple[int, ...]]:
    """Run indices 0..runs-1 in consecutive chunks of at most `size`."""
    return [tuple(range(start, min(start + size, runs))) for start in range(0, runs, size)]


def format_value(value: Any) -> str:
    """A CSV cell: shortest round-trip repr for floats, so equal runs give equal bytes."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def runs_csv(rows: Iterable[dict[str, Any]]) -> bytes:
    """runs.csv, rows in run order, columns in the first row's order."""
    ordered = sorted(rows, key=lambda r: r["run"])
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    if ordered:
        columns = list(ordered[0])
        writer.writerow(columns)
        for row in ordered:
            writer.writerow([format_value(row[c]) for c in columns])
    return buffer.getvalue().encode("utf-8")


# -- the summary ---------------------------------------------------------------------------


def wilson_interval(successes: int, trials: int, z: float = WILSON_Z) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion (0, 1 for no trials)."""
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    # the interval holds p; rounding can put an end an ulp past it (p = 0 or 1)
    return max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half))


def _rate(successes: int, trials: int) -> dict[str, Any]:
    low, high = wilson_interval(successes, trials)
    return {
        "successes": successes,
        "trials": trials,
        "rate": successes / trials if trials else None,
        "wilson95": [low, high],
    }


def _percentiles(values: Sequence[float]) -> dict[str, float | None]:
    out: dict[str, float | None] = {f"p{p}": None for p in PERCENTILES}
    out["max"] = None
    if values:
        array = np.array(values, dtype=np.float64)
        for p in PERCENTILES:
            out[f"p{p}"] = float(np.percentile(array, p))
        out["max"] = float(array.max())
    return out


def _ranks(values: np.ndarray) -> np.ndarray:
    """Ranks 1..n, ties given their mean rank."""
    order = np.argsort(values, kind="stable")
    ranks = np.empty(len(values))
    sorted_values = values[order]
    i = 0
    while i < len(values):
        j = i
        while j + 1 < len(values) and sorted_values[j + 1] == sorted_values[i]:
            j += 1
        ranks[order[i : j + 1]] = 0.5 * (i + j) + 1.0
        i = j + 1
    return ranks


def spearman(x: np.ndarray, y: np.ndarray) -> float | None:
    """Spearman's rank correlation; None when either side is constant."""
    rx, ry = _ranks(x), _ranks(y)
    if np.ptp(rx) == 0 or np.ptp(ry) == 0:
        return None
    return float(np.corrcoef(rx, ry)[0, 1])


def sensitivity(rows: Sequence[dict[str, Any]], r: VaryRange) -> dict[str, Any]:
    """How brick success depends on one varied parameter: Spearman's rho between the value
    and a run's fraction of bricks placed (and its task time), and the brick success rate
    in equal-width bins of the value."""
    x = np.array([row[r.variation.value] for row in rows], dtype=np.float64)
    ok = np.array([row["bricks_ok"] for row in rows], dtype=np.float64)
    total = np.array([row["bricks"] for row in rows], dtype=np.float64)
    bins = []
    edges = np.linspace(r.low, r.high, SENSITIVITY_BINS + 1)
    for k in range(SENSITIVITY_BINS):
        last = k == SENSITIVITY_BINS - 1
        inside = (x >= edges[k]) & ((x <= edges[k + 1]) if last else (x < edges[k + 1]))
        if r.high == r.low:  # a fixed value: one bin holds everything
            inside = np.full(len(x), k == 0)
        bricks = int(total[inside].sum())
        bins.append(
            {
                "low": float(edges[k]),
                "high": float(edges[k + 1]),
                "runs": int(np.count_nonzero(inside)),
                "brick_success": _rate(int(ok[inside].sum()), bricks),
            }
        )
    times = np.array([row["task_time_s"] for row in rows], dtype=np.float64)
    return {
        "low": r.low,
        "high": r.high,
        "spearman_rho": spearman(x, ok / total),
        "spearman_rho_task_time": spearman(x, times),
        "bins": bins,
    }


def summarize(config: SweepConfig, rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """summary.json's document, computed from the rows alone."""
    ordered = sorted(rows, key=lambda r: r["run"])
    bricks_ok = sum(r["bricks_ok"] for r in ordered)
    bricks = sum(r["bricks"] for r in ordered)
    errors = [v for r in ordered for k, v in r.items() if k.endswith("_error_m") and v is not None]
    sens = {r.variation.value: sensitivity(ordered, r) for r in config.ranges}
    ranking = sorted(sens, key=lambda name: -abs(sens[name]["spearman_rho"] or 0.0))
    return {
        "schema_version": SUMMARY_SCHEMA_VERSION,
        "pattern": config.pattern_raw["name"],
        "controller": config.controller.value,
        "reference": config.reference.value,
        "seed": config.seed,
        "runs": len(ordered),
        "reach_threshold_m": config.description.reach_threshold,
        "vary": {r.variation.value: [r.low, r.high] for r in config.ranges},
        "brick_success": _rate(bricks_ok, bricks),
        "task_success": _rate(sum(bool(r["task_ok"]) for r in ordered), len(ordered)),
        "runs_with_joint_limit_violations": sum(r["joint_limit_violations"] > 0 for r in ordered),
        "runs_with_clearance_violations": sum(r["clearance_violations"] > 0 for r in ordered),
        "placement_error_m": _percentiles(errors),
        "task_time_s": _percentiles([r["task_time_s"] for r in ordered]),
        "retries": _percentiles([float(r["retries"]) for r in ordered]),
        "sensitivity": sens,
        "sensitivity_ranking": ranking,
    }


# -- running -------------------------------------------------------------------------------

Progress = Callable[[int], None]  # called with the number of runs just finished


def run_sweep(
    config: SweepConfig,
    executor: Callable[[SweepConfig, list[tuple[int, ...]], Progress], list[dict[str, Any]]],
    chunk_size: int,
    progress: Progress | None = None,
) -> list[dict[str, Any]]:
    """All runs' rows, in run order, through `executor` (a backend from sweep.backends)."""
    rows = executor(config, chunks(config.runs, chunk_size), progress or (lambda n: None))
    return sorted(rows, key=lambda r: r["run"])
