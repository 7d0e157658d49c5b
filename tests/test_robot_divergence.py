"""A robot node whose simulation diverges aborts the running goal with that reason, stops the
arm where it was last finite, and keeps serving (in process: robot node, motion server and
client on the local bus, all real)."""

from __future__ import annotations

import itertools
import math

import numpy as np

from pickplace.comm.messages import (
    ActionName,
    ErrorCode,
    GoalStatus,
    JointState,
    MoveToGoal,
    RestGoal,
)
from pickplace.model.loader import load_description
from pickplace.nodes.motion_client import MotionClient
from pickplace.nodes.system import InProcessSystem
from pickplace.sim.plant import PlantOptions

DESC = load_description()
WALL_TIMEOUT = 30.0  # [s] a deadline, not a timing: these goals end within simulated seconds


def test_diverging_robot_aborts_the_goal_with_the_reason_and_keeps_serving() -> None:
    states: list[JointState] = []
    # the controller's torques are 20x too large: measured to diverge 0.1 s into the goal
    light = PlantOptions(mass_scale=0.05)
    with (
        InProcessSystem(DESC, plant_options=light) as system,
        MotionClient(system.bus, system.keys) as client,
    ):
        client.add_state_listener(states.append)
        assert client.wait_for_server(5.0)
        client.acquire_lease()
        handle = client.send(
            ActionName.MOVE_TO, MoveToGoal(tolerance=0.01, timeout=10.0, position=(0.4, 0.1, 0.1))
        )
        assert handle.accepted, handle.reason
        result = client.wait(handle, WALL_TIMEOUT)
        assert result is not None
        assert result.status is GoalStatus.ABORTED
        assert result.code is ErrorCode.SIMULATION_DIVERGED
        assert result.message.startswith("simulation diverged at t = ")
        faults = [s for s in states if s.fault]
        assert faults and faults[0].fault == result.message
        assert f"at t = {faults[0].t:.2f} s" in result.message  # the clock went on to it
        assert result.duration < 10.0  # ended by the divergence, not by its timeout

        # it keeps serving: a new goal is accepted and ends, and the states stay finite
        second = client.send(ActionName.REST, RestGoal(timeout=5.0))
        assert second.accepted, second.reason
        # (this light plant diverges again within ticks: the result says so once more)
        second_result = client.wait(second, WALL_TIMEOUT)
        assert second_result is not None
        assert second_result.status is not GoalStatus.LOST  # the robot answered, not vanished
        assert any(s.t > faults[0].t for s in states)
        times = [s.t for s in states]
        assert all(b > a for a, b in itertools.pairwise(times))  # the clock goes on
        assert all(np.all(np.isfinite(s.q)) and np.all(np.isfinite(s.qd)) for s in states)
        # the state published with the fault is the arm stopped: zero speeds
        assert all(math.isclose(v, 0.0, abs_tol=0.0) for v in faults[0].qd)


def test_healthy_robot_publishes_no_fault() -> None:
    states: list[JointState] = []
    with InProcessSystem(DESC) as system, MotionClient(system.bus, system.keys) as client:
        client.add_state_listener(states.append)
        assert client.wait_for_server(5.0)
        client.acquire_lease()
        handle = client.send(
            ActionName.MOVE_TO, MoveToGoal(tolerance=0.01, timeout=10.0, position=(0.4, 0.1, 0.1))
        )
        result = client.wait(handle, WALL_TIMEOUT)
        assert result is not None and result.status is GoalStatus.SUCCEEDED
        assert states and not any(s.fault for s in states)
