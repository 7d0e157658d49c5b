"""`pickplace status`: the robot's name, joint positions and lease holder, read once.

It only listens (the state stream and liveliness), so the observer identity may run it.
"""

from __future__ import annotations

import argparse
import threading

from pickplace.cli import bounds
from pickplace.cli.options import add_bus_options, networked, open_zenoh
from pickplace.cli.text import one_line
from pickplace.errors import ConfigError, ExitCode

LEASE_QUERY_TIMEOUT = 1.0  # [s] wall: the robot's answer to "who holds the lease?"


def cmd_status(args: argparse.Namespace) -> int:
    """Print the robot's name, joint positions and lease holder once; exit 0."""
    from pickplace.comm.bus import Keys
    from pickplace.comm.messages import JointState
    from pickplace.nodes.motion_client import unreached_message

    if not networked(args):
        raise ConfigError("pickplace status needs --connect ENDPOINT (where the robot listens)")
    keys = Keys(args.name)
    bus = open_zenoh(args)
    with bus:
        seen: dict[str, JointState] = {}
        server = threading.Event()

        def on_state(state: JointState) -> None:
            seen["state"] = state  # the latest

        bus.subscribe(keys.joint_state, JointState, on_state)
        bus.watch_tokens(keys.server_alive, lambda key, alive: server.set() if alive else None)
        if not bus.wait_until(lambda: server.is_set() and "state" in seen, args.wait):
            raise ConfigError(unreached_message(keys.robot, args.wait, bus))
        holders = bus.live_tokens(keys.lease_holders, LEASE_QUERY_TIMEOUT)
    state = seen["state"]
    print(f"robot {keys.robot!r} at {', '.join(args.connect) or args.zenoh_config}")
    print(f"  t = {state.t:.2f} s simulated")
    print("  q [rad] = " + ", ".join(f"{v:+.4f}" for v in state.q))
    print(f"  holding brick: {one_line(state.held) or 'none'}")
    holder = one_line(", ".join(key.rsplit("/", 1)[-1] for key in holders))
    print(f"  lease: {'held by ' + holder if holder else 'free'}")
    return ExitCode.OK


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand(s) of this module."""
    status = sub.add_parser(
        "status", help="print the robot's name, joint positions and lease holder once"
    )
    add_bus_options(status, "network (Zenoh; required: where the robot can be reached)")
    status.add_argument(
        "--wait",
        type=bounds.number(bounds.WAIT),
        default=5.0,
        metavar="S",
        help="wall seconds to wait for the robot to appear, > 0 and <= 3600 s (default: 5)",
    )
    status.set_defaults(run=cmd_status)
