"""A minimal MCAP writer (format version 0): chunked, indexed, with a summary section.

Why our own writer, and our own CDR encoder (`pickplace.recording.cdr`): the recording
writes four messages a tick and may add at most 15 % to a run (`benchmarks/bench_recording.py`).
Measured in one run, in Python: rosbags' and the mcap package's writers cost 7-12 us a
message, and rosbags' import alone 0.1 s; rosbags' CDR serializer, with the message objects
it needs built, 13 us for the robot's JointState and 107 us for its seven-frame TFMessage,
where our fixed templates fill them in 10 and 8 us. This writer appends each message to an
uncompressed chunk (about 1 us), and
writes what readers need to seek: per chunk the message indexes, and at the end a summary
(schemas, channels, statistics, chunk indexes) with summary offsets and the footer. Every
CRC the format has is computed (each chunk's records, the data section, the summary), so a
reader can tell a damaged file from a good one. The tests read the files with the mcap
package's reader (checking the CRCs) and rosbags' MCAP reader.

Layout: magic, Header, Schemas, Channels, [Chunk, Message Indexes]..., Data End, summary
(Schemas, Channels, Statistics, Chunk Indexes), Summary Offsets, Footer, magic.

Crash safety, as rosbag2's and SQLite's: what was written stays readable. The file is
written where it will stay, `path` itself, and grows a whole chunk at a time: a chunk closes
at 1 MiB or after 1 s of log time, goes to the operating system at once, and to the disk
(fsync) at most a second later. A process killed outright (SIGKILL, a power cut) leaves a
file that holds everything up to its last complete chunk; the summary, the footer and the
end magic come only from `close()`, so such a file never looks finished (MCAP readers read
it as a stream; `pickplace replay` replays it up to there). An existing file at `path` is
never replaced by a partial one: the new recording is then written beside it as
`<stem>.partial-<8 hex digits><suffix>` (the stem cut if the name would be too long for the
folder) and renamed onto `path` when `close()` has finished it; a kill leaves the old file
as it was and the partial one, readable, beside it. A write that fails (a full disk) or a
rename that fails raises OSError; the writer then says which file holds what (`location`,
`finished`, `kept_until`), so its user can tell the truth about it.
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import struct
import time
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

MAGIC = b"\x89MCAP0\r\n"
CHUNK_SIZE = 1 << 20  # [bytes] of messages per chunk at most
CHUNK_SPAN = 1_000_000_000  # [ns] of log time per chunk at most: what a kill can lose
SYNC_INTERVAL = 1.0  # [s] wall between two fsyncs of closed chunks: what a power cut can lose
PARTIAL = ".partial-"  # in the name of a recording written beside an existing file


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


def name_max(folder: Path) -> int:
    """[bytes] the longest file name `folder`'s file system takes (255 if it cannot say)."""
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError):
        return 255


def partial_name(path: Path, tag: str, limit: int) -> str:
    """`<stem>.partial-<tag><suffix>` for `path`, at most `limit` bytes: a long stem is cut
    (whole characters), then, if it must be, the suffix; the tag is always kept whole."""
    stem, suffix = path.stem, path.suffix
    fixed = len(os.fsencode(f"{PARTIAL}{tag}"))
    while stem and len(os.fsencode(stem + suffix)) + fixed > limit:
        stem = stem[:-1]
    while suffix and len(os.fsencode(suffix)) + fixed > limit:
        suffix = suffix[:-1]
    return f"{stem}{PARTIAL}{tag}{suffix}"


