"""The robot checks every joint command itself: limits, the table, finite values."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from pickplace.comm.bus import Keys
from pickplace.comm.local_bus import LocalBus
from pickplace.comm.messages import JointCommand, JointState, ReferenceMode
from pickplace.model.description import RobotDescription
from pickplace.model.reference_kind import ReferenceKind
from pickplace.nodes.command_guard import CommandGuard
from pickplace.nodes.robot_node import RobotNode

KEYS = Keys("crane")
TABLE_MARGIN = 1e-6  # [m] as documented for the guard


def _below_table_q(description: RobotDescription) -> np.ndarray:
    """q2 and q3 at their lower limits: the arm folds down past the table (about 15 cm)."""
    return np.array([0.0, description.lower[1], description.lower[2], 0.0, 0.0, 0.0])


def _move(q: np.ndarray, kind: ReferenceKind = ReferenceKind.STEP) -> JointCommand:
    return JointCommand(ReferenceMode.MOVE, kind, tuple(float(v) for v in q))


def test_a_target_with_the_end_effector_below_the_table_is_refused(
    description: RobotDescription, dh_frames: Callable[[np.ndarray], list[np.ndarray]]
) -> None:
    q = _below_table_q(description)
    ee_z = dh_frames(q)[-1][2, 3]  # the independent DH chain of conftest
    assert ee_z < -0.10
    verdict = CommandGuard(description).check(_move(q), np.array(description.rest_q))
    assert not verdict.allowed
    assert "end effector" in verdict.reason
    assert f"{-ee_z * 100:.1f} cm below the table" in verdict.reason


def test_the_guard_agrees_with_an_independent_chain_on_random_targets(
    description: RobotDescription,
    sample_q: Callable[[np.random.Generator, int], np.ndarray],
    dh_frames: Callable[[np.ndarray], list[np.ndarray]],
) -> None:
    guard = CommandGuard(description)
    rest = np.array(description.rest_q)
    rng = np.random.default_rng(9)
    refused = 0
    for q in sample_q(rng, 400):
        # DH frame i-1 holds joint i's origin; frame 6 is the end effector
        heights = [frame[2, 3] for frame in dh_frames(q)]
        safe = bool(min(heights) >= -TABLE_MARGIN)
        verdict = guard.check(_move(q), rest)
        assert verdict.allowed is safe, (q, heights, verdict.reason)
        refused += not safe
    assert 10 < refused < 390  # both kinds were drawn


@pytest.mark.parametrize(
    ("joint", "value", "message"),
    [
        (1, 1.7, "joint 2 target +1.7000 rad is outside its limits"),
        (2, -2.2, "joint 3 target -2.2000 rad is outside its limits"),
        (0, math.nan, "not 6 finite angles"),
        (4, math.inf, "not 6 finite angles"),
    ],
)
def test_targets_outside_the_limits_or_not_finite_are_refused(
    description: RobotDescription, joint: int, value: float, message: str
) -> None:
    q = np.array(description.rest_q, dtype=float)
    q[joint] = value
    verdict = CommandGuard(description).check(_move(q), np.array(description.rest_q))
    assert not verdict.allowed
    assert message in verdict.reason


def test_hold_and_the_rest_pose_are_allowed(description: RobotDescription) -> None:
    guard = CommandGuard(description)
    rest = np.array(description.rest_q)
    hold = JointCommand(ReferenceMode.HOLD, ReferenceKind.STEP, (math.nan,) * 6)
    assert guard.check(hold, rest).allowed
    assert guard.check(_move(rest, ReferenceKind.SMOOTH), rest).allowed


def test_the_robot_node_refuses_a_bad_command_logs_it_and_holds(
    description: RobotDescription, caplog: pytest.LogCaptureFixture
) -> None:
    bus = LocalBus()
    robot = RobotNode(bus, KEYS, description)
    states: list[JointState] = []
    bus.subscribe(KEYS.joint_state, JointState, states.append)
    # first a legitimate move, so that holding is visible as a change of reference
    target = np.array(description.rest_q) + np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    bus.publish(KEYS.joint_command, _move(target, ReferenceKind.SMOOTH))
    for _ in range(10):
        robot.tick()
    moving = states[-1]
    assert moving.q_ref != tuple(description.rest_q)
    with caplog.at_level("WARNING"):
        bus.publish(KEYS.joint_command, _move(_below_table_q(description)))
        for _ in range(100):
            robot.tick()
    assert "below the table" in robot.refusals[-1]
    assert any("refused joint command" in r.getMessage() for r in caplog.records)
    # held: the arm braked and stopped short of the smooth target, nowhere near the bad one
    last = states[-1]
    assert float(np.max(np.abs(last.qd))) < 1e-3
    assert abs(last.q[0] - target[0]) > 0.1
    assert last.q[1] > description.lower[1] + 0.5
    bus.close()
