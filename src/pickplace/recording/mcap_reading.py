"""Reading the messages of an MCAP file, finished or not (a recorder killed mid-write).

A finished file ends with a Footer record and the end magic; it is read through its summary
(the mcap package's seeking reader). A file without them is what a recorder leaves when it
is stopped before it closes the file (SIGKILL, a power cut, a full disk): its data section
is read as a stream, as the MCAP specification allows (the summary is optional), up to the
first record that is cut off or unreadable. Chunks are read whole with their CRCs checked,
so a cut or damaged chunk gives no message at all, never part of one. How the file ends is
reported (`Ending`), so that a caller can say the truth about it.

Whenever the Data End record is there (finished files, and unfinished ones cut after it),
the data section's CRC it holds is checked (the seeking reader checks only the chunks'
CRCs): a data section that does not match it is damaged, not cut, and is refused as a
damaged finished file is, since what a crash leaves never has a wrong CRC (the writer
syncs everything before it writes that record's file end). A CRC of 0 means "not
computed" (MCAP specification) and is not checked.

Errors of reading raise `McapReadError` with the reason (a clause to follow "<file>: ");
the messages are returned raw (schema, channel, message) for the caller to decode.
"""

from __future__ import annotations

import enum
import io
import os
import stat
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from pickplace.files import file_kind

MAGIC = b"\x89MCAP0\r\n"  # at the start and the end of every finished MCAP file
_RECORD = struct.Struct("<BQ")  # opcode, content length
_FOOTER = 0x02
_DATA_END = 0x0F
_FOOTER_LENGTH = 20  # [bytes] summary start, summary offset start, summary CRC
_DATA_END_LENGTH = 4  # [bytes] the data section's CRC
_CRC_BLOCK = 1 << 20  # [bytes] read at a time to compute a CRC


class McapReadError(Exception):
    """The file is not an MCAP file, or not one that can be read; the message says why."""


class Ending(enum.Enum):
    """How an MCAP file ends."""

    FINISHED = "finished"  # summary, footer and end magic: its writer closed it
    CUT = "cut"  # the data stops inside or right after a record: the writer was stopped
    UNREADABLE = "unreadable"  # after the last good record: bytes that are not a record
    NO_END = "no end"  # every message is there; the summary or footer after them is not


@dataclass(frozen=True)
class McapContent:
    """The messages read, in log-time order (file order among equal times), and how the
    file ends."""

    messages: tuple[tuple[Any, Any, Any], ...]  # (mcap Schema | None, Channel, Message)
    ending: Ending


def _finished(handle: IO[bytes], size: int) -> bool:
    """True if the file ends with a Footer record and the end magic."""
    end = _RECORD.size + _FOOTER_LENGTH + len(MAGIC)
    if size < len(MAGIC) + end:
        return False
    handle.seek(size - end)
    tail = handle.read(end)
    return tail[-len(MAGIC) :] == MAGIC and _RECORD.unpack_from(tail) == (_FOOTER, _FOOTER_LENGTH)


def _data_end(handle: IO[bytes], size: int) -> int | None:
    """Where the Data End record of a finished file starts [byte offset], from its footer:
    the record just before the summary (or, without one, before the summary offsets or the
    footer); None if there is no Data End record there."""
    footer = size - len(MAGIC) - _FOOTER_LENGTH - _RECORD.size
    handle.seek(footer + _RECORD.size)
    summary_start, offsets_start = struct.unpack("<QQ", handle.read(16))
    end = summary_start or offsets_start or footer
    start = end - _RECORD.size - _DATA_END_LENGTH
    if not len(MAGIC) <= start <= footer:
        return None
    handle.seek(start)
    if _RECORD.unpack(handle.read(_RECORD.size)) != (_DATA_END, _DATA_END_LENGTH):
        return None
    return start


def _check_data_crc(handle: IO[bytes], data_end: int) -> None:
    """McapReadError if the CRC in the Data End record at `data_end` [byte offset] is not
    0 and not that of the bytes before it (the magic, the header, every data record)."""
    handle.seek(data_end + _RECORD.size)
    (stored,) = struct.unpack("<I", handle.read(_DATA_END_LENGTH))
    if stored == 0:
        return  # its writer did not compute one
    handle.seek(0)
    crc, left = 0, data_end
    while left:
        block = handle.read(min(left, _CRC_BLOCK))
        if not block:
            break
        crc = zlib.crc32(block, crc)
        left -= len(block)
    if crc != stored:
        raise McapReadError(
            "damaged: its data section does not match the CRC in its Data End record "
            f"(computed 0x{crc:08x}, stored 0x{stored:08x})"
        )


