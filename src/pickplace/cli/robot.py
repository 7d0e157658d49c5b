"""`pickplace robot`: the robot node and its motion server on Zenoh."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from pickplace.cli import bounds
from pickplace.cli.options import (
    add_bus_options,
    add_controller_option,
    add_record_option,
    add_robot_option,
    add_view_options,
    controller_of,
    networked,
    open_zenoh,
    zenoh_options,
)
from pickplace.cli.security import check_listen
from pickplace.cli.text import one_line
from pickplace.errors import ConfigError, ExitCode
from pickplace.model.loader import load_arm

if TYPE_CHECKING:
    from pickplace.recording.outcome import RecordingOutcome


def _recording_failed(outcome: RecordingOutcome) -> None:
    """A write of `--record` failed: the robot keeps serving, unrecorded; say so now."""
    line = f"{outcome.line()}; the robot keeps serving, unrecorded"
    print(f"pickplace robot: {one_line(line)}", file=sys.stderr, flush=True)


def _say(line: str) -> None:
    print(line, flush=True)


def cmd_robot(args: argparse.Namespace) -> int:
    """Run the robot node and the motion server on Zenoh until Ctrl-C, SIGTERM or SIGHUP.

    A `--record` file that fails once the robot runs (a full disk) does not stop it: it keeps
    serving, unrecorded, says so on stderr at once and when it stops, and exits 1.
    """
    from pathlib import Path

    from pickplace.comm.zenoh_bus import listen_endpoints
    from pickplace.run.robot_service import RobotService, serve_robot
    from pickplace.stop_request import Phase

    arm = load_arm(args.robot)
    if not networked(args):
        raise ConfigError("pickplace robot needs --listen, --connect or --zenoh-config")
    # the config file's endpoints count too: the rule holds however they were given
    check_listen(list(listen_endpoints(zenoh_options(args))), args.tls is not None, args.insecure)
    service = RobotService(
        description=arm.description,
        name=args.name,
        speed=args.speed,
        controller=controller_of(args, arm.description),
        record=Path(args.record) if args.record is not None else None,
        view=(args.view_host, args.view_port) if args.view else None,
        has_peers=bool(args.connect or args.zenoh_config),
        address=", ".join(args.listen + args.connect) or args.zenoh_config,
    )
    # Ctrl-C, SIGTERM and SIGHUP (pickplace.cli.signals) ask the service to stop and raise
    # nothing: the shutdown then runs to its end (the recording closed, the line printed,
    # the exit code), whatever more signals come
    request = args.signals.request
    request.phase = Phase.SAFE_POINTS_ONLY
    outcome = serve_robot(service, open_zenoh(args), request.stop_event, _say, _recording_failed)
    if outcome is None:
        print("robot stopped", flush=True)
        return ExitCode.OK
    if outcome.failed:
        print("robot stopped", flush=True)
        print(f"pickplace robot: {one_line(outcome.line())}", file=sys.stderr, flush=True)
        return ExitCode.FAILED
    print(f"robot stopped; recorded {outcome.file or 'nothing'}", flush=True)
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
        type=bounds.number(bounds.SPEED),
        default=1.0,
        metavar="N",
        help=f"simulate at N times real time, {bounds.SPEED.text()} (default: 1)",
    )
    add_controller_option(robot)
    add_record_option(robot)
    add_view_options(robot)
    robot.set_defaults(run=cmd_robot)
