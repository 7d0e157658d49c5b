"""Typed, immutable messages between the nodes, and their versioned JSON encoding.

Every message is a frozen dataclass whose fields are plain values (float, int, bool, str,
enums, tuples of floats, nested messages), so a message never shares a mutable array.
`encode` writes `{"v": 1, "type": <class name>, ...fields}`; `decode` checks the size, the
version, the type, every field's presence, type, length and finiteness, and raises
`MessageError` for anything else: a malformed packet becomes an error reply, never a crash.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar, Union

import numpy as np

from pickplace.errors import PickPlaceError
from pickplace.reference import ReferenceKind

VERSION = 1
MAX_BYTES = 65536  # larger packets are refused before parsing
MAX_TEXT = 1024  # [characters] longest string field

M = TypeVar("M")


class MessageError(PickPlaceError):
    """A packet that is not a valid message of the expected type."""


def vector(length: int) -> Any:
    """Field metadata for a tuple of `length` finite floats."""
    return field(metadata={"length": length})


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
    NOT_ALIVE = "not_alive"  # the client holds no liveliness token


class CancelCode(enum.Enum):
    """Answer to a cancel request (ROS 2 action_msgs/CancelGoal)."""

    ERROR_NONE = "error_none"
    REJECTED = "rejected"  # ROS 2 ERROR_REJECTED: the goal is not the asker's to cancel
    UNKNOWN_GOAL_ID = "unknown_goal_id"
    GOAL_TERMINATED = "goal_terminated"


class LeaseAction(enum.Enum):
    """What a planner asks of the robot's lease."""

    ACQUIRE = "acquire"
    RELEASE = "release"


# -- robot topics -------------------------------------------------------------------------


@dataclass(frozen=True)
class JointState:
    """Published by the robot every tick."""

    t: float  # [s] simulated time
    q: tuple[float, ...] = vector(6)  # [rad]
    qd: tuple[float, ...] = vector(6)  # [rad/s]
    q_ref: tuple[float, ...] = vector(6)  # [rad] the controller's reference this tick
    tau: tuple[float, ...] = vector(6)  # [N m] torque commanded over the tick that ended
    saturated: tuple[bool, ...] = vector(6)  # joints clipped during that tick
    held: str = ""  # name of the brick in the gripper, "" for none
    grip_seq: int = 0  # sequence number of the last gripper command carried out


@dataclass(frozen=True)
class Clock:
    """Simulated time, published by the robot every tick."""

    t: float  # [s]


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
class Brick:
    """A cube on the table or in the gripper."""

    name: str
    size: float  # [m] edge
    yaw: float  # [rad] about z
    position: tuple[float, ...] = vector(3)  # [m] centre in the base frame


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
    """Planner to robot: take or give back the lease (one planner at a time)."""

    client_id: str
    action: LeaseAction = LeaseAction.ACQUIRE


@dataclass(frozen=True)
class LeaseResponse:
    """Whether the asker holds the lease now; `holder` is who does ("" for nobody)."""

    granted: bool
    holder: str


@dataclass(frozen=True)
class ErrorReply:
    """Answer to a request that could not be decoded."""

    message: str