def _create(path: Path) -> tuple[Path, int]:
    """Create `path` exclusively (never through a link, never over a file), or, when it
    exists, a new `<stem>.partial-XXXXXXXX<suffix>` beside it (its stem cut if the name
    would be too long for the folder); the name created and its file descriptor, open for
    writing."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL
    limit = name_max(path.parent)
    candidates = [path] + [
        path.with_name(partial_name(path, secrets.token_hex(4), limit)) for _ in range(16)
    ]
    for candidate in candidates:
        try:
            fd = os.open(candidate, flags, 0o666)  # the umask applies, as for any file
        except FileExistsError:
            continue
        _sync_folder(candidate.parent)  # the name itself survives a power cut
        return candidate, fd
    raise FileExistsError(f"no free name for a partial recording beside {path}")


def _still_named(path: Path, fd: int) -> bool:
    """True if `path` still names the open file `fd` (same device and inode)."""
    try:
        named, opened = os.stat(path), os.fstat(fd)
    except OSError:  # gone, or a folder on the way was replaced
        return False
    return (named.st_dev, named.st_ino) == (opened.st_dev, opened.st_ino)


def _sync_folder(folder: Path) -> None:
    """fsync a folder: a file created or renamed in it keeps its name after a power cut.
    Best effort: some file systems cannot open or fsync a folder."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


