"""`pickplace move`: one MoveTo goal, with feedback and the result."""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from pickplace.cli import bounds
from pickplace.cli.options import (
    add_bus_options,
    add_reference_option,
    add_robot_option,
    networked,
    open_zenoh,
)
from pickplace.cli.text import one_line
from pickplace.comm.messages import Feedback
from pickplace.errors import ConfigError, ExitCode
from pickplace.model.loader import load_arm
from pickplace.model.reference_kind import ReferenceKind
from pickplace.nodes.motion_client import GoalHandle, unreached_message


def cmd_move(args: argparse.Namespace) -> int:
    """Send one MoveTo goal, print feedback and the result; exit 0 only on SUCCEEDED."""
    from contextlib import ExitStack

    from pickplace.comm.bus import Keys
    from pickplace.comm.credential import ClientCredential
    from pickplace.comm.messages import ActionName, ErrorCode, GoalStatus, MoveToGoal, as_vector
    from pickplace.nodes.motion_client import MotionClient
    from pickplace.nodes.system import InProcessSystem

    arm = load_arm(args.robot)
    keys = Keys(args.name)
    position = np.array([args.x, args.y, args.z])
    if not (np.all(np.isfinite(position)) and math.isfinite(args.yaw)):
        raise ConfigError("X, Y, Z and --yaw must be finite numbers")
    goal = MoveToGoal(
        tolerance=args.tolerance if args.tolerance is not None else arm.description.reach_threshold,
        timeout=args.timeout,
        reference=ReferenceKind(args.reference),
        position=as_vector(position, 3),
        yaw=args.yaw,
    )
    with ExitStack() as stack:
        if networked(args):
            bus = stack.enter_context(open_zenoh(args))
        else:
            bus = stack.enter_context(InProcessSystem(arm.description, args.name)).bus
        shown = {"last": -math.inf}

        def show(handle: GoalHandle, feedback: Feedback) -> None:
            if feedback.t - shown["last"] >= 0.2:
                shown["last"] = feedback.t
                print(
                    f"  t = {feedback.t:7.2f} s   distance = {feedback.distance:.4f} m", flush=True
                )

        client = stack.enter_context(
            MotionClient(bus, keys, on_feedback=show, credential=ClientCredential.new("move"))
        )
        if not client.wait_for_server(args.wait):
            raise ConfigError(unreached_message(keys.robot, args.wait, bus))
        observer = args.tls is not None and args.identity == "observer"
        if not observer:  # an observer may not ask; its goal below shows the robot refusing
            client.acquire_lease()  # RobotInUseError (exit 1) names the planner holding it
        handle = client.send(ActionName.MOVE_TO, goal)
        if not handle.accepted and handle.code is ErrorCode.SERVER_LOST and observer:
            # the robot is there (its token and state arrived) but the goal got no answer:
            # its access control drops requests this identity may not make
            raise ConfigError(
                f"robot {keys.robot!r} refused the goal from identity {args.identity!r} "
                "(its access control allows this identity no goals)"
            )
        if not handle.accepted and handle.code is ErrorCode.UNREACHABLE:
            # the robot's IK or command check refused the target: the fault of X Y Z, said
            # as every bad value is (`what: value and the bound it passes`)
            print(f"pickplace: X Y Z: {one_line(handle.reason)}", file=sys.stderr)
            return ExitCode.BAD_INPUT
        if not handle.accepted:
            print(
                f"pickplace: goal rejected ({handle.code.value}): {one_line(handle.reason)}",
                file=sys.stderr,
            )
            return ExitCode.BAD_INPUT if handle.code is ErrorCode.INVALID_GOAL else ExitCode.FAILED
        print(
            f"goal {handle.goal_id} accepted: move to ({args.x}, {args.y}, {args.z}) m, "
            f"yaw {args.yaw} rad",
            flush=True,
        )
        try:
            # the server ends the goal by its own (simulated) timeout; this is a safety net
            result = client.wait(handle, args.timeout * 10 + 10)
        except KeyboardInterrupt:
            code = client.cancel(handle)
            print(
                f"interrupted: cancel answered {code.value if code else 'nothing'}", file=sys.stderr
            )
            client.wait(handle, 2.0)
            return ExitCode.INTERRUPTED
        if result is None:
            print("pickplace: no result before the deadline", file=sys.stderr)
            return ExitCode.FAILED
        measured = (
            f"; final error {result.final_error:.4f} m after {result.duration:.2f} s"
            if math.isfinite(result.final_error) and math.isfinite(result.duration)
            else ""  # a goal LOST with the robot has no final state to tell
        )
        what = f"{result.status.value} ({result.code.value}) {one_line(result.message)}"
        print(f"result: {what}{measured}")
        return ExitCode.OK if result.status is GoalStatus.SUCCEEDED else ExitCode.FAILED


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand(s) of this module."""
    move = sub.add_parser("move", help="move the end effector to X Y Z (tool down)")
    add_robot_option(move)
    add_bus_options(move)
    position = bounds.number(bounds.POSITION)
    move.add_argument("x", type=position, help=f"target x, {bounds.POSITION.text()}")
    move.add_argument("y", type=position, help=f"target y, {bounds.POSITION.text()}")
    move.add_argument("z", type=position, help=f"target z, {bounds.POSITION.text()}")
    move.add_argument(
        "--yaw",
        type=bounds.number(bounds.YAW),
        default=0.0,
        help=f"tool yaw about z, {bounds.YAW.text()} (default: 0)",
    )
    move.add_argument(
        "--tolerance",
        type=bounds.number(bounds.TOLERANCE),
        default=None,
        metavar="M",
        help=f"success distance, {bounds.TOLERANCE.text()} (default: the robot's reach threshold)",
    )
    move.add_argument(
        "--timeout",
        type=bounds.number(bounds.DURATION),
        default=10.0,
        metavar="S",
        help=f"simulated seconds before the goal aborts, {bounds.DURATION.text()} (default: 10)",
    )
    add_reference_option(move)
    move.add_argument(
        "--wait",
        type=bounds.number(bounds.WAIT),
        default=5.0,
        metavar="S",
        help=f"wall seconds to wait for the robot to appear, {bounds.WAIT.text()} (default: 5)",
    )
    move.set_defaults(run=cmd_move)
