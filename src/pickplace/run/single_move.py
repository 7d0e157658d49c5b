"""One MoveTo goal against a robot, from taking its lease to the result.

What `pickplace move` does, without printing: `send_move` takes the lease (unless the
identity is an observer, which may not ask) and sends the goal; `await_move` waits for its
result and cancels the goal if the wait is interrupted. The command turns the `MoveOutcome`
into its lines and exit code.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from pickplace.comm.messages import ActionName, CancelCode, ErrorCode, MoveToGoal, Result
from pickplace.errors import ConfigError
from pickplace.nodes.motion_client import GoalHandle, MotionClient

CANCEL_WAIT = 2.0  # [s] wall: for the canceled goal's result after an interruption


class MoveEnd(enum.Enum):
    """How a single move ended, as the caller must tell it apart."""

    RESULT = "result"  # the robot sent a result (its status says whether it succeeded)
    UNREACHABLE = "unreachable"  # rejected: the robot's IK or command check refused the target
    REJECTED = "rejected"  # rejected for another reason (the handle's code and reason)
    NO_RESULT = "no result"  # no result before the wait's deadline
    INTERRUPTED = "interrupted"  # the wait was interrupted and the goal canceled


@dataclass(frozen=True)
class MoveOutcome:
    """The end of one move, with the goal's handle and what the robot answered."""

    end: MoveEnd
    handle: GoalHandle
    result: Result | None = None  # with RESULT
    cancel_answer: CancelCode | None = None  # with INTERRUPTED: None if the robot said nothing


def send_move(client: MotionClient, goal: MoveToGoal, observer: bool) -> GoalHandle:
    """Take the robot's lease (not as an `observer`) and send `goal`; the goal's handle.

    Raises `RobotInUseError` when another planner holds the robot, and `ConfigError` when
    an observer's goal gets no answer although the robot is there: its access control
    drops the requests this identity may not make.
    """
    if not observer:  # an observer may not ask; its goal below shows the robot refusing
        client.acquire_lease()
    handle = client.send(ActionName.MOVE_TO, goal)
    if not handle.accepted and handle.code is ErrorCode.SERVER_LOST and observer:
        raise ConfigError(
            f"robot {client.keys.robot!r} refused the goal from identity 'observer' "
            "(its access control allows this identity no goals)"
        )
    return handle


def rejection(handle: GoalHandle) -> MoveOutcome:
    """The outcome of a goal the robot did not accept."""
    unreachable = handle.code is ErrorCode.UNREACHABLE
    return MoveOutcome(MoveEnd.UNREACHABLE if unreachable else MoveEnd.REJECTED, handle)


def await_move(client: MotionClient, handle: GoalHandle, deadline: float) -> MoveOutcome:
    """Wait up to `deadline` [s] wall for an accepted goal's result. An interruption
    (Ctrl-C, or a stop signal the command raises as one) cancels the goal and waits
    CANCEL_WAIT for it to end."""
    try:
        result = client.wait(handle, deadline)
    except KeyboardInterrupt:
        answer = client.cancel(handle)
        client.wait(handle, CANCEL_WAIT)
        return MoveOutcome(MoveEnd.INTERRUPTED, handle, cancel_answer=answer)
    if result is None:
        return MoveOutcome(MoveEnd.NO_RESULT, handle)
    return MoveOutcome(MoveEnd.RESULT, handle, result)
