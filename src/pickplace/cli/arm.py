"""`pickplace arm` and `pickplace urdf`: the robot description, as a table or as URDF."""

from __future__ import annotations

import argparse
import math
import sys

from pickplace.cli.options import (
    add_robot_option,
)
from pickplace.errors import ExitCode
from pickplace.model.loader import load_arm


def _limit(value: float) -> str:
    return "-" if not math.isfinite(value) else f"{value:+.4f}"


def cmd_arm(args: argparse.Namespace) -> int:
    """Print the DH table with limits, masses and the rest pose."""
    arm = load_arm(args.robot)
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
    return ExitCode.OK


def cmd_urdf(args: argparse.Namespace) -> int:
    """Write the arm as URDF to standard output."""
    from pickplace.model.urdf import to_urdf

    sys.stdout.write(to_urdf(load_arm(args.robot).description))
    return ExitCode.OK


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand(s) of this module."""
    arm = sub.add_parser("arm", help="print the DH table, limits, masses and rest pose")
    add_robot_option(arm)
    arm.set_defaults(run=cmd_arm)
    urdf = sub.add_parser("urdf", help="write the arm as URDF to standard output")
    add_robot_option(urdf)
    urdf.set_defaults(run=cmd_urdf)