def _data_extent(handle: IO[bytes], size: int) -> tuple[int, Ending]:
    """Where the whole records of an unfinished file's data section end [byte offset], and
    why they end there. Walks the records' framing only (opcode, length)."""
    position = len(MAGIC)
    while True:
        handle.seek(position)
        head = handle.read(_RECORD.size)
        if len(head) < _RECORD.size:
            return position, Ending.CUT
        opcode, length = _RECORD.unpack(head)
        if opcode == 0:  # no record has opcode 0: zeros a power cut can leave, or damage
            return position, Ending.UNREADABLE
        if length > size - position - _RECORD.size:
            return position, Ending.CUT
        if opcode == _DATA_END:  # the data section is whole; the summary was not finished
            return position, Ending.NO_END
        position += _RECORD.size + length


class _Prefix(io.RawIOBase):
    """The first `size` bytes of a file as a stream: a reader meets the end of the file
    there, at a record's boundary, never inside a record."""

    def __init__(self, handle: IO[bytes], size: int) -> None:
        super().__init__()
        self._handle = handle
        self._left = size

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        view = memoryview(buffer).cast("B")
        data = self._handle.read(min(len(view), self._left))
        view[: len(data)] = data
        self._left -= len(data)
        return len(data)


def _stream(
    handle: IO[bytes], size: int, topics: list[str]
) -> tuple[list[tuple[Any, Any, Any]], Ending]:
    """The messages of an unfinished file, read as a stream up to its last whole record."""
    from mcap.exceptions import EndOfFile
    from mcap.reader import NonSeekingReader

    extent, ending = _data_extent(handle, size)
    if ending is Ending.NO_END and size - extent >= _RECORD.size + _DATA_END_LENGTH:
        handle.seek(extent)
        if _RECORD.unpack(handle.read(_RECORD.size)) == (_DATA_END, _DATA_END_LENGTH):
            _check_data_crc(handle, extent)
    handle.seek(0)
    reader = NonSeekingReader(io.BufferedReader(_Prefix(handle, extent)), validate_crcs=True)
    messages: list[tuple[Any, Any, Any]] = []
    try:
        for item in reader.iter_messages(topics=topics, log_time_order=False):
            messages.append(item)
    except EndOfFile:
        pass  # the end of the whole records: where `ending` says
    except OSError:
        raise
    except Exception:  # a damaged record (its CRC, its fields): the rest is unreadable
        ending = Ending.UNREADABLE
    messages.sort(key=lambda item: item[2].log_time)  # stable: file order among equals
    return messages, ending


def _seek(handle: IO[bytes], topics: list[str]) -> Iterator[tuple[Any, Any, Any]]:
    from mcap.reader import SeekingReader

    yield from SeekingReader(handle, validate_crcs=True).iter_messages(topics=topics)


def _open_regular(path: Path) -> IO[bytes]:
    """`path` open for reading if it is a regular file; McapReadError saying what it is if
    not. Opened non-blocking (a FIFO must not hang the open) and checked on the open
    descriptor, so nothing can be swapped in between."""
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    fd = os.open(path, flags)
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise McapReadError(f"is {file_kind(mode, folder='a folder')}, not a regular file")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_mcap(path: Path, topics: Iterable[str], max_bytes: int) -> McapContent:
    """The messages on `topics` of the MCAP file `path`, finished or not; McapReadError if
    it is not a regular file, not an MCAP file, larger than `max_bytes`, damaged (a data
    section that does not match its CRC) or (finished) not readable. OSError passes
    through."""
    topics = list(topics)
    with _open_regular(path) as handle:
        head = handle.read(len(MAGIC))
        size = handle.seek(0, io.SEEK_END)
        if head != MAGIC:
            raise McapReadError("not an MCAP file (no MCAP magic at its start)")
        if size > max_bytes:  # a reader would walk it all: a crafted sparse file hangs
            raise McapReadError(
                f"{size / 2**30:.1f} GiB, more than the {max_bytes / 2**30:g} GiB replay reads"
            )
        if not _finished(handle, size):
            messages, ending = _stream(handle, size, topics)
            return McapContent(tuple(messages), ending)
        data_end = _data_end(handle, size)
        if data_end is not None:
            _check_data_crc(handle, data_end)
        handle.seek(0)
        try:
            return McapContent(tuple(_seek(handle, topics)), Ending.FINISHED)
        except OSError:
            raise
        except Exception as exc:  # any failure of the reader: not a readable MCAP file
            why = str(exc) or type(exc).__name__
            raise McapReadError(f"not a readable MCAP file: {why}") from None
