"""`pickplace robot`: the robot node and its motion server on Zenoh."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import TYPE_CHECKING

from pickplace.cli import bounds
from pickplace.cli.options import (
    add_bus_options,
    add_controller_option,
    add_record_option,
    add_robot_option,
    add_view_options,
    controller_of,
    load_arm,
    networked,
    open_zenoh,
)
from pickplace.errors import ConfigError, ExitCode

if TYPE_CHECKING:
    from pickplace.comm.messages import JointState


def cmd_robot(args: argparse.Namespace) -> int:
    """Run the robot node and the motion server on Zenoh until Ctrl-C or SIGTERM."""
    import signal
    import threading
    from contextlib import ExitStack
    from pathlib import Path

    from pickplace.comm.bus import Keys
    from pickplace.nodes.system import run_paced, start_robot_side

    arm = load_arm(args.robot)
    keys = Keys(args.name)
    if not networked(args):
        raise ConfigError("pickplace robot needs --listen, --connect or --zenoh-config")
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):  # Ctrl-C too, even if started in background
        signal.signal(signum, lambda *_: stop.set())
    with ExitStack() as stack:
        on_tick: Callable[[JointState], None] | None = None
        if args.record is not None:
            from pickplace.app.mcap_recording import McapRecording, RobotRecorder

            # entered first, left last: the file is finished after the robot stops
            recording = stack.enter_context(McapRecording(Path(args.record), arm.description))
        bus = stack.enter_context(open_zenoh(args))
        side = start_robot_side(bus, keys, arm.description, controller=controller_of(args))
        sinks: list[Callable[[JointState], None]] = []
        if args.record is not None:
            sinks.append(RobotRecorder(recording, lambda: side.robot.world.snapshot()).tick)
        if args.view:
            from pickplace.app.view import LiveView, ViewOptions

            view = LiveView(arm.description, ViewOptions(args.view_host, args.view_port))
            stack.callback(view.close)
            sinks.append(lambda state: view.robot_tick(state, side.robot.world.snapshot()))
            print(f"live view at {view.url}", flush=True)
        if sinks:

            def on_tick(state: JointState) -> None:
                for sink in sinks:
                    sink(state)

        where = ", ".join(args.listen + args.connect) or args.zenoh_config
        print(
            f"robot {keys.robot!r} on {where} at {args.speed:g}x real time; Ctrl-C stops",
            flush=True,
        )
        try:
            run_paced(side.robot, args.speed, stop, on_tick)
        finally:
            side.close()
    print("robot stopped" + (f"; recorded {args.record}" if args.record else ""), flush=True)
    return ExitCode.OK


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand(s) of this module."""
    robot = sub.add_parser("robot", help="run the robot and motion server as a Zenoh node")
    add_robot_option(robot)
    add_bus_options(robot)
    robot.add_argument(
        "--speed",
        type=bounds.number(bounds.SPEED),
        default=1.0,
        metavar="N",
        help=f"simulate at N times real time, {bounds.SPEED.text()} (default: 1)",
    )
    add_controller_option(robot)
    add_record_option(robot)
    add_view_options(robot)
    robot.set_defaults(run=cmd_robot)
