"""Checks of a task's log: clearance from table and bricks, and joint limits.

The world is replayed from the pattern's start and the recorded gripper state: a brick is an
obstacle wherever it rests, except while held or while it is the brick being handled (the
end effector touches that one on purpose).
"""

from __future__ import annotations

import itertools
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


def _depths(brick: Brick, points: np.ndarray) -> np.ndarray:
    """[m] (N,) how deep each of `points` (N, 3) is inside the brick (<= 0 outside)."""
    d = points - np.asarray(brick.position)
    c, s = math.cos(brick.yaw), math.sin(brick.yaw)
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
    return np.min(0.5 * brick.size - np.abs(local), axis=1)


def clearance_violations(
    log: SimulationLog,
    held: Sequence[str],
    start: Sequence[Brick],
    handling: Sequence[tuple[float, float, str]],
    arm: Arm,
) -> list[Violation]:
    """Every sample where the ee is below the table or inside a brick it is not handling.

    In time order (below the table first, then the bricks in pattern order, at each sample).
    The bricks only move where one is released, so between releases every brick is checked
    against all of that stretch's samples at once.
    """
    world = World.of(list(start))
    held_names = np.array(held, dtype=object)
    found: list[tuple[int, int, Violation]] = []  # (sample, order at the sample, violation)
    for k in np.flatnonzero(log.ee[:, 2] < 0.0):
        found.append(
            (int(k), -1, Violation(float(log.t[k]), "below the table", float(-log.ee[k, 2])))
        )
    # where the held brick changes from one to another (or to none), it is released
    releases = [k for k in range(1, len(log.t)) if held[k - 1] and held[k] != held[k - 1]]
    bounds = [0, *releases, len(log.t)]
    for k0, k1 in itertools.pairwise(bounds):
        if k0 in releases:  # replay the drop at the release sample
            world.held = held[k0 - 1]
            world.carry(log.ee[k0], tool_yaw(arm.fk(log.q[k0])))
            world.release()
        t = log.t[k0:k1]
        for order, brick in enumerate(world.bricks.values()):
            depth = _depths(brick, log.ee[k0:k1])
            hit = (depth > INSIDE_MARGIN) & (held_names[k0:k1] != brick.name)
            for t0, t1, name in handling:
                if name == brick.name:
                    hit &= ~((t0 <= t) & (t <= t1))
            for i in np.flatnonzero(hit):
                violation = Violation(float(t[i]), f"inside brick {brick.name}", float(depth[i]))
                found.append((k0 + int(i), order, violation))
    found.sort(key=lambda item: (item[0], item[1]))
    return [violation for _, _, violation in found]


def joint_limit_violations(log: SimulationLog, description: RobotDescription) -> int:
    """Number of samples with any joint outside its limits."""
    outside = (log.q < description.lower) | (log.q > description.upper)
    return int(np.count_nonzero(outside.any(axis=1)))
