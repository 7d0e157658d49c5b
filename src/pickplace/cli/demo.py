"""`pickplace check` and `pickplace demo`: validate a pattern, or run it through the task."""

from __future__ import annotations

import argparse

from pickplace.cli.options import (
    add_bus_options,
    add_controller_option,
    add_reference_option,
    add_robot_option,
    controller_of,
    load_arm,
    networked,
    open_zenoh,
    positive,
)
from pickplace.errors import ConfigError, ExitCode
from pickplace.model.reference_kind import ReferenceKind


def cmd_check(args: argparse.Namespace) -> int:
    """Validate a pattern for the arm without moving anything."""
    from pickplace.task.pattern import load_pattern

    arm = load_arm(args.robot)
    pattern = load_pattern(args.pattern, arm)
    print(
        f"pattern {pattern.name!r} ({pattern.source}) is valid: {len(pattern.bricks)} bricks, "
        f"travel height {pattern.travel_height:.3f} m"
    )
    for brick in pattern.bricks:
        after = f" after {', '.join(brick.depends_on)}" if brick.depends_on else ""
        print(f"  {brick.name:<14} from {brick.start[:3]} to {brick.goal[:3]}{after}")
    return ExitCode.OK


def cmd_demo(args: argparse.Namespace) -> int:
    """Run a pattern through the task; write report.json and the figures."""
    import sys

    from pickplace.app.demo import FIGURES, DemoOptions, run_demo
    from pickplace.app.output import prepare_dir
    from pickplace.task.pattern import load_pattern

    arm = load_arm(args.robot)
    pattern = load_pattern(args.pattern, arm)
    if networked(args) and args.speed is not None:
        raise ConfigError(
            "--speed applies in process; a remote robot runs at the speed "
            "`pickplace robot --speed N` was started with"
        )
    if networked(args) and args.controller is not None:
        raise ConfigError(
            "--controller applies in process; a remote robot runs the controller "
            "`pickplace robot --controller` was started with"
        )
    if args.retries < 0:
        raise ConfigError(f"--retries must be >= 0, got {args.retries}")
    options = DemoOptions(
        robot=arm.description,
        reference=ReferenceKind(args.reference),
        max_retries=args.retries,
        robot_name=args.name,
        speed=args.speed,
        out=prepare_dir(args.out),  # before the run: a bad folder is refused at once
        figures=not args.no_figures,
        handle_sigint=True,
        progress=lambda line: print(line, flush=True),
        controller=controller_of(args),
    )
    factory = (lambda: open_zenoh(args)) if networked(args) else None
    report = run_demo(pattern, options, factory)
    for v in report.violations[:5]:
        print(
            f"  clearance violation at t = {v.t:.2f} s: {v.what} by {v.depth * 1000:.1f} mm",
            file=sys.stderr,
        )
    print(report.summary())
    written = ["report.json"] + ([] if args.no_figures else list(FIGURES))
    assert options.out is not None
    print(f"wrote {', '.join(str(options.out / w) for w in written)}")
    return report.exit_code


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand(s) of this module."""
    check = sub.add_parser("check", help="validate a pattern (no motion)")
    add_robot_option(check)
    check.add_argument("pattern", help="a shipped pattern (row, tower, pyramid) or a TOML file")
    check.set_defaults(run=cmd_check)
    demo = sub.add_parser("demo", help="pick and place a pattern; write report.json and figures")
    add_robot_option(demo)
    add_bus_options(demo)
    demo.add_argument(
        "--pattern",
        default="row",
        help="a shipped pattern (row, tower, pyramid) or a TOML file (default: row)",
    )
    demo.add_argument("--out", default="out", metavar="DIR", help="output folder (default: out)")
    add_reference_option(demo)
    demo.add_argument(
        "--retries",
        type=int,
        default=2,
        metavar="N",
        help="retries of a failed PICK or PLACE before the brick fails (default: 2)",
    )
    demo.add_argument("--no-figures", action="store_true", help="write report.json only")
    demo.add_argument(
        "--speed",
        type=positive,
        default=None,
        metavar="N",
        help="in process, simulate at most N times real time (default: as fast as possible)",
    )
    add_controller_option(demo)
    demo.set_defaults(run=cmd_demo)
