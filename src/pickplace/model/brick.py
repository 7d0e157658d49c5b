"""A brick: a cube on the table or in the gripper (shared by the world, patterns and messages)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Brick:
    """A cube of edge `size` at `position`, turned `yaw` about z."""

    name: str
    size: float  # [m] edge
    yaw: float  # [rad] about z
    position: tuple[float, ...] = field(metadata={"length": 3})  # [m] centre, base frame