class McapFile:
    """An MCAP file being written; `close()` finishes it. One thread at a time.

    `writing` is the file on disk: `path` itself, or a partial file beside it when `path`
    existed (renamed onto `path` by `close()`). After a failed write nothing more is
    written, not even by `close()`: the file stays as it was, readable up to its last
    complete chunk (`kept_until`), and never gets an end that would make it look finished.
    Writes go to the operating system unbuffered (one system call a chunk), so what a
    write that returned has written is in the file, and what a failed one left behind is
    never written later.
    """

    def __init__(self, path: Path, profile: str, library: str) -> None:
        self.path = path
        self.writing, fd = _create(path)
        self._out = os.fdopen(fd, "wb", buffering=0)
        self._failed = False
        self.finished = False  # summary, footer and end magic written and synced
        self.renamed = False  # the finished file was renamed onto `path`
        self.lost = False  # its name was removed or given to another file during the run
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
        self._synced = time.monotonic()  # [s] of the last fsync
        try:
            self._write(MAGIC + _record(Op.HEADER, _string(profile) + _string(library)))
        except BaseException:
            self.discard()  # a full disk at once: leave no empty file behind
            raise

    @property
    def replaces(self) -> bool:
        """True if `close()` renames the finished file onto an existing `path`."""
        return self.writing != self.path

    @property
    def location(self) -> Path:
        """The file that holds the recording: `path` once the finished file was renamed onto
        it (or when it was written there), else the partial file."""
        return self.path if self.renamed else self.writing

    @property
    def kept_until(self) -> int | None:
        """[ns] log time of the last message in the file's last complete chunk; None before
        the first chunk. What a reader gets from the file as it is now."""
        return self._end if self._chunk_indexes else None

    def _write(self, data: bytes) -> None:
        """Append to the file (the data section's CRC follows what is written)."""
        if self._failed:
            raise OSError(f"an earlier write to {self.writing} failed")
        view = memoryview(data)
        try:
            while view:  # a raw write may take only part of it (a disk filling up)
                written = self._out.write(view)
                if not written:  # no progress: say so rather than loop on it
                    raise OSError(errno.EIO, "the file took no more bytes")
                view = view[written:]
        except BaseException:
            self._failed = True  # a record may be cut: nothing may follow it
            raise
        self._data_crc = zlib.crc32(data, self._data_crc)

    def flush(self) -> None:
        """Sync what was written to the disk if the last fsync is SYNC_INTERVAL old, so a
        power cut loses at most that much (a kill loses none: each write goes to the system
        at once)."""
        try:
            if time.monotonic() - self._synced >= SYNC_INTERVAL:
                os.fsync(self._out.fileno())
                self._synced = time.monotonic()
        except BaseException:
            self._failed = True
            raise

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
        if offset >= CHUNK_SIZE or self._chunk_end - self._chunk_start >= CHUNK_SPAN:
            self._flush_chunk()
            self.flush()

    def _flush_chunk(self) -> None:
        if not self._chunk:
            return
        records = bytes(self._chunk)
        crc = zlib.crc32(records)
        head = struct.pack("<QQQI", self._chunk_start, self._chunk_end, len(records), crc)
        content = head + _string("") + _U64.pack(len(records)) + records
        chunk_offset = self._out.tell()
        # the chunk and its message indexes in one write: a kill leaves all of it or a cut
        # record at the end, which readers see as the end of the data
        tail = b""
        offsets = b""
        index_offset = chunk_offset + _RECORD.size + len(content)
        for channel_id, entries in self._chunk_index.items():
            offsets += _U16.pack(channel_id) + _U64.pack(index_offset + len(tail))
            packed = b"".join(struct.pack("<QQ", t, o) for t, o in entries)
            tail += _record(Op.MESSAGE_INDEX, _U16.pack(channel_id) + _map(packed))
        self._write(_record(Op.CHUNK, content) + tail)
        # written whole: the file holds this chunk, a reader gets its messages
        if not self._chunk_indexes:
            self._start, self._end = self._chunk_start, self._chunk_end
        self._start = min(self._start, self._chunk_start)
        self._end = max(self._end, self._chunk_end)
        self._chunk_indexes.append(
            _record(
                Op.CHUNK_INDEX,
                struct.pack(
                    "<QQQQ",
                    self._chunk_start,
                    self._chunk_end,
                    chunk_offset,
                    _RECORD.size + len(content),
                )
                + _map(offsets)
                + _U64.pack(len(tail))
                + _string("")
                + _U64.pack(len(records))
                + _U64.pack(len(records)),
            )
        )
        self._chunk = bytearray()
        self._chunk_index = {}

    def close(self) -> None:
        """Write the last chunk, the summary and the footer (the end magic last, after an
        fsync of everything before it); rename into place if `path` existed. Idempotent.
        After a failed write it only closes the file (see the class). OSError if a write
        fails (`finished` stays False) or the rename does (`finished` is True, `renamed`
        False: the finished file is the partial one)."""
        if self._closed:
            return
        self._closed = True
        out = self._out
        try:
            if self._failed:
                return
            self._flush_chunk()
            self._write(_record(Op.DATA_END, _U32.pack(self._data_crc)))
            self._write(self._summary(out.tell()))
            os.fsync(out.fileno())  # all of it on disk before the end that says "finished"
            if not _still_named(self.writing, out.fileno()):
                # someone removed or replaced it meanwhile: what it held is in no file now
                self.lost = True
                raise OSError(
                    f"{self.writing} was removed or replaced during the run: the recording is lost"
                )
            self._write(MAGIC)
            os.fsync(out.fileno())
            out.close()
            self.finished = True
            if self.replaces:
                os.replace(self.writing, self.path)
                _sync_folder(self.path.parent)
            self.renamed = self.replaces
        except BaseException:
            self._failed = True
            raise
        finally:
            with contextlib.suppress(OSError):  # after a failed write: the first error counts
                out.close()

    def discard(self) -> None:
        """Close the file and delete it: for one that holds nothing worth keeping yet (its
        header could not be written)."""
        self._closed = self._failed = True
        with contextlib.suppress(OSError):
            self._out.close()
        with contextlib.suppress(OSError):  # the error that led here is the one to report
            self.writing.unlink(missing_ok=True)

    def _summary(self, summary_start: int) -> bytes:
        """The summary section, the summary offsets and the footer, for a summary that
        starts at byte `summary_start` of the file."""
        summary = bytearray()
        groups: list[tuple[int, int, int]] = []  # opcode, start, length

        def group(op: int, records: list[bytes]) -> None:
            if records:
                start = summary_start + len(summary)
                summary.extend(b"".join(records))
                groups.append((op, start, summary_start + len(summary) - start))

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
        offsets_start = summary_start + len(summary)
        for op, start, length in groups:
            summary += _record(Op.SUMMARY_OFFSET, struct.pack("<BQQ", op, start, length))
        # the summary CRC covers the footer up to itself
        summary += _RECORD.pack(Op.FOOTER, 20) + struct.pack("<QQ", summary_start, offsets_start)
        return bytes(summary) + _U32.pack(zlib.crc32(summary))
