"""The `pickplace` command line: one subcommand per job, errors as one line and exit code 2."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

import numpy as np

from pickplace import __version__
from pickplace.arm import Arm
from pickplace.errors import PickPlaceError

EXIT_OK = 0
EXIT_BAD_INPUT = 2


def _add_robot_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--robot",
        metavar="FILE",
        help="robot description TOML (default: the shipped seed arm, crane.toml)",
    )


def _load_arm(path: str | None) -> Arm:
    return Arm.default() if path is None else Arm.from_file(path)


def _limit(value: float) -> str:
    return "-" if not math.isfinite(value) else f"{value:+.4f}"


def cmd_arm(args: argparse.Namespace) -> int:
    """Print the DH table with limits, masses and the rest pose."""
    arm = _load_arm(args.robot)
    desc = arm.description
    print(f"robot {desc.name!r} from {desc.source}")
    print(
        f"control {desc.rate_hz:g} Hz, reach threshold {desc.reach_threshold * 100:g} cm, "
        f"payload {desc.payload_mass:g} kg"
    )
    header = (
        f"{'joint':<6}{'d [m]':>8}{'a [m]':>8}{'alpha [rad]':>13}{'lower':>10}{'upper':>10}"
        f"{'mass [kg]':>11}{'kp':>7}{'kd':>7}{'|tau| [Nm]':>12}"
    )
    print(header)
    print("-" * len(header))
    for j in desc.joints:
        print(
            f"{j.name:<6}{j.d:>8.3f}{j.a:>8.3f}{j.alpha:>13.4f}{_limit(j.lower):>10}"
            f"{_limit(j.upper):>10}{j.mass:>11.3f}{j.kp:>7.2f}{j.kd:>7.2f}{j.torque_limit:>12.1f}"
        )
    q = desc.rest_q
    x, y, z = arm.ee_position(q)
    print("rest q [rad] = " + ", ".join(f"{v:+.4f}" for v in q))
    print(f"rest end effector [m] = ({x:.4f}, {y:.4f}, {z:.4f})")
    return EXIT_OK


def cmd_urdf(args: argparse.Namespace) -> int:
    """Write the arm as URDF to standard output."""
    from pickplace.urdf import to_urdf

    sys.stdout.write(to_urdf(_load_arm(args.robot).description))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="pickplace",
        description="Simulate and command a 6-DOF crane-like arm doing pick-and-place.",
    )
    parser.add_argument("--version", action="version", version=f"pickplace {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    arm = sub.add_parser("arm", help="print the DH table, limits, masses and rest pose")
    _add_robot_option(arm)
    arm.set_defaults(run=cmd_arm)

    urdf = sub.add_parser("urdf", help="write the arm as URDF to standard output")
    _add_robot_option(urdf)
    urdf.set_defaults(run=cmd_urdf)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: parse, run, and turn a `PickPlaceError` into one line and exit code 2."""
    args = build_parser().parse_args(argv)
    np.set_printoptions(precision=4, suppress=True)
    try:
        return args.run(args)
    except PickPlaceError as exc:
        print(f"pickplace: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("pickplace: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
