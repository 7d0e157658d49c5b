"""Messages: the versioned JSON codec, fuzzed with hypothesis.

Whatever bytes arrive, `decode` either returns a valid message of the asked type or raises
MessageError (never another exception); valid messages round-trip exactly. Hypothesis runs
derandomized with a fixed number of examples, so every run tries the same inputs.
"""

from __future__ import annotations

import functools
import json
import math

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pickplace.comm.codec import (
    MAX_BRICKS,
    MAX_BYTES,
    VERSION,
    check,
    decode,
    encode,
    world_size_problem,
)
from pickplace.comm.messages import (
    MAX_TEXT,
    MESSAGE_TYPES,
    ActionName,
    Brick,
    CancelCode,
    ErrorCode,
    Feedback,
    GoalRequest,
    GoalStatus,
    GripAction,
    GripGoal,
    JointCommand,
    JointState,
    LeaseResponse,
    Message,
    MessageError,
    MoveToGoal,
    ReferenceMode,
    ResultResponse,
    TaskCancelRequest,
    WorldState,
    as_vector,
)
from pickplace.errors import PickPlaceError
from pickplace.model.reference_kind import ReferenceKind


class Tick(Message):
    """The smallest message: one float (the codec takes any Message of plain values)."""

    t: float  # [s]


