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
from pickplace.comm.messages import ErrorCode, Feedback, GoalStatus, MoveToGoal, as_vector
from pickplace.errors import ConfigError, ExitCode
from pickplace.model.loader import load_arm
from pickplace.model.reference_kind import ReferenceKind
from pickplace.nodes.motion_client import GoalHandle, unreached_message
from pickplace.run.single_move import MoveEnd, MoveOutcome


def cmd_move(args: argparse.Namespace) -> int:
    """Send one MoveTo goal, print feedback and the result; exit 0 only on SUCCEEDED."""
    from contextlib import ExitStack

    from pickplace.comm.bus import Keys
    from pickplace.comm.credential import ClientCredential
    from pickplace.nodes.motion_client import MotionClient
    from pickplace.nodes.system import InProcessSystem
    from pickplace.run.single_move import await_move, rejection, send_move

    arm = load_arm(args.robot)
    keys = Keys(args.name)
    goal = _goal(args, arm.description.reach_threshold)
    with ExitStack() as stack:
        if networked(args):
            bus = stack.enter_context(open_zenoh(args))
        else:
            bus = stack.enter_context(InProcessSystem(arm.description, args.name)).bus
        client = stack.enter_context(
            MotionClient(
                bus, keys, on_feedback=_Feedback(), credential=ClientCredential.new("move")
            )
        )
        if not client.wait_for_server(args.wait):
            raise ConfigError(unreached_message(keys.robot, args.wait, bus))
        observer = args.tls is not None and args.identity == "observer"
        handle = send_move(client, goal, observer)  # RobotInUseError (exit 1) names the holder
        if not handle.accepted:
            return _report(rejection(handle))
        print(
            f"goal {handle.goal_id} accepted: move to ({args.x}, {args.y}, {args.z}) m, "
            f"yaw {args.yaw} rad",
            flush=True,
        )
        # the server ends the goal by its own (simulated) timeout; this is a safety net
        return _report(await_move(client, handle, args.timeout * 10 + 10))


def _goal(args: argparse.Namespace, reach_threshold: float) -> MoveToGoal:
    """The MoveTo goal the flags ask for; ConfigError for a position that is not finite."""
    position = np.array([args.x, args.y, args.z])
    if not (np.all(np.isfinite(position)) and math.isfinite(args.yaw)):
        raise ConfigError("X, Y, Z and --yaw must be finite numbers")
    return MoveToGoal(
        tolerance=args.tolerance if args.tolerance is not None else reach_threshold,
        timeout=args.timeout,
        reference=ReferenceKind(args.reference),
        position=as_vector(position, 3),
        yaw=args.yaw,
    )


class _Feedback:
    """Prints the distance to the target at most every 0.2 s of simulated time."""

    def __init__(self) -> None:
        self._last = -math.inf  # [s] simulated time of the last line

    def __call__(self, handle: GoalHandle, feedback: Feedback) -> None:
        if feedback.t - self._last >= 0.2:
            self._last = feedback.t
            print(f"  t = {feedback.t:7.2f} s   distance = {feedback.distance:.4f} m", flush=True)


def _report(outcome: MoveOutcome) -> int:
    """Print how the move ended; its exit code."""
    handle, result = outcome.handle, outcome.result
    if outcome.end is MoveEnd.UNREACHABLE:
        # the fault of X Y Z, said as every bad value is (`what: value and the bound it passes`)
        print(f"pickplace: X Y Z: {one_line(handle.reason)}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    if outcome.end is MoveEnd.REJECTED:
        print(
            f"pickplace: goal rejected ({handle.code.value}): {one_line(handle.reason)}",
            file=sys.stderr,
        )
        return ExitCode.BAD_INPUT if handle.code is ErrorCode.INVALID_GOAL else ExitCode.FAILED
    if outcome.end is MoveEnd.INTERRUPTED:
        answer = outcome.cancel_answer
        print(
            f"interrupted: cancel answered {answer.value if answer else 'nothing'}", file=sys.stderr
        )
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
