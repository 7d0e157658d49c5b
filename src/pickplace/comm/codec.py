"""The versioned JSON encoding of messages, used where they cross a process boundary (Zenoh).

A packet is `{"v": 1, "type": <class name>, ...fields}`: msgspec writes and reads the message,
this module adds the version. `decode` checks the size, the version and the type itself,
then has msgspec check every field (presence, type, length, bounds, text size, and that
there is no other) against the message's Struct; anything wrong raises `MessageError` with
one line naming it, so a malformed packet becomes an error reply, never a crash. In process,
the bus passes the frozen message objects themselves; only `check` encodes a request there,
to hold it to the same rules.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Any, TypeVar

import msgspec
import numpy as np

from pickplace.comm.messages import MESSAGE_TYPES, MessageError, WorldRequest, WorldState
from pickplace.model.brick import Brick

VERSION = 1
MAX_BYTES = 65536  # larger packets are refused before parsing
MAX_BRICKS = 100  # bricks in one world: what the robot takes, so that it fits one message

M = TypeVar("M")

_VERSION_FIRST = b'{"v":%d,' % VERSION  # the head of every packet encoded here
_TAGGED = b'{"type":'  # how msgspec starts a message (a tagged Struct): its tag first
# msgspec's words for a value outside a Meta range (every range of a message is +-bound)
_RANGE = re.compile(r"Expected `float` [<>]=? (\S+)")
_INDEX = re.compile(r"\[\d+\]$")  # a vector's element at the end of a path
# The longest repr a float has (24 characters): where the robot reports a brick after moving
# it, every coordinate can take that many, so world sizes are bounded with it.
_LONGEST_FLOAT = -2.2250738585072014e-308


def _plain(value: Any) -> Any:
    """A numpy scalar (a float64 from the simulation) as the Python number it is; msgspec
    calls this for any value it cannot write itself."""
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"a {type(value).__name__} cannot be part of a message")


_ENCODER = msgspec.json.Encoder(enc_hook=_plain)
_MEMBERS = msgspec.json.Decoder(dict[str, msgspec.Raw])  # top-level members, left undecoded
# one decoder a message type, made once (any other Struct type gets one at each decode)
_DECODERS: Mapping[type, msgspec.json.Decoder[Any]] = MappingProxyType(
    {kind: msgspec.json.Decoder(kind) for kind in MESSAGE_TYPES.values()}
)


def encode(message: Any) -> bytes:
    """The message as versioned JSON bytes; MessageError if it cannot be one.

    A non-finite float is written as null (JSON has no NaN nor infinity), which every
    `decode` refuses; `check` refuses it before a request is sent.
    """
    try:
        body = _ENCODER.encode(message)
    except (TypeError, ValueError, msgspec.EncodeError) as exc:  # a value no message can hold
        raise MessageError(f"cannot encode {type(message).__name__}: {exc}") from None
    if not body.startswith(_TAGGED):
        raise MessageError(f"{type(message).__name__} is not a message")
    return _VERSION_FIRST + body[1:]


def decode(data: bytes, expected: type[M]) -> M:
    """Parse and validate `data` as a message of type `expected`, or raise MessageError."""
    name = expected.__name__
    if len(data) > MAX_BYTES:
        raise MessageError(f"packet of {len(data)} bytes exceeds {MAX_BYTES}")
    members = _members(data)
    version = _value(members.pop("v", None))
    if type(version) is not int or version != VERSION:  # not true, not 1.0
        raise MessageError(f"unsupported version {version!r}, expected {VERSION}")
    kind = _value(members.get("type"))
    if kind != name:
        raise MessageError(f"{name}: type {kind!r} is not {name}")
    body = _ENCODER.encode(members)  # the message as msgspec reads it: without the version
    decoder = _DECODERS.get(expected) or msgspec.json.Decoder(expected)
    try:
        return decoder.decode(body)
    except msgspec.ValidationError as exc:
        raise MessageError(_reason(str(exc), name)) from None
    except msgspec.DecodeError as exc:  # JSON msgspec wrote itself: a check of ours missed
        raise MessageError(f"{name}: not JSON: {exc}") from None
    except RecursionError:
        raise MessageError(f"{name}: nested too deeply") from None


def check(message: Any) -> None:
    """Make every check `decode` makes, on the message object itself; raise MessageError.

    For requests handed over in process: they meet the same rules as over Zenoh (field
    types, lengths, bounds, finiteness, text sizes) without crossing a process. The message
    is encoded and decoded, and what comes back must equal it field by field: a field that
    holds a value of another type than its own (a plain string for an enum, a list for a
    tuple) is refused too, where a peer would only ever see the encoded form.
    """
    kind = type(message)
    if not isinstance(message, msgspec.Struct):
        raise MessageError(f"{kind.__name__} is not a message")
    decoded = decode(encode(message), kind)
    for name in kind.__struct_fields__:
        sent, received = getattr(message, name), getattr(decoded, name)
        if sent != received:
            raise MessageError(f"{kind.__name__}.{name}: {sent!r} is read back as {received!r}")


def world_size_problem(names: Sequence[str]) -> str | None:
    """Why a world of bricks named `names` could not travel in one message (None if it can).

    A planner sends every brick to the robot in one WorldRequest and reads them back in one
    WorldState (then with full-precision positions and a held brick): there must be at most
    MAX_BRICKS, and both messages must fit in MAX_BYTES. Their size is the encoded size with
    every number at its longest, the longest client id a robot accepts and its secret.
    """
    # imported here: only this check needs them, and they bring hashlib, secrets and socket
    from pickplace.comm.credential import MAX_ID_LENGTH, SECRET_BYTES

    if len(names) > MAX_BRICKS:  # what the robot takes in one world
        return f"{len(names)} bricks, the robot takes at most {MAX_BRICKS}"
    w = _LONGEST_FLOAT
    worst = tuple(Brick(n, w, w, (w, w, w)) for n in names)
    longest = max(names, key=len, default="")
    request = WorldRequest(worst, "x" * MAX_ID_LENGTH, "0" * 2 * SECRET_BYTES)
    size = max(len(encode(request)), len(encode(WorldState(worst, held=longest))))
    if size <= MAX_BYTES:
        return None
    fit = int(len(names) * MAX_BYTES / size)
    return (
        f"{len(names)} bricks need a world message of up to {size} bytes, more than the "
        f"{MAX_BYTES} one message carries (about {fit} bricks with these names fit)"
    )


def _members(data: bytes) -> dict[str, msgspec.Raw]:
    """The packet's top-level members, their values still JSON text (checked to be UTF-8
    here: msgspec checks the encoding only of what it decodes, not of a `Raw` value)."""
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MessageError(f"not JSON: byte {exc.start} is not UTF-8") from None
    try:
        return _MEMBERS.decode(data)
    except msgspec.ValidationError:  # JSON, but not an object (a DecodeError too: first)
        raise MessageError("packet is not a JSON object") from None
    except msgspec.DecodeError as exc:  # bad UTF-8 or JSON
        raise MessageError(f"not JSON: {exc}") from None
    except RecursionError:  # nested deeper than the parser goes
        raise MessageError("not JSON: nested too deeply") from None


def _value(raw: msgspec.Raw | None) -> Any:
    """One member's value (None for a member that is not there)."""
    if raw is None:
        return None
    try:
        return msgspec.json.decode(raw)
    except msgspec.DecodeError as exc:
        raise MessageError(f"not JSON: {exc}") from None
    except RecursionError:
        raise MessageError("not JSON: nested too deeply") from None


def _reason(error: str, name: str) -> str:
    """msgspec's `Expected ... - at `$.q[0]`` as one line naming the field: `Type.q[0]:
    expected ...`, and a value outside a range as `Type.q: beyond +-bound`."""
    detail, _, path = error.partition(" - at `$")
    where = name + path.removesuffix("`")
    outside = _RANGE.fullmatch(detail)
    if outside:
        return f"{_INDEX.sub('', where)}: beyond +-{abs(float(outside[1])):g}"
    return f"{where}: {detail[:1].lower()}{detail[1:]}"
