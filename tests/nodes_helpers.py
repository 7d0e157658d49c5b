"""Helpers for the node tests: free loopback ports and a robot + motion server + client harness.

The harness runs the same tests over both buses:
- "local": `InProcessSystem` (LocalBus; the robot ticks whenever the client waits);
- "zenoh": two Zenoh peer sessions in this process on 127.0.0.1 (free ports chosen at run
  time, multicast scouting off), the robot side paced in a background thread.
Every session listens on an explicit loopback endpoint: a Zenoh peer given no listen endpoint
listens on every interface (`tcp/[::]:0`), which these tests must not do.
"""

from __future__ import annotations

import contextlib
import socket
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
import pytest

from pickplace.comm.bus import Bus, Keys
from pickplace.comm.codec import decode
from pickplace.comm.messages import (
    ActionName,
    Brick,
    ErrorReply,
    GoalRequest,
    GoalResponse,
    JointState,
    MessageError,
    Result,
    WorldRequest,
    WorldState,
)
from pickplace.comm.zenoh_bus import ZenohBus, ZenohOptions
from pickplace.model.arm import Arm
from pickplace.model.description import RobotDescription
from pickplace.nodes.motion_client import GoalHandle, MotionClient
from pickplace.nodes.robot_node import RobotNode
from pickplace.nodes.system import InProcessSystem, run_paced, start_robot_side

BUS_KINDS = ("local", pytest.param("zenoh", marks=pytest.mark.zenoh))
ZENOH_SPEED = 10.0  # simulated seconds per wall second of the paced robot thread
WALL_TIMEOUT = 20.0  # [s] deadline of any one wait in these tests (they pass far sooner)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bound to port 0, then closed)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def loopback_endpoint(port: int | None = None) -> str:
    """A Zenoh endpoint on 127.0.0.1 (a free port unless given)."""
    return f"tcp/127.0.0.1:{free_port() if port is None else port}"


def zenoh_peer(listen: str, connect: tuple[str, ...] = ()) -> ZenohBus:
    """A Zenoh peer listening on `listen` only (loopback), connecting to `connect`."""
    return ZenohBus(ZenohOptions(listen=(listen,), connect=connect))


def speed(state: JointState) -> float:
    """[rad/s] the largest joint speed of a state."""
    return float(np.max(np.abs(state.qd)))


@dataclass
class Harness:
    """A robot side and a MotionClient on one of the two buses."""

    kind: str
    bus: Bus  # the client's bus
    keys: Keys
    client: MotionClient
    robot: RobotNode  # in this process on both buses (the Zenoh robot runs in a thread)
    description: RobotDescription
    arm: Arm
    states: list[JointState] = field(default_factory=list)  # every state the client received
    # every Result published on each action's result topic, recorded from before the client
    # saw the server (so no result can slip past a subscription still being declared)
    results: dict[ActionName, list[Result]] = field(default_factory=dict)

    def now(self) -> float:
        """[s] simulated time of the last joint state received."""
        assert self.client.last_state is not None
        return self.client.last_state.t

    def wait(self, predicate: Callable[[], bool], what: str, timeout: float = WALL_TIMEOUT):
        """Wait for `predicate` with a deadline; fail naming `what` if it never holds."""
        assert self.bus.wait_until(predicate, timeout), f"timed out waiting for {what}"

    def advance(self, seconds: float) -> JointState:
        """Wait until `seconds` of simulated time have passed; the last state then."""
        t_end = self.now() + seconds
        self.wait(lambda: self.now() >= t_end - 1e-9, f"simulated time {t_end:.2f} s")
        assert self.client.last_state is not None
        return self.client.last_state

    def result(self, handle: GoalHandle, timeout: float = WALL_TIMEOUT) -> Result:
        """The goal's terminal result (it must arrive within `timeout` wall seconds)."""
        assert handle.accepted, f"goal rejected: {handle.code} {handle.reason}"
        result = self.client.wait(handle, timeout)
        assert result is not None, "no result before the deadline"
        return result

    def ee(self, state: JointState) -> np.ndarray:
        """[m] (3,) end-effector position of a state."""
        return self.arm.ee_position(np.array(state.q))

    def world(self, bricks: tuple[Brick, ...] | None = None) -> WorldState:
        """The robot's world (replaced by `bricks` first when given, under the lease)."""
        request = WorldRequest(bricks, self.client.client_id, self.client.credential.secret)
        return self.bus.request(self.keys.world, request, WorldState, 2.0)

    def goal_request(self, action: ActionName, request: GoalRequest) -> GoalResponse:
        """Send a hand-made GoalRequest to an action's send_goal server; its reply."""
        key = self.keys.action(action.value, "send_goal")
        return self.bus.request(key, request, GoalResponse, 2.0)

    def raw_goal(self, action: ActionName, data: bytes) -> ErrorReply | GoalResponse:
        """Send raw bytes to an action's send_goal server over Zenoh; its decoded reply."""
        assert isinstance(self.bus, ZenohBus), "raw packets exist only on the Zenoh boundary"
        reply = self.bus.request_bytes(self.keys.action(action.value, "send_goal"), data, 2.0)
        try:
            return decode(reply, GoalResponse)
        except MessageError:
            return decode(reply, ErrorReply)

    def published_result(self, action: ActionName, goal_id: str) -> Result:
        """Wait for the Result of `goal_id` on the action's result topic (any client's goal)."""
        seen = self.results[action]

        def find() -> Result | None:
            return next((r for r in list(seen) if r.goal_id == goal_id), None)

        self.wait(lambda: find() is not None, f"the result of {goal_id}")
        result = find()
        assert result is not None
        return result


