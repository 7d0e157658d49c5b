"""`pickplace sweep`: the Monte Carlo study's command (parser and run)."""

from __future__ import annotations

import argparse
import math
import os
import sys

from pickplace.cli import bounds
from pickplace.cli.options import (
    add_reference_option,
    add_robot_option,
    controller_of,
)
from pickplace.errors import ConfigError, ExitCode
from pickplace.files import load_toml
from pickplace.model.controller_kind import ControllerKind
from pickplace.model.loader import load_arm
from pickplace.model.reference_kind import ReferenceKind

DEFAULT_RUNS = 100
MAX_CHUNK = 50  # runs per chunk at most: a lost worker loses little, progress stays live


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register `sweep` on the CLI's subcommands."""
    from pickplace.sweep.variation import Variation

    names = ", ".join(v.value for v in Variation)
    sweep = subparsers.add_parser(
        "sweep",
        help="run N randomised tasks; write runs.csv, summary.json and sweep.png",
        description="Monte Carlo study of the task: each run draws its parameters from "
        "(--seed, run index), so results do not depend on --jobs or the backend.",
    )
    add_robot_option(sweep)
    sweep.add_argument(
        "--runs",
        type=bounds.integer(bounds.RUNS),
        default=DEFAULT_RUNS,
        metavar="N",
        help=f"number of runs, {bounds.RUNS.text()} (100)",
    )
    sweep.add_argument(
        "--pattern",
        default="row",
        help="a shipped pattern (row, tower, pyramid) or a TOML file (default: row)",
    )
    sweep.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="NAME=LO:HI",
        help=f"draw NAME uniformly in [LO, HI] per run (repeatable); NAME is one of {names}",
    )
    sweep.add_argument(
        "--controller",
        choices=[k.value for k in ControllerKind],
        default=None,
        help="joint controller of every run (default: the description's, seed)",
    )
    sweep.add_argument(
        "--seed", type=bounds.integer(bounds.SEED), default=0, metavar="S", help="random seed (0)"
    )
    sweep.add_argument(
        "--jobs",
        type=bounds.integer(bounds.JOBS),
        default=None,
        metavar="J",
        help="local worker processes (default: the number of CPUs)",
    )
    sweep.add_argument(
        "--scheduler",
        type=bounds.scheduler,
        metavar="tcp://HOST:PORT",
        help="run on an existing Dask distributed cluster (pip install 'pickplace[cluster]'); "
        "tcp:// or tls://, port 1-65535",
    )
    sweep.add_argument(
        "--chunk",
        type=bounds.integer(bounds.CHUNK),
        default=None,
        metavar="K",
        help="runs per chunk (default: auto)",
    )
    add_reference_option(sweep)
    sweep.add_argument(
        "--retries",
        type=bounds.integer(bounds.RETRIES),
        default=2,
        metavar="N",
        help="retries of a failed PICK or PLACE before the brick fails (default: 2)",
    )
    sweep.add_argument(
        "--out", default="out/sweep", metavar="DIR", help="output folder (default: out/sweep)"
    )
    sweep.set_defaults(run=cmd_sweep)


def _chunk_size(runs: int, workers: int) -> int:
    # about four chunks per worker, so an uneven split still keeps every worker busy
    return max(1, min(MAX_CHUNK, math.ceil(runs / (4 * workers))))


def cmd_sweep(args: argparse.Namespace) -> int:
    """Run the sweep and write its three files (nothing, not even the folder, on bad input,
    a failure or an interruption)."""
    from tqdm import tqdm

    from pickplace.output import output_folder, write_atomic, write_json, write_png
    from pickplace.sweep.backends import DaskCluster, ProcessPool, SweepFailedError
    from pickplace.sweep.figures import sweep_figure
    from pickplace.sweep.runs import SweepConfig, parse_vary, run_sweep, runs_csv, summarize
    from pickplace.task.pattern import PatternError, parse_pattern, resolve_pattern

    ranges = tuple(parse_vary(text) for text in args.vary)
    if args.jobs is not None and args.scheduler is not None:
        raise ConfigError("give --jobs or --scheduler, not both")
    if args.chunk is not None and args.chunk < 1:
        raise ConfigError(f"--chunk must be >= 1, got {args.chunk}")
    if args.retries < 0:
        raise ConfigError(f"--retries must be >= 0, got {args.retries}")
    arm = load_arm(args.robot)
    description = arm.description
    # read once, bounded, and checked here with a clear message; the runs parse this `raw`
    path = resolve_pattern(args.pattern)
    raw = load_toml(path, "pattern", PatternError)
    pattern = parse_pattern(raw, arm, str(path))
    controller = controller_of(args, description) or description.controller
    config = SweepConfig(
        description=description,
        pattern_raw=raw,
        pattern_source=pattern.source,
        runs=args.runs,
        ranges=ranges,
        controller=controller,
        seed=args.seed,
        reference=ReferenceKind(args.reference),
        max_retries=args.retries,
    )
    if args.scheduler is not None:
        backend: DaskCluster | ProcessPool = DaskCluster(args.scheduler)
        workers = 8  # unknown here; enough chunks for a small cluster
    else:
        jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
        backend = ProcessPool(jobs)
        workers = jobs
    size = args.chunk or _chunk_size(config.runs, workers)
    quiet = not sys.stderr.isatty()
    try:
        # Ctrl-C, SIGTERM and SIGHUP raise KeyboardInterrupt here (pickplace.cli.signals):
        # the workers stopped, nothing written, `pickplace: interrupted`, exit 130. The
        # folder is made after every check (bad input leaves none behind); a sweep that
        # fails or is stopped removes it again
        with output_folder(args.out) as out:
            with tqdm(total=config.runs, unit="run", disable=quiet, file=sys.stderr) as bar:
                rows = run_sweep(config, backend, size, bar.update)
            summary = summarize(config, rows)
            write_atomic(out / "runs.csv", runs_csv(rows))
            write_png(out / "sweep.png", sweep_figure(summary, rows))
            write_json(out / "summary.json", summary)  # last: its presence means a complete sweep
    except SweepFailedError as exc:
        print(f"pickplace: sweep failed, nothing written: {exc}", file=sys.stderr)
        return ExitCode.FAILED
    bricks, tasks = summary["brick_success"], summary["task_success"]
    print(
        f"{config.runs} runs of {raw['name']!r}, {controller.value} controller: bricks "
        f"{100 * bricks['rate']:.2f} % within {1000 * description.reach_threshold:g} mm "
        f"(95 % CI {100 * bricks['wilson95'][0]:.2f}-{100 * bricks['wilson95'][1]:.2f} %), "
        f"tasks {100 * tasks['rate']:.2f} %"
    )
    print(f"wrote {out / 'runs.csv'}, {out / 'summary.json'}, {out / 'sweep.png'}")
    return ExitCode.OK
