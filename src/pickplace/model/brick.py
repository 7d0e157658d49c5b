"""A brick: a cube on the table or in the gripper (shared by the world, patterns and messages)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Brick:
    """A cube of edge `size` at `position`, turned `yaw` about z."""

    name: str
    size: float  # [m] edge
    yaw: float  # [rad] about z
    position: tuple[float, ...] = field(metadata={"length": 3})  # [m] centre, base frame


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
