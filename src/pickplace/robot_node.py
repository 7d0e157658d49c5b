"""The robot node: the `Robot` (plant, controller and world) on the bus, one tick at a time.

It takes joint commands and gripper commands from the bus, and publishes the joint state and
the clock every tick. It never blocks: whoever runs it calls `tick()` (the local bus's
spinner in process, or a paced loop in a standalone process).
"""

from __future__ import annotations

import threading

import numpy as np

from pickplace.bus import Bus, Closeable, Keys
from pickplace.controller import ControllerKind
from pickplace.description import RobotDescription
from pickplace.messages import (
    Clock,
    ErrorReply,
    GripCommand,
    JointCommand,
    JointState,
    MessageError,
    WorldRequest,
    WorldState,
    decode,
    encode,
)
from pickplace.plant import PlantOptions
from pickplace.robot import Robot
from pickplace.simulation import ClosedLoop
from pickplace.world import World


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
    ) -> None:
        self.bus = bus
        self.keys = keys
        self.description = description
        self.robot = Robot(description, q0, plant_options, controller)
        self._lock = threading.Lock()
        self._handles: list[Closeable] = [
            bus.subscribe(keys.joint_command, self._on_joint_command),
            bus.subscribe(keys.grip_command, self._on_grip_command),
            bus.serve(keys.world, self._on_world),
        ]

    @property
    def loop(self) -> ClosedLoop:
        """The robot's closed loop (plant, controller, reference)."""
        return self.robot.loop

    @property
    def world(self) -> World:
        """The robot's bricks."""
        return self.robot.world

    # -- inputs ----------------------------------------------------------------------------

    def _on_joint_command(self, data: bytes) -> None:
        try:
            command = decode(data, JointCommand)
        except MessageError:
            return  # a malformed command is ignored; the arm keeps its reference
        with self._lock:
            # applied at the start of the next tick (the arm does not move before it), so
            # the sender's request handler is not held up by the reference computation; a
            # target outside the joint limits is ignored
            self.robot.command(command)

    def _on_grip_command(self, data: bytes) -> None:
        try:
            command = decode(data, GripCommand)
        except MessageError:
            return
        with self._lock:
            self.robot.grip(command)

    def _on_world(self, data: bytes) -> bytes:
        try:
            request = decode(data, WorldRequest)
        except MessageError as exc:
            return encode(ErrorReply(str(exc)))
        with self._lock:
            if request.bricks is not None:
                refused = self.robot.set_bricks(request.bricks)
                if refused:
                    return encode(ErrorReply(refused))
            return encode(WorldState(self.world.snapshot(), self.world.held))

    def release_all(self) -> None:
        """Drop whatever is held (the payload goes with it)."""
        with self._lock:
            self.robot.release_all()

    # -- stepping --------------------------------------------------------------------------

    def tick(self) -> JointState:
        """One control period: gripper commands, controller and plant, then publish."""
        with self._lock:
            state = self.robot.tick()
        self.bus.publish(self.keys.joint_state, encode(state))
        self.bus.publish(self.keys.clock, encode(Clock(state.t)))
        return state

    def publish_state(self) -> None:
        """Publish the current state without stepping (so listeners learn q at start-up)."""
        with self._lock:
            state = self.robot.state
        self.bus.publish(self.keys.joint_state, encode(state))

    def close(self) -> None:
        """Stop listening on the bus."""
        for handle in self._handles:
            handle.close()
        self._handles.clear()
