"""The robot itself, with no bus: closed loop, bricks and gripper, one control tick at a time.

`RobotNode` puts it on a bus; a direct port (sweeps) drives it in the same process. Commands
take effect at the start of the next tick: a joint command replaces any pending one (the
latest wins), gripper commands are carried out in order before the controller runs.
"""

from __future__ import annotations

import logging
import math
import uuid
from collections import deque

import numpy as np

from pickplace.comm.codec import MAX_BRICKS
from pickplace.comm.messages import (
    GripAction,
    GripCommand,
    JointCommand,
    JointState,
    ReferenceMode,
)
from pickplace.errors import SimulationDivergedError
from pickplace.model.brick import Brick
from pickplace.model.controller_kind import ControllerKind
from pickplace.model.description import RobotDescription
from pickplace.model.ik import tool_yaw
from pickplace.nodes.command_guard import CommandGuard
from pickplace.sim.closed_loop import ClosedLoop
from pickplace.sim.plant import PlantOptions
from pickplace.sim.world import World
from pickplace.text import printable

log = logging.getLogger(__name__)
MAX_REFUSALS = 100  # refused commands remembered (newest kept)
MAX_BRICK_SIZE = 0.2  # [m] edge; the gripper takes 5 cm cubes
MAX_REACH = 1.5  # [m] |x|, |y| and z of a brick centre (the arm spans under 1 m)
ZEROS = (0.0,) * 6  # [rad] the ignored target of a HOLD


def bricks_problem(bricks: tuple[Brick, ...]) -> str:
    """Why these bricks cannot be the world ("" if they can)."""
    names = [b.name for b in bricks]
    if len(bricks) > MAX_BRICKS:
        return f"at most {MAX_BRICKS} bricks, got {len(bricks)}"
    if len(set(names)) != len(names):
        return "duplicate brick names"
    if any(not b.name for b in bricks):
        return "brick names must be non-empty"
    if not all(printable(b.name) for b in bricks):
        return "brick names must be printable text (no control characters)"
    for b in bricks:
        if not (math.isfinite(b.size) and 0 < b.size <= MAX_BRICK_SIZE):
            return f"brick {b.name}: size must be in (0, {MAX_BRICK_SIZE:g}] m, got {b.size:g}"
        x, y, z = b.position
        if not all(math.isfinite(v) for v in (x, y, z, b.yaw)):
            return f"brick {b.name}: position and yaw must be finite"
        if max(abs(x), abs(y), z) > MAX_REACH or z < 0.5 * b.size - 1e-6:
            return (
                f"brick {b.name}: centre {b.position} must lie above the table "
                f"within {MAX_REACH:g} m"
            )
    return ""


class Robot:
    """The simulated arm and the bricks; see the module docstring."""

    def __init__(
        self,
        description: RobotDescription,
        q0: np.ndarray | None = None,
        plant_options: PlantOptions | None = None,
        controller: ControllerKind | None = None,
    ) -> None:
        self.description = description
        start = description.rest_q if q0 is None else q0
        self.loop = ClosedLoop(
            description,
            np.array(start, dtype=float),
            plant_options=plant_options,
            controller=controller,
        )
        self.world = World.of([])
        # new at every start: a planner that sees it change knows the world it set up is gone
        self.instance = uuid.uuid4().hex
        self._command_pending: JointCommand | None = None  # the latest one wins
        self._guard = CommandGuard(description)
        self.refusals: deque[str] = deque(maxlen=MAX_REFUSALS)  # why commands were refused
        self._grip_pending: list[GripCommand] = []
        self._grip_seq = 0
        self.state = self._state()

    def command(self, command: JointCommand) -> bool:
        """Take a joint command for the next tick; False when the robot's own checks refuse
        it (see `CommandGuard`): then the refusal is logged and the arm holds instead."""
        verdict = self._guard.check(command, self.loop.plant.q)
        if not verdict.allowed:
            # the last line of defence: whoever sent it, the arm holds where it is
            log.warning("refused joint command: %s; the arm holds", verdict.reason)
            self.refusals.append(verdict.reason)
            self._command_pending = JointCommand(ReferenceMode.HOLD, command.reference, ZEROS)
            return False
        self._command_pending = command
        return True

    def grip(self, command: GripCommand) -> None:
        """Queue a gripper command for the next tick."""
        self._grip_pending.append(command)

    def set_bricks(self, bricks: tuple[Brick, ...]) -> str:
        """Replace the bricks (nothing held); "" or why they were refused."""
        problem = bricks_problem(bricks)
        if problem:
            return problem
        self.release_all()
        self.world = World.of(list(bricks))
        return ""

    def release_all(self) -> None:
        """Drop whatever is held (the payload goes with it)."""
        self.world.release()
        self.loop.set_payload(0.0)

    def _ee_pose(self) -> tuple[np.ndarray, float]:
        T = self.loop.plant.arm.fk(self.loop.plant.q)
        return T[:3, 3].copy(), tool_yaw(T)

    def _apply_grip(self, command: GripCommand) -> None:
        if command.action is GripAction.CLOSE:
            ee, _ = self._ee_pose()
            if self.world.grasp(ee, self.description.reach_threshold):
                self.loop.set_payload(self.description.payload_mass)
        else:
            self.release_all()
        self._grip_seq = command.seq

    def _state(self, fault: str = "") -> JointState:
        plant, out = self.loop.plant, self.loop.last_output
        return JointState(
            t=plant.t,
            q=tuple(plant.q.tolist()),
            qd=tuple(plant.qd.tolist()),
            q_ref=tuple(self.loop.reference.sample(plant.t).q.tolist()),
            tau=tuple(out.tau.tolist()),
            saturated=tuple(out.saturated.tolist()),
            held=self.world.held,
            grip_seq=self._grip_seq,
            fault=fault,
            instance=self.instance,
        )

    def apply_pending(self) -> None:
        """Start of a tick: the pending joint command, then the gripper commands."""
        command, self._command_pending = self._command_pending, None
        if command is not None and command.mode is ReferenceMode.HOLD:
            self.loop.hold()
        elif command is not None:
            self.loop.set_target(np.array(command.q), command.reference)
        for grip in self._grip_pending:
            self._apply_grip(grip)
        self._grip_pending.clear()

    def finish_tick(self, fault: str = "") -> JointState:
        """End of a tick (after the plant stepped): carry the held brick; the new state.

        `fault` says why the tick failed (a diverged simulation), "" when it did not.
        """
        if self.world.held:
            ee, yaw = self._ee_pose()
            self.world.carry(ee, yaw)
        self.state = self._state(fault)
        return self.state

    def tick(self) -> JointState:
        """One control period: commands, controller and plant; the state after it.

        A diverging simulation does not end the robot: the arm stops where it was last
        finite, and this tick's state says why (once), so the motion server aborts its goal.
        """
        self.apply_pending()
        fault = ""
        try:
            self.loop.tick()
        except SimulationDivergedError as exc:
            fault = str(exc)
            self.loop.halt(exc.t)
        return self.finish_tick(fault)
