"""The robot node: the `Robot` (plant, controller and world) on the bus, one tick at a time.

It takes joint commands and gripper commands from the bus, and publishes the joint state
every tick. It never blocks: whoever runs it calls `tick()` (the local bus's
spinner in process, or a paced loop in a standalone process).
"""

from __future__ import annotations

import threading
from collections import deque

import numpy as np

from pickplace.comm.bus import Bus, Closeable, Keys
from pickplace.comm.messages import (
    ErrorReply,
    GripCommand,
    JointCommand,
    JointState,
    WorldRequest,
    WorldState,
)
from pickplace.model.controller_kind import ControllerKind
from pickplace.model.description import RobotDescription
from pickplace.nodes.lease import LeaseKeeper
from pickplace.nodes.robot import Robot, bricks_problem
from pickplace.sim.closed_loop import ClosedLoop
from pickplace.sim.plant import PlantOptions
from pickplace.sim.world import World


class RobotNode:
    """The `Robot` on a bus; see the module docstring."""

    def __init__(
        self,
        bus: Bus,
        keys: Keys,
        description: RobotDescription,
        q0: np.ndarray | None = None,
        plant_options: PlantOptions | None = None,
        controller: ControllerKind | None = None,
        lease: LeaseKeeper | None = None,
    ) -> None:
        self.bus = bus
        self.lease = lease  # when given, only its holder may replace the world
        self.keys = keys
        self.robot = Robot(description, q0, plant_options, controller)
        self.description = self.robot.description
        self._lock = threading.Lock()
        self._handles: list[Closeable] = [
            bus.subscribe(keys.joint_command, JointCommand, self._on_joint_command),
            bus.subscribe(keys.grip_command, GripCommand, self._on_grip_command),
            bus.serve(keys.world, WorldRequest, self._on_world),
        ]

    @property
    def loop(self) -> ClosedLoop:
        """The robot's closed loop (plant, controller, reference)."""
        return self.robot.loop

    @property
    def refusals(self) -> deque[str]:
        """Why the latest joint commands were refused (the robot's own checks), oldest first."""
        return self.robot.refusals

    @property
    def world(self) -> World:
        """The robot's bricks."""
        return self.robot.world

    # -- inputs ----------------------------------------------------------------------------

    def _on_joint_command(self, command: JointCommand) -> None:
        with self._lock:
            # applied at the start of the next tick (the arm does not move before it), so
            # the sender's request handler is not held up by the reference computation; a
            # command the robot's checks refuse is logged and the arm holds
            self.robot.command(command)

    def _on_grip_command(self, command: GripCommand) -> None:
        with self._lock:
            self.robot.grip(command)

    def _on_world(self, request: WorldRequest) -> WorldState | ErrorReply:
        if request.bricks is not None:
            # what is wrong with the bricks first, then whether the asker may set them
            problem = bricks_problem(request.bricks)
            if not problem and self.lease is not None:
                problem = self.lease.may_change_world(request.client_id, request.secret)
            if problem:
                return ErrorReply(problem)
        with self._lock:
            if request.bricks is not None:
                refused = self.robot.set_bricks(request.bricks)
                if refused:
                    return ErrorReply(refused)
            return WorldState(self.world.snapshot(), self.world.held)

    def release_all(self) -> None:
        """Drop whatever is held (the payload goes with it)."""
        with self._lock:
            self.robot.release_all()

    # -- stepping --------------------------------------------------------------------------

    def tick(self) -> JointState:
        """One control period: gripper commands, controller and plant, then publish."""
        with self._lock:
            state = self.robot.tick()
        self.bus.publish(self.keys.joint_state, state)
        return state

    def publish_state(self) -> None:
        """Publish the current state without stepping (so listeners learn q at start-up)."""
        with self._lock:
            state = self.robot.state
        self.bus.publish(self.keys.joint_state, state)

    def close(self) -> None:
        """Stop listening on the bus."""
        for handle in self._handles:
            handle.close()
        self._handles.clear()
