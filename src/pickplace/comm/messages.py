"""Typed, immutable messages between the nodes (their encoding is in `pickplace.comm.codec`).

Every message is a frozen msgspec Struct whose fields are plain values (float, int, bool,
str, enums, tuples of floats, nested messages), so a message never shares a mutable array
and the in-process bus can hand the same object to every subscriber.

The field types say what decoding accepts: msgspec checks each value's type and the
`msgspec.Meta` constraints below (every string at most MAX_TEXT characters, every vector
its length, a joint state's values within bounds far beyond any arm), and refuses a field
a message does not have. Every float decoded is finite: JSON has no NaN or infinity, and
msgspec refuses a number beyond the float range. Building a message checks nothing, so a
malformed one can be built; it is refused where it would cross (`codec.check`, `decode`).
"""

from __future__ import annotations

import enum
from typing import Annotated, Any

import msgspec
import numpy as np
from msgspec import Meta

from pickplace.errors import PickPlaceError
from pickplace.model.brick import Brick, Position
from pickplace.model.reference_kind import ReferenceKind
from pickplace.text import MAX_TEXT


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
JOINTS = 6  # values in a joint vector, one a joint

# Every numeric range is symmetric, +-bound: the codec words a value outside one as
# "beyond +-bound".
StateTime = Annotated[float, Meta(ge=-MAX_TIME, le=MAX_TIME)]  # [s]
JointAngle = Annotated[float, Meta(ge=-MAX_ANGLE, le=MAX_ANGLE)]  # [rad]
JointSpeed = Annotated[float, Meta(ge=-MAX_SPEED, le=MAX_SPEED)]  # [rad/s]
JointTorque = Annotated[float, Meta(ge=-MAX_TORQUE, le=MAX_TORQUE)]  # [N m]
LeaseTerm = Annotated[float, Meta(ge=-MAX_LEASE_TERM, le=MAX_LEASE_TERM)]  # [s] wall

_SIX = Meta(min_length=JOINTS, max_length=JOINTS)
JointVector = Annotated[tuple[float, ...], _SIX]  # (6,) any finite values
JointAngles = Annotated[tuple[JointAngle, ...], _SIX]  # [rad] (6,)
JointSpeeds = Annotated[tuple[JointSpeed, ...], _SIX]  # [rad/s] (6,)
JointTorques = Annotated[tuple[JointTorque, ...], _SIX]  # [N m] (6,)
JointFlags = Annotated[tuple[bool, ...], _SIX]  # (6,)
Pose = Annotated[tuple[float, ...], Meta(min_length=16, max_length=16)]  # (16,) a 4x4, row-major
Text = Annotated[str, Meta(max_length=MAX_TEXT)]  # at most MAX_TEXT characters


def as_vector(values: Any, length: int) -> tuple[float, ...]:
    """Validated tuple of `length` finite floats (for building messages from arrays)."""
    array = np.asarray(values, dtype=np.float64).reshape(-1)
    if array.shape != (length,) or not np.all(np.isfinite(array)):
        raise MessageError(f"expected {length} finite numbers, got {values!r}")
    return tuple(float(x) for x in array)


class Message(msgspec.Struct, frozen=True, tag=True, forbid_unknown_fields=True):
    """Base of every message: on the wire an object tagged `"type": <class name>` (what the
    `Goal` union is told apart by), and a field it does not have is refused.

    A packet's top and a union's member must carry the tag; a message nested where its field
    takes one type only may leave it out (msgspec checks it when there). Each message says
    `frozen=True` again: subclasses inherit it, but type checkers look for it there.
    """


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


class JointState(Message, frozen=True):
    """Published by the robot every tick."""

    t: StateTime  # [s] simulated time
    q: JointAngles  # [rad] (6,)
    qd: JointSpeeds  # [rad/s] (6,)
    q_ref: JointAngles  # [rad] (6,) the controller's reference this tick
    tau: JointTorques  # [N m] (6,) torque commanded over the tick
    saturated: JointFlags  # (6,) joints clipped during that tick
    held: Text = ""  # name of the brick in the gripper, "" for none
    grip_seq: int = 0  # sequence number of the last gripper command carried out
    fault: Text = ""  # why the simulation stopped the arm this tick; "" while it runs normally
    instance: Text = ""  # the robot process's id, new at every start: a restart changes it


class JointCommand(Message, frozen=True):
    """Where the robot's controller should take the arm."""

    mode: ReferenceMode
    reference: ReferenceKind
    q: JointVector  # [rad] (6,) target (ignored for HOLD)


class GripCommand(Message, frozen=True):
    """Close (attach the brick under the ee) or open (release it where it is)."""

    seq: int  # increasing; echoed in JointState.grip_seq once carried out
    action: GripAction


