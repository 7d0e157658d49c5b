"""The robot node: plant, controller and world, stepped one control tick at a time.

It takes joint commands and gripper commands from the bus, and publishes the joint state
every tick. It never blocks: whoever runs it calls `tick()` (the local bus's
spinner in process, or a paced loop in a standalone process).
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque

import numpy as np

from pickplace.comm.bus import Bus, Closeable, Keys
from pickplace.comm.messages import (
    ErrorReply,
    GripAction,
    GripCommand,
    JointCommand,
    JointState,
    ReferenceMode,
    WorldRequest,
    WorldState,
)
from pickplace.model.arm import Arm, description_of
from pickplace.model.brick import Brick
from pickplace.model.description import RobotDescription
from pickplace.model.ik import tool_yaw
from pickplace.nodes.command_guard import CommandGuard
from pickplace.nodes.lease import LeaseKeeper
from pickplace.sim.closed_loop import ClosedLoop
from pickplace.sim.plant import PlantOptions
from pickplace.sim.world import World

log = logging.getLogger(__name__)
MAX_REFUSALS = 100  # refused commands remembered (newest kept)
MAX_BRICKS = 100  # bricks in one world
MAX_BRICK_SIZE = 0.2  # [m] edge; the gripper takes 5 cm cubes
MAX_REACH = 1.5  # [m] |x|, |y| and z of a brick centre (the arm spans under 1 m)


def _bricks_problem(bricks: tuple[Brick, ...]) -> str:
    """Why these bricks cannot be the world ("" if they can)."""
    names = [b.name for b in bricks]
    if len(bricks) > MAX_BRICKS:
        return f"at most {MAX_BRICKS} bricks, got {len(bricks)}"
    if len(set(names)) != len(names):
        return "duplicate brick names"
    if any(not b.name for b in bricks):
        return "brick names must be non-empty"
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


class RobotNode:
    """Owns the simulated arm and the bricks; see the module docstring."""

    def __init__(
        self,
        bus: Bus,
        keys: Keys,
        robot: Arm | RobotDescription,
        q0: np.ndarray | None = None,
        plant_options: PlantOptions | None = None,
        lease: LeaseKeeper | None = None,
    ) -> None:
        self.bus = bus
        self.lease = lease  # when given, only its holder may replace the world
        self.keys = keys
        description = description_of(robot)
        self.description = description
        start = description.rest_q if q0 is None else q0
        self.loop = ClosedLoop(
            description, np.array(start, dtype=float), plant_options=plant_options
        )
        self.world = World.of([])
        self._command_pending: JointCommand | None = None  # the latest one wins
        self._guard = CommandGuard(description)
        self.refusals: deque[str] = deque(maxlen=MAX_REFUSALS)  # why commands were refused
        self._grip_pending: list[GripCommand] = []
        self._grip_seq = 0
        self._lock = threading.Lock()
        self._last_state = self._state()
        self._handles: list[Closeable] = [
            bus.subscribe(keys.joint_command, JointCommand, self._on_joint_command),
            bus.subscribe(keys.grip_command, GripCommand, self._on_grip_command),
            bus.serve(keys.world, WorldRequest, self._on_world),
        ]

    # -- inputs ----------------------------------------------------------------------------

    def _on_joint_command(self, command: JointCommand) -> None:
        with self._lock:
            q_now = self.loop.plant.q.copy()
        verdict = self._guard.check(command, q_now)
        if not verdict.allowed:
            # the last line of defence: whoever sent it, the arm holds where it is
            log.warning("refused joint command: %s; the arm holds", verdict.reason)
            self.refusals.append(verdict.reason)
            command = JointCommand(ReferenceMode.HOLD, command.reference, (0.0,) * 6)
        with self._lock:
            # applied at the start of the next tick (the arm does not move before it), so
            # the sender's request handler is not held up by the reference computation
            self._command_pending = command

    def _on_grip_command(self, command: GripCommand) -> None:
        with self._lock:
            self._grip_pending.append(command)

    def _on_world(self, request: WorldRequest) -> WorldState | ErrorReply:
        if request.bricks is not None:
            problem = _bricks_problem(request.bricks)
            if not problem and self.lease is not None:
                problem = self.lease.may_change_world(request.client_id)
            if problem:
                return ErrorReply(problem)
        with self._lock:
            if request.bricks is not None:
                self.release_all()
                self.world = World.of(list(request.bricks))
            return WorldState(self.world.snapshot(), self.world.held)

    def release_all(self) -> None:
        """Drop whatever is held (the payload goes with it)."""
        self.world.release()
        self.loop.set_payload(0.0)

    # -- stepping --------------------------------------------------------------------------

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

    def _state(self) -> JointState:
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
        )

    def tick(self) -> JointState:
        """One control period: gripper commands, controller and plant, then publish."""
        with self._lock:
            command, self._command_pending = self._command_pending, None
            if command is not None and command.mode is ReferenceMode.HOLD:
                self.loop.hold()
            elif command is not None:
                self.loop.set_target(np.array(command.q), command.reference)
            for grip in self._grip_pending:
                self._apply_grip(grip)
            self._grip_pending.clear()
            self.loop.tick()
            if self.world.held:
                ee, yaw = self._ee_pose()
                self.world.carry(ee, yaw)
            state = self._last_state = self._state()
        self.bus.publish(self.keys.joint_state, state)
        return state

    def publish_state(self) -> None:
        """Publish the current state without stepping (so listeners learn q at start-up)."""
        with self._lock:
            state = self._last_state
        self.bus.publish(self.keys.joint_state, state)

    def close(self) -> None:
        """Stop listening on the bus."""
        for handle in self._handles:
            handle.close()
        self._handles.clear()
