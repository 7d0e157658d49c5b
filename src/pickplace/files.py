"""Reading user files defensively: regular files only, a bounded size, parser errors as one line.

Robot descriptions, patterns and Zenoh configs all come from paths a user typed. A path can
name /dev/zero (endless), a FIFO (blocks on open or read), a directory, or a file of gigabytes;
and a small file can still break a parser (a 5000-digit integer is a ValueError, 2000 nested
`[` a RecursionError). Every such case ends here as the caller's one-line error (a
`ConfigError` or `DescriptionError`, exit code 2), before any byte is parsed or any memory
is spent on more than `MAX_FILE_BYTES`.

A path can also be one the file system cannot even look up: a name longer than 255 bytes, a
loop of symbolic links, a folder the user may not search. pathlib's `exists()` and
`is_dir()` raise for these rather than answer; `path_status` makes them the one-line error.

A leading UTF-8 byte-order mark (which Windows editors write) is dropped before parsing: it
marks the encoding and is not text; tomllib refuses it as a stray character ("Invalid
statement", line 1, column 1). Zenoh's JSON5 parser happens to skip it: all three file kinds
now read alike.
"""

from __future__ import annotations

import codecs
import os
import re
import stat
import tomllib
from pathlib import Path
from typing import Any

from pickplace.errors import PickPlaceError

MAX_FILE_BYTES = 1 << 20  # 1 MiB: the shipped files are a few kB; a pattern of 1000 bricks ~100 kB
MAX_NESTING = 100  # arrays/objects deep: Zenoh's configs nest about 6; its parser crashes ~1e5
MAX_MESSAGE_CHARS = 200  # a parser's message is cut here so the error stays one short line


def one_line(text: str, limit: int = MAX_MESSAGE_CHARS) -> str:
    """`text` with all whitespace runs as single spaces, cut to `limit` characters."""
    flat = " ".join(text.split())
    return flat if len(flat) <= limit else flat[: limit - 3] + "..."


def file_kind(mode: int, folder: str = "a directory") -> str:
    """What a file that is not a regular one is (from its st_mode), for a message; a
    folder is called `folder`."""
    if stat.S_ISDIR(mode):
        return folder
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def path_status(
    path: str | Path, error: type[PickPlaceError], option: str = ""
) -> os.stat_result | None:
    """`os.stat` of a path the user gave, None if nothing is there; else `error` with one line.

    "Nothing there" is a missing file or a missing folder on the way (ENOENT, ENOTDIR), which
    the caller handles as it sees fit. Any other failure of the look-up (a name too long, a
    loop of links, no permission to search a folder) is `error("[option ]path: why")`.
    """
    try:
        return os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
    except ValueError:  # an embedded NUL byte: no file system can name it
        why = "contains a NUL byte"
    label = f"{option} " if option else ""
    raise error(f"{label}{path}: {why}")


def read_text(
    path: str | Path,
    what: str,
    error: type[PickPlaceError],
    max_bytes: int = MAX_FILE_BYTES,
) -> str:
    """The UTF-8 text of the regular file `path`, at most `max_bytes` long.

    `what` names the file in messages ("robot description", "pattern", ...); every problem
    raises `error(f"{path}: ...")` with one line. The file is opened non-blocking (a FIFO
    must not hang the open), checked with fstat on the open descriptor (no race between
    check and read), and read to at most `max_bytes` + 1 bytes, so a file that grows while
    read is refused too. A leading UTF-8 byte-order mark is dropped.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise error(f"{path}: cannot read {what}: {exc.strerror}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise error(
                f"{path}: cannot read {what}: {file_kind(info.st_mode)}, not a regular file"
            )
        if info.st_size > max_bytes:
            raise error(
                f"{path}: cannot read {what}: {info.st_size} bytes, more than the "
                f"{max_bytes} allowed"
            )
        chunks: list[bytes] = []
        total = 0
        while total <= max_bytes:
            chunk = os.read(fd, max_bytes + 1 - total)
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
        if total > max_bytes:
            raise error(f"{path}: cannot read {what}: more than {max_bytes} bytes")
    except OSError as exc:
        raise error(f"{path}: cannot read {what}: {exc.strerror}") from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    skipped = len(codecs.BOM_UTF8) if data.startswith(codecs.BOM_UTF8) else 0
    try:
        return data[skipped:].decode("utf-8")
    except UnicodeDecodeError as exc:
        at = skipped + exc.start  # counted in the file, byte-order mark included
        raise error(f"{path}: {what} is not UTF-8 text (byte {at}: {exc.reason})") from None


def parse_toml(
    text: str, path: str | Path, what: str, error: type[PickPlaceError]
) -> dict[str, Any]:
    """`text` parsed as TOML; any failure of the parser is `error` with one line.

    tomllib raises TOMLDecodeError for bad syntax, but also ValueError (an integer past
    Python's 4300-digit conversion limit), RecursionError (deeply nested arrays or inline
    tables) and, in principle, MemoryError; all of them mean "this file cannot be read".
    """
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: {what} is not valid TOML: {one_line(str(exc))}") from None
    except RecursionError:
        raise error(f"{path}: {what} is nested too deeply to parse") from None
    except (ValueError, OverflowError, MemoryError) as exc:
        detail = one_line(str(exc)) or type(exc).__name__
        if "integer string conversion" in detail:  # Python's advice to the programmer, not ours
            detail = "an integer of more than 4300 digits"
        raise error(f"{path}: {what} cannot be parsed: {detail}") from None


# JSON5 strings (either quote, with escapes) and comments: brackets inside them do not nest
_JSON5_INERT = re.compile(
    r'"(?:[^"\\\n]|\\.)*"' + r"|'(?:[^'\\\n]|\\.)*'" + r"|//[^\n]*|/\*.*?\*/", re.DOTALL
)
_BRACKETS = re.compile(r"[\[\]{}]")


def check_json5_nesting(
    text: str, path: str | Path, what: str, error: type[PickPlaceError], limit: int = MAX_NESTING
) -> None:
    """Refuse JSON5 text whose arrays and objects nest deeper than `limit`.

    Zenoh's JSON5 parser is recursive native code: about 1e5 nested `[` overflow its stack
    and kill the process (SIGSEGV, no exception), so the depth is measured here first.
    """
    depth = 0
    for match in _BRACKETS.finditer(_JSON5_INERT.sub("", text)):
        if match.group() in "[{":
            depth += 1
            if depth > limit:
                raise error(f"{path}: {what} nests arrays or objects deeper than {limit}")
        else:
            depth -= 1


def load_toml(path: str | Path, what: str, error: type[PickPlaceError]) -> dict[str, Any]:
    """`read_text` then `parse_toml`: a bounded regular TOML file as a dict, or `error`."""
    return parse_toml(read_text(path, what, error), path, what, error)
