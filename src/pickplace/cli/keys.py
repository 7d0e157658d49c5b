"""`pickplace keys init`: a certificate authority and one key pair per identity."""

from __future__ import annotations

import argparse

from pickplace.cli import bounds
from pickplace.errors import ExitCode


def add_parser(sub: argparse._SubParsersAction) -> None:
    """`pickplace keys init DIR [--host NAME ...] [--days N]`."""
    keys = sub.add_parser("keys", help="make the certificates for mutual TLS")
    keys_sub = keys.add_subparsers(dest="keys_command", required=True, metavar="SUBCOMMAND")
    init = keys_sub.add_parser(
        "init",
        help="write a CA and one key pair per identity (robot, operator, observer) into DIR",
    )
    init.add_argument("dir", metavar="DIR", help="folder for ca.crt and <identity>.crt/.key")
    init.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="NAME",
        help="DNS name or IP address peers use to reach the robot (repeatable; "
        "localhost and 127.0.0.1 are always included)",
    )
    init.add_argument(
        "--days",
        type=bounds.integer(bounds.DAYS),
        default=365,
        metavar="N",
        help=f"validity, {bounds.DAYS.text()} (default: 365)",
    )
    init.set_defaults(run=cmd_keys_init)


def cmd_keys_init(args: argparse.Namespace) -> int:
    """Write a new key set; refuse to overwrite one."""
    from pickplace.comm.certificates import create_key_set, set_files

    target = create_key_set(args.dir, args.host, args.days)
    print(f"wrote {', '.join(str(target / name) for name in set_files())}")
    print(
        "copy ca.crt and robot.{crt,key} to the robot, ca.crt and operator.{crt,key} (or "
        "observer.{crt,key}) to a planner; a .key file never goes anywhere else"
    )
    return ExitCode.OK
