"""`pickplace robot`: the robot node and its motion server on Zenoh."""

from __future__ import annotations

import argparse

from pickplace.cli.options import (
    add_bus_options,
    add_robot_option,
    load_arm,
    networked,
    open_zenoh,
    positive,
)
from pickplace.cli.security import check_listen
from pickplace.errors import ConfigError, ExitCode


def cmd_robot(args: argparse.Namespace) -> int:
    """Run the robot node and the motion server on Zenoh until Ctrl-C or SIGTERM."""
    import signal
    import threading

    from pickplace.comm.bus import Keys
    from pickplace.nodes.system import run_paced, start_robot_side

    arm = load_arm(args.robot)
    keys = Keys(args.name)
    if not networked(args):
        raise ConfigError("pickplace robot needs --listen, --connect or --zenoh-config")
    check_listen(args.listen, args.tls is not None, args.insecure)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):  # Ctrl-C too, even if started in background
        signal.signal(signum, lambda *_: stop.set())
    with open_zenoh(args) as bus:
        side = start_robot_side(bus, keys, arm.description)
        where = ", ".join(args.listen + args.connect) or args.zenoh_config
        print(
            f"robot {keys.robot!r} on {where} at {args.speed:g}x real time; Ctrl-C stops",
            flush=True,
        )
        try:
            run_paced(side.robot, args.speed, stop)
        finally:
            side.close()
    print("robot stopped", flush=True)
    return ExitCode.OK


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand(s) of this module."""
    robot = sub.add_parser("robot", help="run the robot and motion server as a Zenoh node")
    add_robot_option(robot)
    add_bus_options(robot, client=False)
    robot.add_argument(
        "--insecure",
        action="store_true",
        help="allow listening beyond loopback without --tls (prints a warning)",
    )
    robot.add_argument(
        "--speed",
        type=positive,
        default=1.0,
        metavar="N",
        help="simulate at N times real time (default: 1)",
    )
    robot.set_defaults(run=cmd_robot)