FUZZ = settings(
    max_examples=200,
    derandomize=True,  # the same examples on every run
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
TYPES = list(MESSAGE_TYPES.values())
TYPE_IDS = list(MESSAGE_TYPES)
FIELD_NAMES = sorted({f.name for cls in TYPES for f in msgspec.structs.fields(cls)})
ENUMS = (ActionName, CancelCode, ErrorCode, GoalStatus, GripAction, ReferenceKind, ReferenceMode)
ENUM_VALUES = sorted({member.value for e in ENUMS for member in e})


# -- strategies ---------------------------------------------------------------------------


def _strategy(kind: msgspec.inspect.Type) -> st.SearchStrategy:
    """Valid values of one field type (finite floats within the field's bound if it has
    one, bounded strings, right lengths), read from the type and its msgspec Meta."""
    if isinstance(kind, msgspec.inspect.FloatType):
        if kind.ge is not None:
            return st.floats(min_value=kind.ge, max_value=kind.le)
        return st.floats(allow_nan=False, allow_infinity=False)
    if isinstance(kind, msgspec.inspect.BoolType):
        return st.booleans()
    if isinstance(kind, msgspec.inspect.IntType):
        return st.integers(min_value=-(2**63), max_value=2**63)
    if isinstance(kind, msgspec.inspect.StrType):
        return st.text(max_size=12)
    if isinstance(kind, msgspec.inspect.EnumType):
        return st.sampled_from(list(kind.cls))
    if isinstance(kind, msgspec.inspect.StructType):
        return valid_messages(kind.cls)
    if isinstance(kind, msgspec.inspect.NoneType):
        return st.none()
    if isinstance(kind, msgspec.inspect.UnionType):
        return st.one_of([_strategy(option) for option in kind.types])
    if isinstance(kind, msgspec.inspect.VarTupleType):
        item = _strategy(kind.item_type)
        if kind.min_length is not None and kind.min_length == kind.max_length:
            return st.tuples(*[item] * kind.min_length)
        return st.lists(item, max_size=3).map(tuple)
    raise AssertionError(f"no strategy for {kind!r}")


@functools.cache
def valid_messages(cls: type) -> st.SearchStrategy:
    """Messages of `cls` with every field drawn valid."""
    fields = msgspec.inspect.type_info(cls).fields
    return st.builds(cls, **{f.name: _strategy(f.type) for f in fields})


def _json_text(value) -> str:
    """JSON text for `value`, writing inf as 1e999 and NaN as NaN (json.dumps cannot)."""
    if isinstance(value, float):
        if math.isnan(value):
            return "NaN"
        if math.isinf(value):
            return "1e999" if value > 0 else "-1e999"
        return repr(value)
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)}: {_json_text(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(_json_text(v) for v in value) + "]"
    return json.dumps(value)


_keys = st.sampled_from([*FIELD_NAMES, "type", "v"]) | st.text(max_size=4)
_scalars = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.integers(min_value=10**300, max_value=10**400)  # beyond the float range
    | st.floats()  # NaN and +-inf included
    | st.text(max_size=8)
    | st.sampled_from(TYPE_IDS)  # nested messages need their type names
    | st.sampled_from(ENUM_VALUES)
)
json_values = st.recursive(
    _scalars,
    lambda children: (
        st.lists(children, max_size=6)
        | st.lists(st.floats() | st.integers(), min_size=3, max_size=6)  # vector-like
        | st.dictionaries(_keys, children, max_size=4)
    ),
    max_leaves=12,
)


# -- fuzz ---------------------------------------------------------------------------------

any_valid_message = st.one_of([valid_messages(cls) for cls in TYPES])
# Each example is decoded as every message type: generating inputs is the slow part.


def decode_or_refuse(packet: bytes, cls: type):
    """decode(packet, cls), or None when it raised MessageError (any other exception fails)."""
    try:
        message = decode(packet, cls)
    except MessageError:
        return None
    assert isinstance(message, cls)
    return message


@FUZZ
@given(data=st.binary(max_size=256))
def test_random_bytes_raise_only_message_error(data: bytes) -> None:
    for cls in TYPES:
        decode_or_refuse(data, cls)


@pytest.mark.parametrize(
    ("packet", "cls"),
    [
        (b'{"v": 1, "type": "\xff"}', TaskCancelRequest),  # in the type
        (b'{"v": 1, "type": "TaskCancelRequest", "reason": "\xff"}', TaskCancelRequest),
        (b'{"v": 1, "type": "LeaseResponse", "granted": true, "holder": "\xc3"}', LeaseResponse),
        (b'{"v": 1, "type": "TaskCancelRequest", "\xff": 1}', TaskCancelRequest),  # a key
        (b'{"v": 1, "type": "WorldState", "bricks": [{"name": "\xe2\x82"}]}', WorldState),
    ],
    ids=["type", "field", "held text", "key", "nested"],
)
def test_bytes_that_are_not_utf8_raise_message_error(packet: bytes, cls: type) -> None:
    """JSON is UTF-8 text: one bad byte anywhere is a malformed packet, not a crash."""
    with pytest.raises(MessageError, match="UTF-8"):
        decode(packet, cls)


@FUZZ
@given(value=json_values)
def test_random_json_values_raise_only_message_error(value) -> None:
    packet = _json_text(value).encode()
    for cls in TYPES:
        decode_or_refuse(packet, cls)


@FUZZ
@given(body=st.dictionaries(_keys, json_values, max_size=5))
def test_random_fields_decode_to_a_valid_message_or_raise_message_error(body) -> None:
    """{"v": 1, "type": T, ...random fields} for every T."""
    fields = _json_text({k: v for k, v in body.items() if k not in ("v", "type")})[1:]
    for cls in TYPES:
        head = f'{{"v": {VERSION}, "type": "{cls.__name__}"' + (", " if len(fields) > 1 else "")
        packet = (head + fields).encode()
        message = decode_or_refuse(packet, cls)
        if message is not None:
            assert decode(encode(message), cls) == message


@FUZZ
@given(message=any_valid_message)
def test_valid_messages_round_trip(message) -> None:
    cls = type(message)
    packet = encode(message)
    assert decode(packet, cls) == message
    body = json.loads(packet)
    assert body["v"] == VERSION and body["type"] == cls.__name__


@FUZZ
@given(data=st.data())
def test_a_valid_message_with_one_field_corrupted_is_valid_or_refused(data) -> None:
    """One field of a valid message replaced by a random JSON value."""
    message = data.draw(any_valid_message)
    cls = type(message)
    body = json.loads(encode(message))
    name = data.draw(st.sampled_from([f.name for f in msgspec.structs.fields(cls)]))
    body[name] = data.draw(json_values)
    decoded = decode_or_refuse(_json_text(body).encode(), cls)
    if decoded is not None:
        assert decode(encode(decoded), cls) == decoded


# -- specific packets ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [("t", 1e300), ("q", 1e308), ("qd", -2e4), ("q_ref", 1001.0), ("tau", 1e7)],
)
def test_a_joint_state_beyond_any_arm_is_refused_as_it_is_decoded(field: str, value) -> None:
    """A peer's well-formed but absurd joint state (finite, yet 1e308) is refused at the
    boundary, naming the field and its bound, rather than reaching figures and recordings
    (where 1e308 overflows); values at the bounds pass."""
    zero = (0.0,) * 6
    body = json.loads(encode(JointState(0.0, zero, zero, zero, zero, (False,) * 6)))
    body[field] = value if field == "t" else [value] + [0.0] * 5
    with pytest.raises(MessageError, match=rf"JointState\.{field}: beyond \+-"):
        decode(json.dumps(body).encode(), JointState)
    edge = {"t": 1e9, "q": 1e3, "qd": -1e4, "q_ref": -1e3, "tau": 1e6}[field]
    body[field] = edge if field == "t" else [edge] + [0.0] * 5
    decoded = decode(json.dumps(body).encode(), JointState)
    assert getattr(decoded, field) == (edge if field == "t" else (edge, *zero[1:]))  # exactly


