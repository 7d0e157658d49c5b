"""The robot node: plant, controller and world, stepped one control tick at a time.

It takes joint commands and gripper commands from the bus, and publishes the joint state
every tick. It never blocks: whoever runs it calls `tick()` (the local bus's
spinner in process, or a paced loop in a standalone process).
"""

from __future__ import annotations

import math
import threading
import uuid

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
from pickplace.errors import SimulationDivergedError
from pickplace.model.arm import Arm, description_of
from pickplace.model.description import RobotDescription
from pickplace.model.ik import LIMIT_TOLERANCE, tool_yaw
from pickplace.sim.closed_loop import ClosedLoop
from pickplace.sim.plant import PlantOptions
from pickplace.sim.world import World


class RobotNode:
    """Owns the simulated arm and the bricks; see the module docstring."""

    def __init__(
        self,
        bus: Bus,
        keys: Keys,
        robot: Arm | RobotDescription,
        q0: np.ndarray | None = None,
        plant_options: PlantOptions | None = None,
    ) -> None:
        self.bus = bus
        self.keys = keys
        description = description_of(robot)
        self.description = description
        start = description.rest_q if q0 is None else q0
        self.loop = ClosedLoop(
            description, np.array(start, dtype=float), plant_options=plant_options
        )
        self.world = World.of([])
        # new at every start: a planner that sees it change knows the world it set up is gone
        self.instance = uuid.uuid4().hex
        self._command_pending: JointCommand | None = None  # the latest one wins
        self._lower, self._upper = description.lower, description.upper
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
        q = np.array(command.q)
        if command.mode is ReferenceMode.MOVE and not np.all(
            (q >= self._lower - LIMIT_TOLERANCE) & (q <= self._upper + LIMIT_TOLERANCE)
        ):
            return  # so is a target outside the joint limits (the motion server never sends one)
        with self._lock:
            # applied at the start of the next tick (the arm does not move before it), so
            # the sender's request handler is not held up by the reference computation
            self._command_pending = command

    def _on_grip_command(self, command: GripCommand) -> None:
        with self._lock:
            self._grip_pending.append(command)

    def _on_world(self, request: WorldRequest) -> WorldState | ErrorReply:
        with self._lock:
            if request.bricks is not None:
                names = [b.name for b in request.bricks]
                if len(set(names)) != len(names):
                    return ErrorReply("duplicate brick names")
                if any(not (math.isfinite(b.size) and b.size > 0) for b in request.bricks):
                    return ErrorReply("brick size must be > 0")
                if any(not b.name for b in request.bricks):
                    return ErrorReply("brick names must be non-empty")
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
            fault = ""
            try:
                self.loop.tick()
            except SimulationDivergedError as exc:
                # the node keeps serving: the arm stops where it was last finite, and the
                # state says why, once, so the motion server aborts the running goal
                fault = str(exc)
                self.loop.halt(exc.t)
            if self.world.held:
                ee, yaw = self._ee_pose()
                self.world.carry(ee, yaw)
            state = self._last_state = self._state(fault)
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
