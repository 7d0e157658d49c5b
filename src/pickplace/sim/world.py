"""The bricks on the table: where they are, which one the gripper holds.

The gripper itself is not modelled (as in the seed): it grasps a brick at the centre of its
top face. Close attaches the brick whose grasp point is within the reach threshold of the end
effector; while held the brick hangs below the ee; open releases it and lets it drop straight
down onto whatever supports it (the table or a brick), keeping its x, y and the ee's yaw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from msgspec.structs import replace

from pickplace.model.brick import Brick


def grasp_position(pose: tuple[float, ...], size: float) -> np.ndarray:
    """[m] (3,) where the ee grasps a brick of edge `size` centred at `pose`: its top face."""
    return np.array([pose[0], pose[1], pose[2] + 0.5 * size])


def grasp_point(brick: Brick) -> np.ndarray:
    """[m] (3,) the centre of the brick's top face."""
    return grasp_position(brick.position, brick.size)


def _corners(brick: Brick, grow: float) -> np.ndarray:
    """(4, 2) footprint corners of the brick, each side grown by `grow` [m]."""
    half = 0.5 * brick.size + grow
    c, s = math.cos(brick.yaw), math.sin(brick.yaw)
    local = np.array([[half, half], [-half, half], [-half, -half], [half, -half]])
    return local @ np.array([[c, s], [-s, c]]) + np.array(brick.position[:2])


def footprints_overlap(a: Brick, b: Brick, margin: float = 0.0) -> bool:
    """True when the bricks' square footprints, each grown by `margin` [m], overlap in x-y.

    Separating-axis test on the four edge directions of the two squares; touching edges
    do not count as overlap.
    """
    ca, cb = _corners(a, margin), _corners(b, margin)
    for yaw in (a.yaw, b.yaw):
        for axis in ((math.cos(yaw), math.sin(yaw)), (-math.sin(yaw), math.cos(yaw))):
            pa, pb = ca @ axis, cb @ axis
            if pa.max() <= pb.min() + 1e-12 or pb.max() <= pa.min() + 1e-12:
                return False
    return True


def boxes_overlap(a: Brick, b: Brick) -> bool:
    """True when the bricks' volumes intersect (touching faces do not count)."""
    vertical = abs(a.position[2] - b.position[2]) < 0.5 * (a.size + b.size) - 1e-9
    return vertical and footprints_overlap(a, b)


@dataclass
class World:
    """Mutable state of the bricks, owned by the robot node."""

    bricks: dict[str, Brick]
    held: str = ""  # name of the held brick, "" for none

    @classmethod
    def of(cls, bricks: tuple[Brick, ...] | list[Brick]) -> World:
        """A world with these bricks at rest and nothing held."""
        return cls({b.name: b for b in bricks})

    def snapshot(self) -> tuple[Brick, ...]:
        """The bricks in name order (immutable)."""
        return tuple(self.bricks[name] for name in sorted(self.bricks))

    def grasp(self, ee: np.ndarray, threshold: float) -> str:
        """Attach the brick whose grasp point is nearest `ee` within `threshold` [m]; its name.

        Returns "" when no brick is that close (or one is already held).
        """
        if self.held:
            return ""
        best, best_distance = "", threshold
        for name, brick in self.bricks.items():
            distance = float(np.linalg.norm(grasp_point(brick) - ee))
            if distance < best_distance:
                best, best_distance = name, distance
        self.held = best
        return best

    def carry(self, ee: np.ndarray, yaw: float) -> None:
        """Move the held brick with the end effector at `ee` [m] (3,) turned by `yaw` [rad]."""
        if self.held:
            brick = self.bricks[self.held]
            centre = (float(ee[0]), float(ee[1]), float(ee[2]) - 0.5 * brick.size)
            self.bricks[self.held] = replace(brick, position=centre, yaw=yaw)

    def release(self) -> str:
        """Let go of the held brick; it drops onto its support. Returns its name ("" if none)."""
        name, self.held = self.held, ""
        if name:
            brick = self.bricks[name]
            support = self.support_height(brick)
            x, y, _ = brick.position
            self.bricks[name] = replace(brick, position=(x, y, support + 0.5 * brick.size))
        return name

    def support_height(self, brick: Brick) -> float:
        """[m] the highest top face below `brick`'s footprint (0 for the table)."""
        top = 0.0
        bottom = brick.position[2] - 0.5 * brick.size
        for other in self.bricks.values():
            if other.name == brick.name or not footprints_overlap(brick, other):
                continue
            other_top = other.position[2] + 0.5 * other.size
            if other_top <= bottom + 1e-6:
                top = max(top, other_top)
        return top
