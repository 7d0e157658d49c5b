"""Typed, immutable messages between the nodes (their encoding is in `pickplace.comm.codec`).

Every message is a frozen dataclass whose fields are plain values (float, int, bool, str,
enums, tuples of floats, nested messages), so a message never shares a mutable array and
the in-process bus can hand the same object to every subscriber.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any, Union

import numpy as np

from pickplace.errors import PickPlaceError
from pickplace.model.brick import Brick
from pickplace.model.reference_kind import ReferenceKind

MAX_TEXT = 1024  # [characters] longest string field


class MessageError(PickPlaceError):
    """A packet that is not a valid message of the expected type."""


# [rad], [rad/s], [N m], [s] the most a joint state may say (checked as it is decoded):
# far beyond any arm (1000 rad is 160 turns), but a peer's 1e308 would overflow the figures
# and the recording's nanosecond stamps
MAX_ANGLE = 1e3
MAX_SPEED = 1e4
MAX_TORQUE = 1e6
MAX_TIME = 1e9  # 31 years simulated
MAX_LEASE_TERM = 86400.0  # [s] wall


def vector(length: int, bound: float | None = None) -> Any:
    """Field metadata for a tuple of `length` finite floats (each within +-`bound` when
    decoded, if given)."""
    return field(metadata={"length": length, "bound": bound})


def bounded(bound: float, default: float | None = None) -> Any:
    """Field metadata for a float within +-`bound` when decoded (required unless it has a
    `default`)."""
    if default is None:
        return field(metadata={"bound": bound})
    return field(default=default, metadata={"bound": bound})


def optional_vector(length: int) -> Any:
    """Field metadata for an optional tuple of `length` finite floats, default None."""
    return field(default=None, metadata={"length": length})


def as_vector(values: Any, length: int) -> tuple[float, ...]:
    """Validated tuple of `length` finite floats (for building messages from arrays)."""
    array = np.asarray(values, dtype=np.float64).reshape(-1)
    if array.shape != (length,) or not np.all(np.isfinite(array)):
        raise MessageError(f"expected {length} finite numbers, got {values!r}")
    return tuple(float(x) for x in array)


# -- enums --------------------------------------------------------------------------------


class ReferenceMode(enum.Enum):
    """What the robot does with a joint command."""

    MOVE = "move"  # go to the command's q
    HOLD = "hold"  # stay where the arm is now


class GripAction(enum.Enum):
    """Gripper command."""

    CLOSE = "close"
    OPEN = "open"


class ActionName(enum.Enum):
    """The motion server's actions."""

    MOVE_TO = "move_to"
    GRIP = "grip"
    REST = "rest"


class GoalStatus(enum.Enum):
    """Terminal status of a goal (LOST is the client's verdict when the server vanished)."""

    SUCCEEDED = "succeeded"
    ABORTED = "aborted"
    CANCELED = "canceled"
    LOST = "lost"


class ErrorCode(enum.Enum):
    """Why a goal was rejected or did not succeed."""

    NONE = "none"
    INVALID_GOAL = "invalid_goal"
    UNREACHABLE = "unreachable"
    BUSY = "busy"
    NOT_READY = "not_ready"
    DUPLICATE_GOAL_ID = "duplicate_goal_id"
    TIMEOUT = "timeout"
    CANCELED = "canceled"
    CLIENT_LOST = "client_lost"
    SERVER_LOST = "server_lost"
    NOTHING_TO_GRIP = "nothing_to_grip"
    BAD_REQUEST = "bad_request"
    SIMULATION_DIVERGED = "simulation_diverged"  # the robot's simulation blew up; it holds
    NOT_ALIVE = "not_alive"  # the client holds no liveliness token
    WRONG_SECRET = "wrong_secret"  # the request's secret does not prove its client id
    NO_LEASE = "no_lease"  # the client does not hold the robot's lease, and nobody does
    IN_USE = "in_use"  # another client holds the robot's lease (the reason names it)
    LEASE_ENDED = "lease_ended"  # aborted: the client's lease ended (not renewed, or given back)


class CancelCode(enum.Enum):
    """Answer to a cancel request (ROS 2 action_msgs/CancelGoal)."""

    ERROR_NONE = "error_none"
    UNKNOWN_GOAL_ID = "unknown_goal_id"
    GOAL_TERMINATED = "goal_terminated"
    REJECTED = "rejected"  # ROS 2 ERROR_REJECTED: the goal is not the asker's to cancel


class LeaseAction(enum.Enum):
    """What a planner asks of the robot's lease."""

    ACQUIRE = "acquire"  # take it (or keep it, if held)
    RENEW = "renew"  # keep it; refused once it has ended (it is not taken again)
    RELEASE = "release"


# -- robot topics -------------------------------------------------------------------------


@dataclass(frozen=True)
class JointState:
    """Published by the robot every tick."""

    t: float = bounded(MAX_TIME)  # [s] simulated time
    q: tuple[float, ...] = vector(6, MAX_ANGLE)  # [rad]
    qd: tuple[float, ...] = vector(6, MAX_SPEED)  # [rad/s]
    q_ref: tuple[float, ...] = vector(6, MAX_ANGLE)  # [rad] the controller's reference this tick
    tau: tuple[float, ...] = vector(6, MAX_TORQUE)  # [N m] torque commanded over the tick
    saturated: tuple[bool, ...] = vector(6)  # joints clipped during that tick
    held: str = ""  # name of the brick in the gripper, "" for none
    grip_seq: int = 0  # sequence number of the last gripper command carried out
    fault: str = ""  # why the simulation stopped the arm this tick; "" while it runs normally
    instance: str = ""  # the robot process's id, new at every start: a restart changes it


