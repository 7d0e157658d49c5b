"""A small CDR encoder (little endian, plain CDR as ROS 2 writes it) for the recording's types.

Why not rosbags' serializer: the MCAP writer's docstring (`pickplace.recording.mcap_file`)
gives the measured reason. The tests check these bytes against rosbags' serializer and
decode them with an independent reader.

Alignment is relative to the start of the payload (after the 4-byte encapsulation header);
a primitive of size n sits at a multiple of n, as CDR requires.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

CDR_LE_HEADER = b"\x00\x01\x00\x00"  # encapsulation: CDR, little endian, no options
_U32 = struct.Struct("<I")
_I32 = struct.Struct("<i")
_TIME = struct.Struct("<iI")


class CdrWriter:
    """Appends CDR fields to a buffer; `data()` is the serialized message."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def _align(self, size: int) -> None:
        pad = -len(self.buf) % size
        if pad:
            self.buf += bytes(pad)

    def uint32(self, value: int) -> None:
        """An unsigned 32-bit integer."""
        self._align(4)
        self.buf += _U32.pack(value)

    def int32(self, value: int) -> None:
        """A signed 32-bit integer."""
        self._align(4)
        self.buf += _I32.pack(value)

    def boolean(self, value: bool) -> None:
        """A bool (one byte)."""
        self.buf.append(1 if value else 0)

    def float64s(self, values: Sequence[float]) -> int:
        """Consecutive float64 fields (a struct of doubles or a fixed array); their offset."""
        if len(values):
            self._align(8)
        offset = len(self.buf)
        if len(values):
            self.buf += struct.pack(f"<{len(values)}d", *values)
        return offset

    def float32s(self, values: Sequence[float]) -> None:
        """Consecutive float32 fields."""
        if len(values):
            self._align(4)
            self.buf += struct.pack(f"<{len(values)}f", *values)

    def float64_sequence(self, values: Sequence[float]) -> int:
        """float64[]: a count, then the values; the values' offset."""
        self.uint32(len(values))
        return self.float64s(values)

    def uint8_sequence(self, data: bytes) -> None:
        """uint8[]: a count, then the bytes."""
        self.uint32(len(data))
        self.buf += data

    def string(self, text: str) -> None:
        """A string: its length with the terminating NUL, the UTF-8 bytes, the NUL."""
        raw = text.encode("utf-8")
        self.uint32(len(raw) + 1)
        self.buf += raw
        self.buf.append(0)

    def strings(self, texts: Sequence[str]) -> None:
        """string[]: a count, then each string."""
        self.uint32(len(texts))
        for text in texts:
            self.string(text)

    def time(self, ns: int) -> int:
        """builtin_interfaces/Time (or Duration) from [ns]: int32 sec, uint32 nanosec; its
        offset."""
        self._align(4)
        offset = len(self.buf)
        self.buf += _TIME.pack(ns // 1_000_000_000, ns % 1_000_000_000)
        return offset

    def header(self, ns: int, frame_id: str) -> int:
        """std_msgs/Header: stamp [ns], frame_id; the stamp's offset."""
        offset = self.time(ns)
        self.string(frame_id)
        return offset

    def data(self) -> bytes:
        """The serialized message, encapsulation header first."""
        return CDR_LE_HEADER + bytes(self.buf)


class CdrTemplate:
    """A message of fixed layout serialized once; `fill` writes only what changes.

    `stamps` are the payload offsets of its stamps, `doubles` (offset, count) of each group
    of consecutive doubles, as CdrWriter returns them; the encapsulation header is accounted
    for here.
    """

    def __init__(
        self, writer: CdrWriter, stamps: Sequence[int], doubles: Sequence[tuple[int, int]]
    ) -> None:
        head = len(CDR_LE_HEADER)
        self._data = writer.data()
        self._stamps = [head + o for o in stamps]
        self._doubles = [(head + o, struct.Struct(f"<{n}d").pack_into) for o, n in doubles]

    def fill(self, ns: int, values: Sequence[Sequence[float]]) -> bytes:
        """The message stamped `ns` [ns] everywhere, with `values[i]` at double group i."""
        buf = bytearray(self._data)
        sec, nsec = divmod(ns, 1_000_000_000)
        pack_time = _TIME.pack_into
        for offset in self._stamps:
            pack_time(buf, offset, sec, nsec)
        for (offset, pack), group in zip(self._doubles, values, strict=True):
            pack(buf, offset, *group)
        return bytes(buf)