MESSAGE_TYPES: dict[str, type] = {
    cls.__name__: cls
    for cls in (
        JointState,
        Clock,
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

# -- encoding -----------------------------------------------------------------------------


Encoder = Callable[[Any], Any]  # field value -> plain JSON value
_ENCODERS: dict[Any, Encoder] = {}


def _identity(value: Any) -> Any:
    return value


def _encoder(kind: Any) -> Encoder:
    """The encoder of one field type, built once per type and cached (encoding is hot)."""
    if kind not in _ENCODERS:
        _ENCODERS[kind] = _build_encoder(kind)
    return _ENCODERS[kind]


def _build_encoder(kind: Any) -> Encoder:
    if kind in (float, int, str, bool):
        return _identity
    origin = typing.get_origin(kind)
    if origin in (Union, types.UnionType):
        members = [o for o in typing.get_args(kind) if o is not type(None)]
        if len(members) == 1:
            inner = _encoder(members[0])
        else:  # several message types: dispatch on the value's own type

            def inner(value: Any) -> Any:
                return _encoder(type(value))(value)

        return lambda value: None if value is None else inner(value)
    if dataclasses.is_dataclass(kind):
        return _message_encoder(kind)
    if isinstance(kind, type) and issubclass(kind, enum.Enum):
        return lambda value: value.value
    if origin is tuple:
        item = typing.get_args(kind)[0]
        if item in (float, int, str, bool):
            return list
        item_encoder = _encoder(item)
        return lambda value: [item_encoder(v) for v in value]
    raise TypeError(f"unsupported message field type {kind!r}")


def _message_encoder(cls: type) -> Encoder:
    hints = typing.get_type_hints(cls)
    fields = [(f.name, _encoder(hints[f.name])) for f in dataclasses.fields(cls)]
    type_name = cls.__name__

    def encode_message(value: Any) -> dict:
        body = {"type": type_name}
        for name, field_encoder in fields:
            body[name] = field_encoder(getattr(value, name))
        return body

    return encode_message


def _reject_constant(name: str) -> Any:
    raise MessageError(f"non-finite number {name}")


# built once: json.dumps and json.loads with options build a new coder on every call
_ENCODER = json.JSONEncoder(allow_nan=False)
_DECODER = json.JSONDecoder(parse_constant=_reject_constant)


def encode(message: Any) -> bytes:
    """The message as versioned JSON bytes."""
    return _ENCODER.encode({"v": VERSION, **_encoder(type(message))(message)}).encode("utf-8")


def decode(data: bytes, expected: type[M]) -> M:
    """Parse and validate `data` as a message of type `expected`, or raise MessageError."""
    if len(data) > MAX_BYTES:
        raise MessageError(f"packet of {len(data)} bytes exceeds {MAX_BYTES}")
    try:
        raw = _DECODER.decode(data.decode("utf-8"))
    except (ValueError, RecursionError) as exc:  # ValueError: bad UTF-8 or JSON, or an integer
        raise MessageError(f"not JSON: {exc}") from None  # past Python's digit limit
    if not isinstance(raw, dict):
        raise MessageError("packet is not a JSON object")
    if type(raw.get("v")) is not int or raw["v"] != VERSION:  # not true, not 1.0
        raise MessageError(f"unsupported version {raw.get('v')!r}, expected {VERSION}")
    body = {k: v for k, v in raw.items() if k != "v"}
    return _from_json(body, expected, expected.__name__)


Decoder = Callable[[Any, str], Any]  # (json value, where) -> field value; raises MessageError
_DECODERS: dict[Any, Decoder] = {}


def _from_json(value: Any, kind: Any, where: str) -> Any:
    return _decoder(kind)(value, where)


def _decoder(kind: Any) -> Decoder:
    """The decoder of one field type, built once per type and cached (decoding is hot)."""
    if kind not in _DECODERS:
        _DECODERS[kind] = _build_decoder(kind)
    return _DECODERS[kind]


def _decode_float(value: Any, where: str) -> float:
    if type(value) is float:
        if not math.isfinite(value):
            raise MessageError(f"{where}: not finite")
        return value
    if type(value) is int:
        try:
            return float(value)
        except OverflowError:  # an integer beyond the float range
            raise MessageError(f"{where}: not finite") from None
    raise MessageError(f"{where}: expected a number, got {type(value).__name__}")


def _decode_floats(value: Any, where: str) -> tuple[float, ...]:
    if type(value) is not list or not all(type(v) in (float, int) for v in value):
        raise MessageError(f"{where}: expected a list of numbers")
    try:
        floats = tuple(map(float, value))
    except OverflowError:  # an integer beyond the float range
        raise MessageError(f"{where}: not finite") from None
    if not all(map(math.isfinite, floats)):
        raise MessageError(f"{where}: not finite")
    return floats


def _decode_int(value: Any, where: str) -> int:
    if type(value) is not int:
        raise MessageError(f"{where}: expected an integer")
    return value


def _decode_bool(value: Any, where: str) -> bool:
    if type(value) is not bool:
        raise MessageError(f"{where}: expected true or false")
    return value


def _decode_str(value: Any, where: str) -> str:
    if type(value) is not str or len(value) > MAX_TEXT:
        raise MessageError(f"{where}: expected a string of at most {MAX_TEXT} characters")
    return value


_SCALARS: dict[Any, Decoder] = {
    float: _decode_float,
    int: _decode_int,
    bool: _decode_bool,
    str: _decode_str,
}


def _build_decoder(kind: Any) -> Decoder:
    if kind in _SCALARS:
        return _SCALARS[kind]
    origin = typing.get_origin(kind)
    if origin in (Union, types.UnionType):
        return _union_decoder(typing.get_args(kind))
    if dataclasses.is_dataclass(kind):
        return _message_decoder(kind)
    if isinstance(kind, type) and issubclass(kind, enum.Enum):
        by_value = {member.value: member for member in kind}

        def decode_enum(value: Any, where: str) -> Any:
            member = by_value.get(value) if isinstance(value, str) else None
            if member is None:
                raise MessageError(f"{where}: {value!r} is not one of {sorted(by_value)}")
            return member

        return decode_enum
    if origin is tuple:
        item = typing.get_args(kind)[0]
        if item is float:
            return _decode_floats
        inner = _decoder(item)

        def decode_tuple(value: Any, where: str) -> tuple:
            if type(value) is not list:
                raise MessageError(f"{where}: expected a list")
            return tuple(inner(v, f"{where}[{i}]") for i, v in enumerate(value))

        return decode_tuple
    raise TypeError(f"unsupported message field type {kind!r}")


def _union_decoder(options: tuple[Any, ...]) -> Decoder:
    optional = type(None) in options
    members = [o for o in options if o is not type(None)]
    messages = {o.__name__: _decoder(o) for o in members if dataclasses.is_dataclass(o)}
    single = _decoder(members[0]) if len(members) == 1 else None

    def decode_union(value: Any, where: str) -> Any:
        if value is None and optional:
            return None
        if single is not None:
            return single(value, where)
        chosen = messages.get(value.get("type")) if isinstance(value, dict) else None
        if chosen is None:
            raise MessageError(f"{where}: expected an object of type {sorted(messages)}")
        return chosen(value, where)

    return decode_union


def _message_decoder(cls: type) -> Decoder:
    hints = typing.get_type_hints(cls)
    specs = []
    for f in dataclasses.fields(cls):
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        specs.append((f.name, _decoder(hints[f.name]), required, f.metadata.get("length")))
    allowed = {name for name, *_ in specs} | {"type"}
    type_name = cls.__name__

    def decode_message(value: Any, where: str) -> Any:
        if type(value) is not dict:
            raise MessageError(f"{where}: expected an object")
        if value.get("type") != type_name:
            raise MessageError(f"{where}: type {value.get('type')!r} is not {type_name}")
        if len(value) > len(allowed) or not allowed.issuperset(value):
            raise MessageError(f"{where}: unknown field(s) {sorted(set(value) - allowed)}")
        kwargs = {}
        for name, field_decoder, required, length in specs:
            if name not in value:
                if required:
                    raise MessageError(f"{where}.{name}: missing")
                continue
            decoded = field_decoder(value[name], f"{where}.{name}")
            if length is not None and decoded is not None and len(decoded) != length:
                raise MessageError(f"{where}.{name}: expected {length} values, got {len(decoded)}")
            kwargs[name] = decoded
        return cls(**kwargs)

    return decode_message
