"""Names that come from files and peers: printable text only.

A brick's, a robot's or a joint's name is printed, written into URDF and recordings, and
shown by `pickplace status` to anyone: one with a terminal escape, a newline or a bidi
control could forge lines or drive the terminal. A peer's text is bounded in length too
(`MAX_TEXT`), so that a name or a reason cannot fill memory, logs or a terminal.
"""

from __future__ import annotations

import unicodedata

MAX_TEXT = 1024  # [characters] the longest string a message carries (a name, a reason, an id)


def printable(text: str) -> bool:
    """Whether `text` has no control or format character (Unicode category C)."""
    return not any(unicodedata.category(c).startswith("C") for c in text)