def test_message_error_is_the_project_error() -> None:
    assert issubclass(MessageError, PickPlaceError)


def test_the_encoding_is_versioned_json() -> None:
    body = json.loads(encode(Tick(1.5)))
    assert body == {"v": 1, "type": "Tick", "t": 1.5}


@pytest.mark.parametrize(
    "packet",
    [
        b'{"v": 1, "type": "Tick", "t": 1e999}',
        b'{"v": 1, "type": "Tick", "t": -1e999}',
        b'{"v": 1, "type": "Tick", "t": NaN}',
        b'{"v": 1, "type": "Tick", "t": Infinity}',
        b'{"v": 1, "type": "Tick", "t": 1' + b"0" * 400 + b"}",  # an int beyond the float range
        b'{"v": 1, "type": "Tick", "t": 1' + b"0" * 5000 + b"}",  # past Python's int digits limit
        b'{"v": 1, "type": "Tick", "t": "1"}',
        b'{"v": 1, "type": "Tick", "t": true}',
        b'{"v": 1, "type": "Tick"}',
        b'{"v": 1, "type": "Tick", "t": 1, "extra": 2}',
        b'{"v": 1, "type": "Feedback", "t": 1}',
        b'{"v": 2, "type": "Tick", "t": 1}',
        b'{"v": true, "type": "Tick", "t": 1}',
        b'{"v": 1.0, "type": "Tick", "t": 1}',
        b'{"type": "Tick", "t": 1}',
        b"[1, 2]",
        b'"Tick"',
        b"",
        b"\xff\xfe\x00",
        b"[" * 60000,  # nesting deeper than the parser's recursion limit, under MAX_BYTES
    ],
)
def test_bad_clock_packets_raise_message_error(packet: bytes) -> None:
    with pytest.raises(MessageError):
        decode(packet, Tick)


def feedback_packet(q: str) -> bytes:
    head = '{"v": 1, "type": "Feedback", "goal_id": "g", "t": 1, "distance": 0, "q": '
    return (head + q + "}").encode()


@pytest.mark.parametrize(
    "q",
    [
        "[0, 0, 0, 0, 0]",
        "[0, 0, 0, 0, 0, 0, 0]",
        "[0, 0, 0, 0, 0, NaN]",
        "[0, 0, 0, 0, 0, 1e999]",
        "[0, 0, 0, 0, 0, 1" + "0" * 400 + "]",
        "[0, 0, 0, 0, 0, true]",
        "[0, 0, 0, 0, 0, null]",
        '"000000"',
        "{}",
    ],
)
def test_bad_vectors_raise_message_error(q: str) -> None:
    with pytest.raises(MessageError):
        decode(feedback_packet(q), Feedback)
    assert decode(feedback_packet("[0, 1, 2, 3, 4, 5.5]"), Feedback).q == (0, 1, 2, 3, 4, 5.5)


def test_oversized_packets_raise_message_error() -> None:
    packet = encode(Tick(2.0))
    padded = packet[:-1] + b" " * (MAX_BYTES - len(packet)) + b"}"
    assert len(padded) == MAX_BYTES
    assert decode(padded, Tick) == Tick(2.0)  # exactly the limit is fine
    with pytest.raises(MessageError, match="exceeds"):
        decode(padded[:-1] + b" }", Tick)
    with pytest.raises(MessageError):
        decode(b" " * (10 * MAX_BYTES), Tick)


def test_strings_longer_than_max_text_are_refused() -> None:
    longest = Brick("b" * MAX_TEXT, 0.04, 0.0, (0.3, 0.0, 0.02))
    assert decode(encode(longest), Brick) == longest
    with pytest.raises(MessageError):
        decode(encode(Brick("b" * (MAX_TEXT + 1), 0.04, 0.0, (0.3, 0.0, 0.02))), Brick)


