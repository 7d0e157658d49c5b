"""Following the bricks from the joint states alone, as the robot moves them.

A pickplace.sim.world.World driven by each state's `held` field and the arm's kinematics:
a brick grasped follows the end effector every tick, and one released drops onto its
support, exactly as on the robot (the same World code), so it works as well for a robot
behind Zenoh, which sends only joint states. Not thread-safe: its users hold a lock.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pickplace.comm.messages import JointState
from pickplace.model.arm import Arm
from pickplace.model.brick import Brick
from pickplace.model.ik import tool_yaw
from pickplace.sim.world import World


class BrickTracker:
    """Where each brick is, from the start bricks and the stream of joint states."""

    def __init__(self, arm: Arm, bricks: Sequence[Brick] = ()) -> None:
        self._arm = arm
        self.world = World.of(list(bricks))

    @property
    def held(self) -> str:
        """The name of the brick in the gripper ("" for none)."""
        return self.world.held

    def update(self, state: JointState) -> list[str]:
        """Apply one joint state; the names of the bricks it moved (grasped, carried, let go)."""
        world = self.world
        before = world.held
        changed: list[str] = []
        if state.held != before:
            if before:
                world.release()  # it drops onto its support, as on the robot
                changed.append(before)
            if state.held in world.bricks:
                world.held = state.held
        if world.held:
            T = self._arm.fk(np.array(state.q))
            world.carry(T[:3, 3], tool_yaw(T))
            changed.append(world.held)
        return changed

    def set_final(self, bricks: Sequence[Brick]) -> None:
        """Take the robot's own word for where the bricks ended."""
        for brick in bricks:
            if brick.name in self.world.bricks:
                self.world.bricks[brick.name] = brick

    def brick(self, name: str) -> Brick:
        """The brick `name` where it is now."""
        return self.world.bricks[name]

    def snapshot(self) -> tuple[Brick, ...]:
        """Every brick where it is now, in name order."""
        return self.world.snapshot()
