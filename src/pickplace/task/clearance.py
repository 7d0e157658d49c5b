"""Checks of a task's log: clearance from table and bricks, and joint limits.

The world is replayed from the pattern's start and the recorded gripper state: a brick is an
obstacle wherever it rests, except while held or while it is the brick being handled (the
end effector touches that one on purpose).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pickplace.model.arm import Arm
from pickplace.model.brick import Brick
from pickplace.model.description import RobotDescription
from pickplace.model.ik import tool_yaw
from pickplace.sim.log import SimulationLog
from pickplace.sim.world import World

INSIDE_MARGIN = 1e-3  # [m] the ee must be this deep inside a brick to count as a violation


@dataclass(frozen=True)
class Violation:
    """One logged sample where the end effector was where it must not be."""

    t: float  # [s]
    what: str  # "below the table" or "inside brick <name>"
    depth: float  # [m] how far below or inside


def inside_depth(brick: Brick, point: np.ndarray) -> float:
    """[m] how deep `point` is inside the brick (<= 0 when outside)."""
    dx, dy, dz = np.asarray(point) - np.asarray(brick.position)
    c, s = math.cos(brick.yaw), math.sin(brick.yaw)
    local = (c * dx + s * dy, -s * dx + c * dy, dz)
    return min(0.5 * brick.size - abs(v) for v in local)


def clearance_violations(
    log: SimulationLog,
    held: Sequence[str],
    start: Sequence[Brick],
    handling: Sequence[tuple[float, float, str]],
    arm: Arm,
) -> list[Violation]:
    """Every sample where the ee is below the table or inside a brick it is not handling."""
    world = World.of(list(start))
    violations = []
    was_held = ""
    for k, t in enumerate(log.t):
        ee = log.ee[k]
        if was_held and held[k] != was_held:  # released at this sample: replay the drop
            T = arm.fk(log.q[k])
            world.held = was_held
            world.carry(ee, tool_yaw(T))
            world.release()
        was_held = held[k]
        if ee[2] < 0.0:
            violations.append(Violation(float(t), "below the table", float(-ee[2])))
        handled = {name for t0, t1, name in handling if t0 <= t <= t1}
        for brick in world.bricks.values():
            if brick.name == held[k] or brick.name in handled:
                continue
            depth = inside_depth(brick, ee)
            if depth > INSIDE_MARGIN:
                violations.append(Violation(float(t), f"inside brick {brick.name}", depth))
    return violations


def joint_limit_violations(log: SimulationLog, description: RobotDescription) -> int:
    """Number of samples with any joint outside its limits."""
    outside = (log.q < description.lower) | (log.q > description.upper)
    return int(np.count_nonzero(outside.any(axis=1)))
