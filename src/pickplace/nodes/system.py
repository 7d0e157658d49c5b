"""Putting nodes together: everything in one process, or the robot side standalone.

In process, the robot ticks whenever a client waits (`LocalBus` spinner): as fast as the
simulation goes, deterministic. Standalone, a loop ticks it at `speed` times real time on a
Zenoh bus until stopped (Ctrl-C or `stop.set()`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from pickplace.comm.bus import Bus, Keys
from pickplace.comm.local_bus import LocalBus
from pickplace.comm.messages import JointState
from pickplace.errors import ConfigError
from pickplace.model.controller_kind import ControllerKind
from pickplace.model.description import RobotDescription
from pickplace.nodes.lease import LeaseKeeper
from pickplace.nodes.motion_server import MotionServer
from pickplace.nodes.robot_node import RobotNode
from pickplace.sim.plant import PlantOptions

DEFAULT_ROBOT_NAME = "crane"


@dataclass(frozen=True)
class RobotSide:
    """The robot node and its motion server on one bus."""

    robot: RobotNode
    server: MotionServer
    lease: LeaseKeeper

    def close(self) -> None:
        """Stop the nodes and the lease (the bus stays open)."""
        self.server.close()
        self.robot.close()
        self.lease.close()


def start_robot_side(
    bus: Bus,
    keys: Keys,
    description: RobotDescription,
    plant_options: PlantOptions | None = None,
    controller: ControllerKind | None = None,
) -> RobotSide:
    """Create the lease keeper, the robot node and the motion server on `bus` and publish
    the first state.

    `controller` None runs the description's controller."""
    lease = LeaseKeeper(bus, keys)
    node = RobotNode(
        bus, keys, description, plant_options=plant_options, controller=controller, lease=lease
    )
    lease.instance = node.robot.instance  # a lease names the robot run that granted it
    server = MotionServer(bus, keys, description, lease=lease)
    node.publish_state()
    return RobotSide(node, server, lease)


class InProcessSystem:
    """Robot, motion server and a local bus in this process; a context manager.

    The robot ticks as fast as it can whenever a client waits, or, with `speed`, no faster
    than `speed` times real time (to watch it, or to mimic a real robot's pace).
    """

    def __init__(
        self,
        description: RobotDescription,
        robot_name: str = DEFAULT_ROBOT_NAME,
        plant_options: PlantOptions | None = None,
        speed: float | None = None,
        controller: ControllerKind | None = None,
    ) -> None:
        if speed is not None and not speed > 0:
            raise ConfigError(f"speed must be > 0, got {speed}")
        self.bus = LocalBus()
        self.keys = Keys(robot_name)
        self.side = start_robot_side(self.bus, self.keys, description, plant_options, controller)
        robot_node = self.side.robot
        tick = robot_node.tick if speed is None else _paced(robot_node, speed)
        self._spinner = self.bus.add_spinner(tick)

    def __enter__(self) -> InProcessSystem:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the nodes and the bus."""
        self._spinner.close()
        self.side.close()
        self.bus.close()


def _paced(robot: RobotNode, speed: float) -> Callable[[], None]:
    """`robot.tick` that sleeps to keep simulated time at `speed` times wall time."""
    period = robot.description.dt / speed  # [s] wall per tick
    schedule = {"next": time.monotonic()}

    def tick() -> None:
        robot.tick()
        schedule["next"] = max(schedule["next"] + period, time.monotonic() - period)
        delay = schedule["next"] - time.monotonic()
        if delay > 0:
            time.sleep(delay)

    return tick


def run_paced(
    robot: RobotNode,
    speed: float,
    stop: threading.Event,
    on_tick: Callable[[JointState], None] | None = None,
) -> None:
    """Tick `robot` at `speed` times real time until `stop` is set.

    Ticks follow a fixed schedule from the start; when the loop falls behind it ticks without
    sleeping until it is back on schedule, so simulated time keeps its pace on average.
    `on_tick(state)` runs after each tick, on this thread (e.g. a recorder).
    """
    if not speed > 0:
        raise ConfigError(f"speed must be > 0, got {speed}")
    period = robot.description.dt / speed  # [s] wall per tick
    start = time.monotonic()
    k = 0
    while not stop.is_set():
        state = robot.tick()
        if on_tick is not None:
            on_tick(state)
        k += 1
        delay = start + k * period - time.monotonic()
        if delay > 0:
            stop.wait(delay)
