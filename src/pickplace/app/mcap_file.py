"""A minimal MCAP writer (format version 0): chunked, indexed, with a summary section.

Why our own: rosbags' and the mcap package's writers cost 7-12 us a message in Python, and
rosbags' import alone 0.1 s; the recording writes four messages a tick and may add at most
15 % to a run. This one appends each message to an uncompressed chunk (about 1 us), and
writes what readers need to seek: per chunk the message indexes, and at the end a summary
(schemas, channels, statistics, chunk indexes) with summary offsets and the footer. Every
CRC the format has is computed (each chunk's records, the data section, the summary), so a
reader can tell a damaged file from a good one. The tests read the files with the mcap
package's reader (checking the CRCs) and rosbags' MCAP reader.

Layout: magic, Header, Schemas, Channels, [Chunk, Message Indexes]..., Data End, summary
(Schemas, Channels, Statistics, Chunk Indexes), Summary Offsets, Footer, magic.
The file is written under a hidden temporary name beside `path` and renamed into place by
`close()`, so `path` is either absent or complete.
"""

from __future__ import annotations

import os
import struct
import tempfile
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

MAGIC = b"\x89MCAP0\r\n"
CHUNK_SIZE = 1 << 20  # [bytes] of messages per chunk


class Op:
    """MCAP record opcodes."""

    HEADER = 0x01
    FOOTER = 0x02
    SCHEMA = 0x03
    CHANNEL = 0x04
    MESSAGE = 0x05
    CHUNK = 0x06
    MESSAGE_INDEX = 0x07
    CHUNK_INDEX = 0x08
    STATISTICS = 0x0B
    SUMMARY_OFFSET = 0x0E
    DATA_END = 0x0F


_RECORD = struct.Struct("<BQ")  # opcode, content length
_MESSAGE = struct.Struct("<BQHIQQ")  # record head, channel id, sequence, log and publish time
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")


def _string(text: str) -> bytes:
    raw = text.encode("utf-8")
    return _U32.pack(len(raw)) + raw


def _map(entries: bytes) -> bytes:
    return _U32.pack(len(entries)) + entries


def _record(op: int, content: bytes) -> bytes:
    return _RECORD.pack(op, len(content)) + content


@dataclass(frozen=True)
class ChannelInfo:
    """One channel: its id, topic and the id of its schema."""

    id: int
    topic: str
    schema_id: int


