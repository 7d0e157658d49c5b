"""A brick: a cube on the table or in the gripper (shared by the world, patterns and messages)."""

from __future__ import annotations

from typing import Annotated

import msgspec
import numpy as np

from pickplace.text import MAX_TEXT

# [m] (3,) x, y, z: decoding refuses any other length
Position = Annotated[tuple[float, ...], msgspec.Meta(min_length=3, max_length=3)]


class Brick(msgspec.Struct, frozen=True, tag=True, forbid_unknown_fields=True):
    """A cube of edge `size` at `position`, turned `yaw` about z.

    A frozen msgspec Struct because it travels in the world messages: on the wire it is an
    object tagged `"type": "Brick"`, and decoding checks the constraints below (a change of
    brick is `msgspec.structs.replace`).
    """

    name: Annotated[str, msgspec.Meta(max_length=MAX_TEXT)]  # at most MAX_TEXT characters
    size: float  # [m] edge
    yaw: float  # [rad] about z
    position: Position  # [m] (3,) centre, base frame


def cube_edges(size: float) -> np.ndarray:
    """[m] (24, 3) the 12 edges of a cube of edge `size` about its centre, as point pairs."""
    h = 0.5 * size
    corners = [np.array([x, y, z]) for x in (-h, h) for y in (-h, h) for z in (-h, h)]
    pairs = [
        (a, b)
        for i, a in enumerate(corners)
        for b in corners[i + 1 :]
        if np.count_nonzero(a != b) == 1
    ]
    return np.array([p for pair in pairs for p in pair])
