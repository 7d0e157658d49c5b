"""Writing result files so that a failed run never leaves a half-written one behind."""

from __future__ import annotations

import contextlib
import io
import json
import os
import secrets
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from pickplace.errors import ConfigError, OutputError, PickPlaceError
from pickplace.files import path_status

if TYPE_CHECKING:  # matplotlib is imported only by whoever draws a figure
    from matplotlib.figure import Figure


def make_folders(path: Path, error: type[PickPlaceError], what: str) -> list[Path]:
    """Create `path` and any missing folder above it; return those created, outermost first.

    A failure (a name too long for the file system, no permission, a file in the way)
    removes what this call created, so a refused path leaves no empty folders behind, and
    raises `error("cannot create <what> <path>: why")`.
    """
    missing: list[Path] = []
    folder = path
    while path_status(folder, error, what) is None and folder != folder.parent:
        missing.append(folder)
        folder = folder.parent
    created: list[Path] = []
    try:
        for folder in reversed(missing):
            try:
                folder.mkdir()
            except FileExistsError:
                if not folder.is_dir():
                    raise
                continue  # made meanwhile by another process (a parallel run): not ours
            created.append(folder)
    except OSError as exc:
        remove_folders(created)
        raise error(f"cannot create {what} {path}: {exc.strerror}") from None
    except BaseException:  # Ctrl-C half-way: the folders made so far go again
        remove_folders(created)
        raise
    return created


def remove_folders(created: list[Path]) -> None:
    """Remove the folders `make_folders` created (outermost first), if they are still empty."""
    for folder in reversed(created):
        with contextlib.suppress(OSError):  # not empty (someone wrote there): keep it
            folder.rmdir()


def prepare_dir(path: str | Path) -> Path:
    """Create the output folder if needed; a clear error if it cannot be one."""
    path = Path(path)
    _prepare(path)
    return path


def _prepare(path: Path) -> list[Path]:
    """`prepare_dir`'s work; the folders it created, outermost first."""
    info = path_status(path, ConfigError, "output folder")
    if info is not None and not stat.S_ISDIR(info.st_mode):
        raise ConfigError(f"output folder {path} exists and is not a folder")
    created = make_folders(path, ConfigError, "output folder")
    try:  # say so now, not after a whole run (os.access would let root through)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        remove_folders(created)
        raise ConfigError(f"output folder {path} is not writable: {exc.strerror}") from None
    except BaseException:  # Ctrl-C right after the folders were made: not left behind
        remove_folders(created)
        raise
    return created


@contextlib.contextmanager
def output_folder(path: str | Path) -> Iterator[Path]:
    """The output folder, made ready as by `prepare_dir`, for a command's whole run.

    If the run fails (an error, a divergence, Ctrl-C), the folders this made are removed
    again while nothing was written in them: a command that fails leaves no folder of its
    own behind, and one that was there stays as it was. Once a file is written there, the
    folder stays with it.
    """
    path = Path(path)
    created = _prepare(path)
    try:
        yield path
    except BaseException:
        remove_folders(created)
        raise


def temporary_beside(path: Path, suffix: str = ".tmp") -> tuple[int, Path]:
    """A new hidden file `.<name>.<random><suffix>` beside `path`, open for writing: its file
    descriptor and path. Created like any file (mode 0666 less the umask), unlike
    `tempfile.mkstemp`'s 0600, since it is renamed onto `path` for others to read."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL
    for _ in range(16):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}{suffix}")
        with contextlib.suppress(FileExistsError):
            return os.open(tmp, flags, 0o666), tmp
    raise FileExistsError(f"no free temporary name beside {path}")


def write_atomic(path: str | Path, data: bytes) -> Path:
    """Write `data` to a temporary file beside `path`, then rename it into place."""
    path = Path(path)
    try:
        fd, tmp = temporary_beside(path)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise OutputError(f"cannot write {path}: {exc.strerror}") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path: str | Path, document: object) -> Path:
    """`document` as indented JSON (strict: NaN is rejected), written atomically."""
    text = json.dumps(document, indent=2, allow_nan=False) + "\n"
    return write_atomic(path, text.encode("utf-8"))


def png_bytes(fig: Figure) -> bytes:
    """`fig` rendered as PNG."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    return buffer.getvalue()


def write_png(path: str | Path, fig: Figure) -> Path:
    """`fig` rendered as PNG, written atomically."""
    return write_atomic(path, png_bytes(fig))
