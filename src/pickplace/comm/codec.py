"""The versioned JSON encoding of messages, used where they cross a process boundary (Zenoh).

`encode` writes `{"v": 1, "type": <class name>, ...fields}`; `decode` checks the size, the
version, the type, every field's presence, type, length and finiteness, and raises
`MessageError` for anything else: a malformed packet becomes an error reply, never a crash.
In process, the bus passes the frozen message objects themselves and nothing is encoded.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import types
import typing
from collections.abc import Callable
from typing import Any, TypeVar, Union

from pickplace.comm.messages import MAX_TEXT, MessageError

VERSION = 1
MAX_BYTES = 65536  # larger packets are refused before parsing

M = TypeVar("M")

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
    if isinstance(kind, type) and dataclasses.is_dataclass(kind):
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
    """The message as versioned JSON bytes; MessageError if it cannot be one (NaN, ...)."""
    try:
        body = _encoder(type(message))(message)
        return _ENCODER.encode({"v": VERSION, **body}).encode("utf-8")
    except (ValueError, TypeError, AttributeError) as exc:  # NaN, or a field of a wrong type
        raise MessageError(f"cannot encode {type(message).__name__}: {exc}") from None


def check(message: Any) -> None:
    """Make every check `decode` makes, on the message object itself; raise MessageError.

    For requests handed over in process: they meet the same rules as over Zenoh (field
    types, lengths, finiteness, text sizes) without being written as JSON.
    """
    kind = type(message)
    if not dataclasses.is_dataclass(kind):
        raise MessageError(f"{kind.__name__} is not a message")
    try:
        plain = _encoder(kind)(message)
    except (TypeError, AttributeError) as exc:  # e.g. an enum field holding a plain string
        raise MessageError(f"{kind.__name__}: {exc}") from None
    _from_json(plain, kind, kind.__name__)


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
    if isinstance(value, float):  # JSON gives float; a check in process may see numpy's
        if not math.isfinite(value):
            raise MessageError(f"{where}: not finite")
        return float(value)
    if type(value) is int:
        try:
            return float(value)
        except OverflowError:  # an integer beyond the float range
            raise MessageError(f"{where}: not finite") from None
    raise MessageError(f"{where}: expected a number, got {type(value).__name__}")


def _is_number(value: Any) -> bool:
    return isinstance(value, float | int) and not isinstance(value, bool)


def _decode_floats(value: Any, where: str) -> tuple[float, ...]:
    # (isinstance, not type: a numpy float checked in process is a float, as JSON would write it)
    if type(value) is not list or not all(_is_number(v) for v in value):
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
    if isinstance(kind, type) and dataclasses.is_dataclass(kind):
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
    messages = {o.__name__: _decoder(o) for o in members if isinstance(o, type)}
    single = _decoder(members[0]) if len(members) == 1 else None

    def decode_union(value: Any, where: str) -> Any:
        if value is None and optional:
            return None
        if single is not None:
            return single(value, where)
        chosen = messages.get(str(value.get("type"))) if isinstance(value, dict) else None
        if chosen is None:
            raise MessageError(f"{where}: expected an object of type {sorted(messages)}")
        return chosen(value, where)

    return decode_union


def _message_decoder(cls: type) -> Decoder:
    hints = typing.get_type_hints(cls)
    specs = []
    for f in dataclasses.fields(cls):
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        specs.append(
            (
                f.name,
                _decoder(hints[f.name]),
                required,
                f.metadata.get("length"),
                f.metadata.get("bound"),
            )
        )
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
        for name, field_decoder, required, length, bound in specs:
            if name not in value:
                if required:
                    raise MessageError(f"{where}.{name}: missing")
                continue
            decoded = field_decoder(value[name], f"{where}.{name}")
            if length is not None and decoded is not None and len(decoded) != length:
                raise MessageError(f"{where}.{name}: expected {length} values, got {len(decoded)}")
            if bound is not None and decoded is not None:
                values = decoded if isinstance(decoded, tuple) else (decoded,)
                if any(abs(x) > bound for x in values):
                    raise MessageError(f"{where}.{name}: beyond +-{bound:g}")
            kwargs[name] = decoded
        return cls(**kwargs)

    return decode_message
