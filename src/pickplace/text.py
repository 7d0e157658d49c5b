"""Names that come from files and peers: printable text only.

A brick's, a robot's or a joint's name is printed, written into URDF and recordings, and
shown by `pickplace status` to anyone: one with a terminal escape, a newline or a bidi
control could forge lines or drive the terminal.
"""

from __future__ import annotations

import unicodedata


def printable(text: str) -> bool:
    """Whether `text` has no control or format character (Unicode category C)."""
    return not any(unicodedata.category(c).startswith("C") for c in text)
