"""Options and helpers shared by several subcommands."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from pickplace.cli import bounds
from pickplace.cli.security import add_tls_options, tls_from_args
from pickplace.model.controller_kind import ControllerKind
from pickplace.model.description import RobotDescription, check_controller
from pickplace.model.reference_kind import ReferenceKind

if TYPE_CHECKING:
    from pickplace.comm.zenoh_bus import ZenohBus, ZenohOptions


def add_robot_option(parser: argparse.ArgumentParser) -> None:
    """Add --robot FILE (another robot description)."""
    parser.add_argument(
        "--robot",
        metavar="FILE",
        help="robot description TOML (default: the shipped seed arm, crane.toml)",
    )


def add_reference_option(parser: argparse.ArgumentParser) -> None:
    """Add --reference step|smooth."""
    parser.add_argument(
        "--reference",
        choices=[k.value for k in ReferenceKind],
        default=ReferenceKind.STEP.value,
        help="step: q* jumps to the target (the seed's); smooth: quintic, all joints "
        "arriving together (default: step)",
    )


def record_path(text: str) -> str:
    """--record's value: a path, refused if empty (Path("") would name the current folder)."""
    if not text:
        raise argparse.ArgumentTypeError("the path is empty")
    return text


def add_record_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--record",
        type=record_path,
        metavar="FILE.mcap",
        default=None,
        help="record the run as MCAP (ROS 2 profile, CDR): joint states, TF, bricks, "
        "task states and the URDF; Foxglove, Lichtblick and ros2 bag open it. Written as it "
        "goes: a killed run leaves it readable up to its last chunk (1 s). An existing "
        "FILE.mcap is replaced only by a finished recording, written meanwhile as "
        "FILE.partial-*.mcap. A write that fails mid-run (a full disk) does not stop the run: "
        "it goes on unrecorded, says which file holds what, and exits 1",
    )


port_number = bounds.integer(bounds.PORT)  # --view-port


def add_view_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("live view (needs the view extra: pickplace[view])")
    group.add_argument(
        "--view",
        action="store_true",
        help="serve a 3D view of the run in the browser (demo: real time unless --speed)",
    )
    group.add_argument(
        "--view-host",
        default="127.0.0.1",
        metavar="HOST",
        help="address the view binds to (default: 127.0.0.1, this machine only)",
    )
    group.add_argument(
        "--view-port",
        type=port_number,
        default=8080,
        metavar="PORT",
        help=f"{bounds.PORT.text()} (default: 8080)",
    )
    group.add_argument(
        "--view-for",
        type=bounds.number(bounds.VIEW_FOR),
        default=None,
        metavar="S",
        help="after the task (replay: at once), serve S seconds, 0 to 86400, then exit "
        "(default: until Ctrl-C; the robot: no effect, it runs until Ctrl-C)",
    )


def add_bus_options(parser: argparse.ArgumentParser, title: str = "", client: bool = True) -> None:
    """Add --listen, --connect, --zenoh-config, --multicast, --name, --tls (and on clients
    --identity)."""
    group = parser.add_argument_group(
        title or "network (Zenoh; without these, everything runs in process)"
    )
    group.add_argument(
        "--listen",
        action="append",
        default=[],
        type=bounds.listen_endpoint,
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)",
    )
    group.add_argument(
        "--connect",
        action="append",
        default=[],
        type=bounds.connect_endpoint,
        metavar="ENDPOINT",
        help="Zenoh endpoint of a peer, e.g. tcp/HOST:7447 (repeatable)",
    )
    group.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="Zenoh JSON5 config file for everything else (TLS, ...)",
    )
    group.add_argument(
        "--multicast", action="store_true", help="enable Zenoh multicast scouting (off by default)"
    )
    group.add_argument(
        "--name",
        default="crane",
        help="robot name in the key expressions pickplace/<name>/... (default: crane)",
    )
    add_tls_options(group, client)


def networked(args: argparse.Namespace) -> bool:
    """True when a network option was given (else everything runs in process)."""
    return bool(args.listen or args.connect or args.zenoh_config)


def zenoh_options(args: argparse.Namespace) -> ZenohOptions:
    """The session options the network flags ask for (TLS files checked)."""
    from pickplace.comm.zenoh_bus import ZenohOptions

    return ZenohOptions(
        listen=tuple(args.listen),
        connect=tuple(args.connect),
        config_file=args.zenoh_config,
        multicast_scouting=args.multicast,
        tls=tls_from_args(args),
        robot_name=args.name,
    )


def open_zenoh(args: argparse.Namespace) -> ZenohBus:
    """A Zenoh bus from the network options (imported here: only networked commands pay)."""
    from pickplace.comm.zenoh_bus import ZenohBus

    return ZenohBus(zenoh_options(args))


def add_controller_option(parser: argparse.ArgumentParser) -> None:
    """`--controller seed|robust` (default: the description's)."""
    parser.add_argument(
        "--controller",
        choices=[k.value for k in ControllerKind],
        default=None,
        help="seed: the seed's computed torque; robust: plus a disturbance observer "
        "(default: the description's, seed)",
    )


def controller_of(args: argparse.Namespace, description: RobotDescription) -> ControllerKind | None:
    """The `--controller` asked for, or None for the description's; `DescriptionError` if
    the description's gains do not suit it (checked here, before anything starts)."""
    if args.controller is None:
        return None
    kind = ControllerKind(args.controller)
    check_controller(description, kind)
    return kind
