"""`pickplace check` and `pickplace demo`: validate a pattern, or run it through the task."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from pickplace.cli import bounds
from pickplace.cli.options import (
    add_bus_options,
    add_controller_option,
    add_record_option,
    add_reference_option,
    add_robot_option,
    add_view_options,
    controller_of,
    networked,
    open_zenoh,
)
from pickplace.cli.security import require_operator
from pickplace.cli.text import one_line
from pickplace.errors import ConfigError, ExitCode
from pickplace.files import path_status
from pickplace.model.loader import load_arm
from pickplace.model.reference_kind import ReferenceKind

if TYPE_CHECKING:
    from pickplace.model.arm import Arm
    from pickplace.task.observer import RunObserver
    from pickplace.task.pattern import Pattern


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
    from pickplace.output import output_folder
    from pickplace.task.pattern import load_pattern

    require_operator(args, "pickplace demo")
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
    controller_of(args, arm.description)  # unsuited gains are refused before any folder
    if args.record is not None:  # checked before the out folder is made: refused, nothing is left
        from pickplace.recording.mcap_recording import check_record_path

        check_record_path(Path(args.record))
    path_status(args.out, ConfigError, "--out")  # a path that cannot be looked up, named so
    # made before the run, so a bad folder is refused at once; a run refused or stopped
    # before anything was written leaves no empty folder
    with output_folder(args.out) as out:
        return _run_with_view(args, arm, pattern, out)


def _run_with_view(args: argparse.Namespace, arm: Arm, pattern: Pattern, out: Path) -> int:
    if args.record is not None:
        from pickplace.run.outputs import FIGURES

        own = {(out / name).resolve() for name in ("report.json", *FIGURES)}
        if Path(args.record).resolve() in own:
            raise ConfigError(f"--record {args.record}: is one of the demo's own output files")
    if not args.view:
        return _run(args, arm, pattern, out)
    import contextlib
    import threading

    from pickplace.view.live import LiveView, ViewOptions

    cancel = args.signals.request.cancel_event  # its Cancel button cancels as Ctrl-C does
    view = LiveView(arm.description, ViewOptions(args.view_host, args.view_port), cancel)
    try:
        print(f"live view at {view.url}", flush=True)
        code = _run(args, arm, pattern, out, view)
        how = f"for {args.view_for:g} s" if args.view_for is not None else "until Ctrl-C"
        print(f"the view keeps serving at {view.url} {how}", flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            threading.Event().wait(args.view_for)  # None: until Ctrl-C
        return code
    finally:
        view.close()


def _run(
    args: argparse.Namespace,
    arm: Arm,
    pattern: Pattern,
    out: Path,
    view: RunObserver | None = None,
) -> int:
    import sys

    from pickplace.run.demo import run_demo
    from pickplace.run.options import OutputOptions, RobotOptions, TaskOptions
    from pickplace.run.outputs import FIGURES

    speed = args.speed
    if view is not None and speed is None and not networked(args):
        speed = 1.0  # to be watched: real time unless --speed says otherwise
    signals = args.signals  # Ctrl-C, SIGTERM and SIGHUP set its request (cli.signals)
    task = TaskOptions(
        reference=ReferenceKind(args.reference),
        max_retries=args.retries,
        reconnect=args.reconnect,
        progress=lambda line: print(one_line(line), flush=True),  # it quotes the robot
        observers=() if view is None else (view,),
        stop=signals.request,
    )
    robot = RobotOptions(
        description=arm.description,
        name=args.name,
        speed=speed,
        controller=controller_of(args, arm.description),
    )
    outputs = OutputOptions(
        out=out,
        figures=not args.no_figures,
        record=None if args.record is None else Path(args.record),
    )
    factory = (lambda: open_zenoh(args)) if networked(args) else None
    report = run_demo(pattern, task=task, robot=robot, outputs=outputs, bus_factory=factory)
    for v in report.violations[:5]:
        print(
            f"  clearance violation at t = {v.t:.2f} s: {v.what} by {v.depth * 1000:.1f} mm",
            file=sys.stderr,
        )
    print("\n".join(one_line(line) for line in report.summary().splitlines()))
    written = ["report.json"] + ([] if args.no_figures else list(FIGURES))
    files = [str(out / w) for w in written]
    recording = report.recording
    if recording is not None and recording.file:  # the file that holds it, whatever befell it
        files.append(recording.file + ("" if recording.finished else " (partial)"))
    print(f"wrote {', '.join(files)}")
    if recording is not None and recording.failed:  # a fault of the run: exit 1, said last
        print(f"pickplace: {one_line(recording.line())}", file=sys.stderr, flush=True)
    if signals.interrupted:  # canceled (or stopped) by a stop signal: ended as Ctrl-C ends
        print("pickplace: interrupted", file=sys.stderr, flush=True)
        return ExitCode.INTERRUPTED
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
        type=bounds.integer(bounds.RETRIES),
        default=2,
        metavar="N",
        help="retries of a failed PICK or PLACE before the brick fails, "
        f"{bounds.RETRIES.text()} (default: 2)",
    )
    demo.add_argument("--no-figures", action="store_true", help="write report.json only")
    demo.add_argument(
        "--reconnect",
        type=bounds.number(bounds.RECONNECT),
        default=5.0,
        metavar="S",
        help="wall seconds to wait for a robot that vanished mid-task before its bricks end "
        f"as 'robot lost', {bounds.RECONNECT.text()} (default: 5)",
    )
    demo.add_argument(
        "--speed",
        type=bounds.number(bounds.SPEED),
        default=None,
        metavar="N",
        help=f"in process, simulate at most N times real time, {bounds.SPEED.text()} "
        "(default: as fast as possible)",
    )
    add_controller_option(demo)
    add_record_option(demo)
    add_view_options(demo)
    demo.set_defaults(run=cmd_demo)