class WorldState(Message, frozen=True):
    """Every brick the robot knows about."""

    bricks: tuple[Brick, ...]  # (n,)
    held: Text = ""  # name of the brick in the gripper, "" for none


class WorldRequest(Message, frozen=True):
    """Ask for the world; with `bricks`, replace it first (the planner's set-up)."""

    bricks: tuple[Brick, ...] | None = None  # (n,) the new world, or None to keep it
    client_id: Text = ""  # who asks: replacing the bricks takes the robot's lease
    secret: Text = ""  # proves `client_id` (see `pickplace.comm.credential`)


# -- action goals, feedback, results ------------------------------------------------------


class MoveToGoal(Message, frozen=True):
    """Move the end effector to a position with the tool pointing down and a yaw, or a pose."""

    tolerance: float  # [m] success when the ee is this close to the target
    timeout: float  # [s] simulated time before the goal aborts
    reference: ReferenceKind = ReferenceKind.STEP
    position: Position | None = None  # [m] (3,) with `yaw`
    yaw: float = 0.0  # [rad] about z of the tool-down orientation
    pose: Pose | None = None  # (16,) row-major 4x4 transform, [m] translation; not with position


class GripGoal(Message, frozen=True):
    """Close or open the gripper."""

    action: GripAction
    timeout: float = 1.0  # [s] simulated


class RestGoal(Message, frozen=True):
    """Return to the rest configuration."""

    timeout: float = 10.0  # [s] simulated
    reference: ReferenceKind = ReferenceKind.STEP


Goal = MoveToGoal | GripGoal | RestGoal  # a tagged union: decoding picks by "type"


class GoalRequest(Message, frozen=True):
    """Client to server: run this goal; the client makes the id (a UUID4 hex)."""

    goal_id: Text
    client_id: Text
    goal: Goal
    secret: Text = ""  # proves `client_id` (see `pickplace.comm.credential`)


class GoalResponse(Message, frozen=True):
    """Server to client: accepted, or rejected with a code and reason."""

    goal_id: Text
    accepted: bool
    code: ErrorCode
    reason: Text


class Feedback(Message, frozen=True):
    """Progress of the running goal, every tick."""

    goal_id: Text
    t: float  # [s] simulated
    distance: float  # [m] ee to target (0 for grip)
    q: JointVector  # [rad] (6,)


class Result(Message, frozen=True):
    """The one terminal outcome of a goal."""

    goal_id: Text
    status: GoalStatus
    code: ErrorCode
    message: Text
    final_error: float  # [m] ee distance from the target at the end (0 for grip)
    duration: float  # [s] simulated, from acceptance to the end


class CancelRequest(Message, frozen=True):
    """Client to server: cancel a goal by id (only the client that sent it may)."""

    goal_id: Text
    client_id: Text = ""
    secret: Text = ""  # proves `client_id`


class CancelResponse(Message, frozen=True):
    """Server to client: ROS 2 cancel codes."""

    goal_id: Text
    code: CancelCode


class ResultRequest(Message, frozen=True):
    """Client to server: fetch a goal's result (late fetch)."""

    goal_id: Text


class ResultResponse(Message, frozen=True):
    """The result if the server still holds it; `known` false for an unknown or expired id."""

    goal_id: Text
    known: bool
    result: Result | None = None


class TaskCancelRequest(Message, frozen=True):
    """Anyone to the planner: stop the task (set any held brick down, then rest)."""

    reason: Text = ""


class TaskCancelResponse(Message, frozen=True):
    """The planner's answer: whether a task was running to cancel, and its state then."""

    accepted: bool
    state: Text


class LeaseRequest(Message, frozen=True):
    """Planner to robot: take, renew (take again) or give back the lease."""

    client_id: Text
    action: LeaseAction = LeaseAction.ACQUIRE
    secret: Text = ""  # proves `client_id`


class LeaseResponse(Message, frozen=True):
    """Whether the asker holds the lease now; `holder` is who does ("" for nobody)."""

    granted: bool
    holder: Text
    # [s] wall: the lease ends unless renewed within this (a day at most: a peer's 1e308
    # overflowed the renewal thread's wait)
    term: LeaseTerm = 0.0
    reason: Text = ""  # why not granted, when it is not someone else's
    grant: int = 0  # this robot's count of leases granted, this one included (0: none)
    instance: Text = ""  # the robot process that granted it (JointState.instance)


class ErrorReply(Message, frozen=True):
    """Answer to a request that could not be decoded."""

    message: Text


# every message type by its tag (its class name), the ones nested in others included
MESSAGE_TYPES: dict[str, type[msgspec.Struct]] = {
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