class McapFile:
    """An MCAP file being written; `close()` finishes it. One thread at a time."""

    def __init__(self, path: Path, profile: str, library: str) -> None:
        self.path = path
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        self._tmp = Path(tmp)
        self._out = os.fdopen(fd, "wb")
        self._schemas: list[bytes] = []  # Schema records, for the summary
        self._channels: list[bytes] = []
        self._chunk = bytearray()
        self._chunk_index: dict[int, list[tuple[int, int]]] = {}
        self._chunk_start = self._chunk_end = 0  # [ns] log times of the open chunk
        self._chunk_indexes: list[bytes] = []
        self._counts: dict[int, int] = {}
        self._start = self._end = 0  # [ns] log times of the whole file
        self._sequence = 0
        self._closed = False
        self._data_crc = 0  # CRC-32 of the data section written so far
        self._write(MAGIC + _record(Op.HEADER, _string(profile) + _string(library)))

    def _write(self, data: bytes) -> None:
        """Append to the data section (its CRC follows)."""
        self._out.write(data)
        self._data_crc = zlib.crc32(data, self._data_crc)

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Register a schema (e.g. a ros2msg definition); its id (1, 2, ...)."""
        schema_id = len(self._schemas) + 1
        content = _U16.pack(schema_id) + _string(name) + _string(encoding)
        record = _record(Op.SCHEMA, content + _U32.pack(len(data)) + data)
        self._schemas.append(record)
        self._write(record)
        return schema_id

    def add_channel(
        self, topic: str, schema_id: int, encoding: str, metadata: Mapping[str, str] | None = None
    ) -> int:
        """Register a channel of messages in `encoding` (e.g. "cdr"); its id (0, 1, ...)."""
        channel_id = len(self._channels)
        entries = b"".join(_string(k) + _string(v) for k, v in (metadata or {}).items())
        content = _U16.pack(channel_id) + _U16.pack(schema_id) + _string(topic)
        record = _record(Op.CHANNEL, content + _string(encoding) + _map(entries))
        self._channels.append(record)
        self._counts[channel_id] = 0
        self._write(record)
        return channel_id

    def write(self, channel_id: int, log_time: int, data: bytes) -> None:
        """One message at `log_time` [ns] (also its publish time). About 1 us: it runs
        four times a tick."""
        chunk = self._chunk
        offset = len(chunk)
        if not offset:
            self._chunk_start = self._chunk_end = log_time
        elif log_time < self._chunk_start:
            self._chunk_start = log_time
        elif log_time > self._chunk_end:
            self._chunk_end = log_time
        index = self._chunk_index.get(channel_id)
        if index is None:
            index = self._chunk_index[channel_id] = []
        index.append((log_time, offset))
        self._sequence += 1
        chunk += _MESSAGE.pack(
            Op.MESSAGE, 22 + len(data), channel_id, self._sequence, log_time, log_time
        )
        chunk += data
        self._counts[channel_id] += 1
        if offset >= CHUNK_SIZE:
            self._flush_chunk()

    def _flush_chunk(self) -> None:
        if not self._chunk:
            return
        records = bytes(self._chunk)
        if not self._chunk_indexes:
            self._start, self._end = self._chunk_start, self._chunk_end
        self._start = min(self._start, self._chunk_start)
        self._end = max(self._end, self._chunk_end)
        crc = zlib.crc32(records)
        head = struct.pack("<QQQI", self._chunk_start, self._chunk_end, len(records), crc)
        content = head + _string("") + _U64.pack(len(records)) + records
        chunk_offset = self._out.tell()
        self._write(_record(Op.CHUNK, content))
        chunk_length = self._out.tell() - chunk_offset
        offsets = b""
        for channel_id, entries in self._chunk_index.items():
            offsets += _U16.pack(channel_id) + _U64.pack(self._out.tell())
            packed = b"".join(struct.pack("<QQ", t, o) for t, o in entries)
            self._write(_record(Op.MESSAGE_INDEX, _U16.pack(channel_id) + _map(packed)))
        index_length = self._out.tell() - chunk_offset - chunk_length
        self._chunk_indexes.append(
            _record(
                Op.CHUNK_INDEX,
                struct.pack("<QQQQ", self._chunk_start, self._chunk_end, chunk_offset, chunk_length)
                + _map(offsets)
                + _U64.pack(index_length)
                + _string("")
                + _U64.pack(len(records))
                + _U64.pack(len(records)),
            )
        )
        self._chunk = bytearray()
        self._chunk_index = {}

    def close(self) -> None:
        """Write the last chunk, the summary and the footer; rename into place. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._flush_chunk()
            out = self._out
            out.write(_record(Op.DATA_END, _U32.pack(self._data_crc)))
            summary_start = out.tell()
            groups: list[tuple[int, int, int]] = []  # opcode, start, length
            summary_crc = 0

            def write(data: bytes) -> None:
                nonlocal summary_crc
                out.write(data)
                summary_crc = zlib.crc32(data, summary_crc)

            def group(op: int, records: list[bytes]) -> None:
                if records:
                    start = out.tell()
                    write(b"".join(records))
                    groups.append((op, start, out.tell() - start))

            group(Op.SCHEMA, self._schemas)
            group(Op.CHANNEL, self._channels)
            counts = b"".join(_U16.pack(c) + _U64.pack(n) for c, n in self._counts.items())
            statistics = struct.pack(
                "<QHIIIIQQ",
                sum(self._counts.values()),
                len(self._schemas),
                len(self._channels),
                0,  # attachments
                0,  # metadata
                len(self._chunk_indexes),
                self._start,
                self._end,
            )
            group(Op.STATISTICS, [_record(Op.STATISTICS, statistics + _map(counts))])
            group(Op.CHUNK_INDEX, self._chunk_indexes)
            offsets_start = out.tell()
            for op, start, length in groups:
                write(_record(Op.SUMMARY_OFFSET, struct.pack("<BQQ", op, start, length)))
            # the summary CRC covers the footer up to itself
            write(_RECORD.pack(Op.FOOTER, 20) + struct.pack("<QQ", summary_start, offsets_start))
            out.write(_U32.pack(summary_crc) + MAGIC)
            out.close()
            os.replace(self._tmp, self.path)
        except BaseException:
            self._out.close()
            self._tmp.unlink(missing_ok=True)
            raise