def record_results(bus: Bus, keys: Keys) -> dict[ActionName, list[Result]]:
    """Subscribe to every action's result topic; the lists fill as results are published."""
    recorded: dict[ActionName, list[Result]] = {}
    for action in ActionName:
        seen: list[Result] = []

        bus.subscribe(keys.action(action.value, "result"), Result, seen.append)
        recorded[action] = seen
    return recorded


@contextlib.contextmanager
def local_harness(description: RobotDescription) -> Iterator[Harness]:
    """Robot, motion server and client in process on a LocalBus."""
    with InProcessSystem(description) as system:
        results = record_results(system.bus, system.keys)
        client = MotionClient(system.bus, system.keys)
        harness = Harness(
            "local",
            system.bus,
            system.keys,
            client,
            system.side.robot,
            description,
            Arm(description),
            results=results,
        )
        client.add_state_listener(harness.states.append)
        try:
            assert client.wait_for_server(WALL_TIMEOUT)
            yield harness
        finally:
            client.close()


@contextlib.contextmanager
def zenoh_harness(description: RobotDescription) -> Iterator[Harness]:
    """Robot side on one Zenoh peer (paced thread), client on another, both on 127.0.0.1."""
    keys = Keys("crane")
    robot_endpoint = loopback_endpoint()
    stop = threading.Event()
    with contextlib.ExitStack() as stack:
        robot_bus = stack.enter_context(zenoh_peer(robot_endpoint))
        side = start_robot_side(robot_bus, keys, description)
        stack.callback(side.close)
        thread = threading.Thread(
            target=run_paced, args=(side.robot, ZENOH_SPEED, stop), name="robot", daemon=True
        )
        thread.start()

        def stop_thread() -> None:
            stop.set()
            thread.join(timeout=10.0)
            assert not thread.is_alive(), "the paced robot thread did not stop"

        stack.callback(stop_thread)  # runs before side.close and robot_bus.close
        client_bus = stack.enter_context(zenoh_peer(loopback_endpoint(), (robot_endpoint,)))
        results = record_results(client_bus, keys)
        client = stack.enter_context(MotionClient(client_bus, keys))
        harness = Harness(
            "zenoh",
            client_bus,
            keys,
            client,
            side.robot,
            description,
            Arm(description),
            results=results,
        )
        client.add_state_listener(harness.states.append)
        assert client.wait_for_server(WALL_TIMEOUT), "the client never saw the robot"
        yield harness


@contextlib.contextmanager
def open_harness(kind: str, description: RobotDescription) -> Iterator[Harness]:
    """`local_harness` or `zenoh_harness` by name; its client holds the robot's lease (the
    robot takes goals from the holder only)."""
    opener = local_harness if kind == "local" else zenoh_harness
    with opener(description) as harness:
        harness.client.acquire_lease()
        yield harness