@dataclass(frozen=True)
class JointCommand:
    """Where the robot's controller should take the arm."""

    mode: ReferenceMode
    reference: ReferenceKind
    q: tuple[float, ...] = vector(6)  # [rad] target (ignored for HOLD)


@dataclass(frozen=True)
class GripCommand:
    """Close (attach the brick under the ee) or open (release it where it is)."""

    seq: int  # increasing; echoed in JointState.grip_seq once carried out
    action: GripAction


@dataclass(frozen=True)
class WorldState:
    """Every brick the robot knows about."""

    bricks: tuple[Brick, ...]
    held: str = ""


@dataclass(frozen=True)
class WorldRequest:
    """Ask for the world; with `bricks`, replace it first (the planner's set-up)."""

    bricks: tuple[Brick, ...] | None = None
    client_id: str = ""  # who asks: replacing the bricks takes the robot's lease
    secret: str = ""  # proves `client_id` (see `pickplace.comm.credential`)


# -- action goals, feedback, results ------------------------------------------------------


@dataclass(frozen=True)
class MoveToGoal:
    """Move the end effector to a position with the tool pointing down and a yaw, or a pose."""

    tolerance: float  # [m] success when the ee is this close to the target
    timeout: float  # [s] simulated time before the goal aborts
    reference: ReferenceKind = ReferenceKind.STEP
    position: tuple[float, ...] | None = optional_vector(3)  # [m] with `yaw`
    yaw: float = 0.0  # [rad] about z of the tool-down orientation
    pose: tuple[float, ...] | None = optional_vector(16)  # row-major 4x4, instead of position


@dataclass(frozen=True)
class GripGoal:
    """Close or open the gripper."""

    action: GripAction
    timeout: float = 1.0  # [s] simulated


@dataclass(frozen=True)
class RestGoal:
    """Return to the rest configuration."""

    timeout: float = 10.0  # [s] simulated
    reference: ReferenceKind = ReferenceKind.STEP


Goal = Union[MoveToGoal, GripGoal, RestGoal]  # noqa: UP007 (the codec reads this at run time)


@dataclass(frozen=True)
class GoalRequest:
    """Client to server: run this goal; the client makes the id (a UUID4 hex)."""

    goal_id: str
    client_id: str
    goal: Goal
    secret: str = ""  # proves `client_id` (see `pickplace.comm.credential`)


@dataclass(frozen=True)
class GoalResponse:
    """Server to client: accepted, or rejected with a code and reason."""

    goal_id: str
    accepted: bool
    code: ErrorCode
    reason: str


@dataclass(frozen=True)
class Feedback:
    """Progress of the running goal, every tick."""

    goal_id: str
    t: float  # [s] simulated
    distance: float  # [m] ee to target (0 for grip)
    q: tuple[float, ...] = vector(6)  # [rad]


@dataclass(frozen=True)
class Result:
    """The one terminal outcome of a goal."""

    goal_id: str
    status: GoalStatus
    code: ErrorCode
    message: str
    final_error: float  # [m] ee distance from the target at the end (0 for grip)
    duration: float  # [s] simulated, from acceptance to the end


@dataclass(frozen=True)
class CancelRequest:
    """Client to server: cancel a goal by id (only the client that sent it may)."""

    goal_id: str
    client_id: str = ""
    secret: str = ""  # proves `client_id`


@dataclass(frozen=True)
class CancelResponse:
    """Server to client: ROS 2 cancel codes."""

    goal_id: str
    code: CancelCode


@dataclass(frozen=True)
class ResultRequest:
    """Client to server: fetch a goal's result (late fetch)."""

    goal_id: str


@dataclass(frozen=True)
class ResultResponse:
    """The result if the server still holds it; `known` false for an unknown or expired id."""

    goal_id: str
    known: bool
    result: Result | None = None


@dataclass(frozen=True)
class TaskCancelRequest:
    """Anyone to the planner: stop the task (set any held brick down, then rest)."""

    reason: str = ""


@dataclass(frozen=True)
class TaskCancelResponse:
    """The planner's answer: whether a task was running to cancel, and its state then."""

    accepted: bool
    state: str


@dataclass(frozen=True)
class LeaseRequest:
    """Planner to robot: take, renew (take again) or give back the lease."""

    client_id: str
    action: LeaseAction = LeaseAction.ACQUIRE
    secret: str = ""  # proves `client_id`


@dataclass(frozen=True)
class LeaseResponse:
    """Whether the asker holds the lease now; `holder` is who does ("" for nobody)."""

    granted: bool
    holder: str
    # [s] wall: the lease ends unless renewed within this (a day at most: a peer's 1e308
    # overflowed the renewal thread's wait)
    term: float = bounded(MAX_LEASE_TERM, default=0.0)
    reason: str = ""  # why not granted, when it is not someone else's
    grant: int = 0  # this robot's count of leases granted, this one included (0: none)
    instance: str = ""  # the robot process that granted it (JointState.instance)


@dataclass(frozen=True)
class ErrorReply:
    """Answer to a request that could not be decoded."""

    message: str


MESSAGE_TYPES: dict[str, type] = {
    cls.__name__: cls
    for cls in (
        JointState,
        JointCommand,
        GripCommand,
        Brick,
        WorldState,
        WorldRequest,
        MoveToGoal,
        GripGoal,
        RestGoal,
        GoalRequest,
        GoalResponse,
        Feedback,
        Result,
        CancelRequest,
        CancelResponse,
        ResultRequest,
        ResultResponse,
        TaskCancelRequest,
        TaskCancelResponse,
        LeaseRequest,
        LeaseResponse,
        ErrorReply,
    )
}