def test_the_goal_union_is_chosen_by_type_name() -> None:
    move = GoalRequest("g", "c", MoveToGoal(0.01, 5.0, position=(0.4, 0.0, 0.05)))
    grip = GoalRequest("g", "c", GripGoal(GripAction.CLOSE))
    assert decode(encode(move), GoalRequest) == move
    assert decode(encode(grip), GoalRequest) == grip
    body = json.loads(encode(grip))
    body["goal"]["type"] = "Tick"
    with pytest.raises(MessageError):
        decode(json.dumps(body).encode(), GoalRequest)


def test_defaults_and_optional_fields() -> None:
    goal = decode(
        b'{"v": 1, "type": "MoveToGoal", "tolerance": 0.01, "timeout": 2, "position": null}',
        MoveToGoal,
    )
    assert goal.position is None and goal.pose is None and goal.yaw == 0.0
    empty = decode(
        b'{"v": 1, "type": "ResultResponse", "goal_id": "x", "known": false}', ResultResponse
    )
    assert empty.result is None
    world = decode(encode(WorldState((Brick("a", 0.04, 0.1, (0.3, 0.0, 0.02)),))), WorldState)
    assert world.held == "" and world.bricks[0].name == "a"


def test_decode_checks_the_expected_type() -> None:
    with pytest.raises(MessageError, match="is not JointState"):
        decode(encode(Tick(1.0)), JointState)


def test_as_vector_validates() -> None:
    assert as_vector([1, 2, 3], 3) == (1.0, 2.0, 3.0)
    for bad in ([1, 2], [1, 2, math.nan], [1, 2, math.inf], [[1, 2, 3]] * 2):
        with pytest.raises(MessageError):
            as_vector(bad, 3)


def test_messages_are_frozen() -> None:
    state = decode(encode(Feedback("g", 1.0, 0.0, (0.0,) * 6)), Feedback)
    with pytest.raises(AttributeError, match="immutable"):
        state.t = 2.0  # type: ignore[misc]


# -- in process: check, numpy scalars; the world's size ---------------------------------


ZERO = (0.0,) * 6


@pytest.mark.parametrize(
    ("message", "reason"),
    [
        (JointCommand("move", ReferenceKind.STEP, ZERO), r"JointCommand\.mode: 'move' is read"),
        (MoveToGoal(0.01, 5.0, position=[0.4, 0.0, 0.05]), r"MoveToGoal\.position: \[0\.4"),
        (MoveToGoal(0.01, math.nan, position=(0.4, 0.0, 0.05)), r"MoveToGoal\.timeout: "),
        (Feedback("g", 1.0, 0.0, (0.0,) * 5), r"Feedback\.q: expected `array` of length >= 6"),
        ({"t": 1.0}, "dict is not a message"),
    ],
    ids=["plain-enum-value", "list-for-tuple", "nan", "short-vector", "not-a-message"],
)
def test_check_refuses_what_decode_would_and_a_field_of_another_type(message, reason) -> None:
    """In process a request is checked as if it had crossed the wire, and it must come back
    equal: an enum field holding its plain value, or a list where a tuple belongs, would
    reach the handler as no peer's request could."""
    with pytest.raises(MessageError, match=reason):
        check(message)


def test_check_passes_valid_messages_of_any_message_type() -> None:
    check(JointCommand(ReferenceMode.MOVE, ReferenceKind.STEP, ZERO))
    check(Tick(1.0))  # a test's own message type, as any Message


def test_numpy_scalars_travel_as_plain_numbers_and_arrays_not_at_all() -> None:
    feedback = Feedback("g", np.float64(1.5), np.float64(0.25), (0.0,) * 6)  # type: ignore[arg-type]
    assert decode(encode(feedback), Feedback) == Feedback("g", 1.5, 0.25, (0.0,) * 6)
    with pytest.raises(MessageError, match="cannot encode Feedback"):
        encode(Feedback("g", 1.0, 0.0, np.zeros(6)))  # type: ignore[arg-type]


def test_world_size_problem_names_the_limit_a_world_breaks() -> None:
    assert world_size_problem([f"b{i}" for i in range(MAX_BRICKS)]) is None
    assert world_size_problem([f"b{i}" for i in range(MAX_BRICKS + 1)]) == (
        f"{MAX_BRICKS + 1} bricks, the robot takes at most {MAX_BRICKS}"
    )
    long_names = [f"b{i}".rjust(MAX_TEXT, "x") for i in range(MAX_BRICKS)]
    problem = world_size_problem(long_names)
    assert problem is not None and problem.startswith(f"{MAX_BRICKS} bricks need a world message")
    assert f"more than the {MAX_BYTES} one message carries" in problem
