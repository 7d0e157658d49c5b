"""Writing result files so that a failed run never leaves a half-written one behind."""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

from pickplace.errors import ConfigError

if TYPE_CHECKING:  # matplotlib is imported only by whoever draws a figure
    from matplotlib.figure import Figure


def prepare_dir(path: str | Path) -> Path:
    """Create the output folder if needed; a clear error if it cannot be one."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"output folder {path} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create output folder {path}: {exc.strerror}") from None
    try:  # say so now, not after a whole run (os.access would let root through)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise ConfigError(f"output folder {path} is not writable: {exc.strerror}") from None
    return path


def write_atomic(path: str | Path, data: bytes) -> Path:
    """Write `data` to a temporary file beside `path`, then rename it into place."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise ConfigError(f"cannot write {path}: {exc.strerror}") from None
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise ConfigError(f"cannot write {path}: {exc.strerror}") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path: str | Path, document: object) -> Path:
    """`document` as indented JSON (strict: NaN is rejected), written atomically."""
    text = json.dumps(document, indent=2, allow_nan=False) + "\n"
    return write_atomic(path, text.encode("utf-8"))


def write_png(path: str | Path, fig: Figure) -> Path:
    """`fig` rendered as PNG, written atomically."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    return write_atomic(path, buffer.getvalue())
