"""Closed-form inverse kinematics: round trips, the nearest solution, limits and failures."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from pickplace.errors import UnreachableError, UnreachableReason
from pickplace.model.angles import nearest_equivalent, wrap_to_pi
from pickplace.model.arm import Arm

N_CONFIGS = 1000
POSE_TOL = 1e-9  # [m] and [-]: entries of fk(solution) - T
ANGLE_TOL = 1e-7  # [rad] the original configuration among the solutions


def _angle_gap(q: np.ndarray, original: np.ndarray, unlimited: np.ndarray) -> float:
    """[rad] largest joint difference, modulo 2 pi on the unlimited joints."""
    diff = q - original
    diff = np.where(unlimited, wrap_to_pi(diff), diff)
    return float(np.max(np.abs(diff)))


def _within_limits(q: np.ndarray, description) -> bool:
    return bool(np.all(description.lower <= q) and np.all(q <= description.upper))


def _pose(position, rotation=None) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = position
    if rotation is not None:
        T[:3, :3] = rotation
    return T


def test_round_trip_over_random_configurations(arm, description, sample_q):
    rng = np.random.default_rng(20)
    unlimited = ~description.limited
    worst_pose, worst_gap, counts = 0.0, 0.0, set()
    for q in sample_q(rng, N_CONFIGS):
        T = arm.fk(q)
        solutions = arm.ik(T)
        counts.add(len(solutions))
        assert solutions, f"no solution for q = {q}"
        for s in solutions:
            assert s.shape == (6,)
            assert _within_limits(s, description)
            # unlimited joints come back in [-pi, pi)
            assert np.all(-math.pi <= s[unlimited]) and np.all(s[unlimited] < math.pi)
            worst_pose = max(worst_pose, float(np.max(np.abs(arm.fk(s) - T))))
        gap = min(_angle_gap(s, q, unlimited) for s in solutions)
        worst_gap = max(worst_gap, gap)
    assert worst_pose < POSE_TOL
    assert worst_gap < ANGLE_TOL
    assert max(counts) >= 2  # the wrist flip (q4 + pi, -q5, q6 + pi) always doubles them


def test_solutions_are_distinct(arm, sample_q):
    rng = np.random.default_rng(21)
    for q in sample_q(rng, 100):
        solutions = arm.ik(arm.fk(q))
        for i, a in enumerate(solutions):
            for b in solutions[i + 1 :]:
                assert np.max(np.abs(a - b)) > 1e-6


def test_ik_nearest_returns_the_solution_nearest_the_reference(arm, description, sample_q):
    rng = np.random.default_rng(22)
    unlimited = ~description.limited
    targets, refs = sample_q(rng, 300), sample_q(rng, 300)
    refs[:, unlimited] += rng.uniform(-3 * math.pi, 3 * math.pi, (300, int(unlimited.sum())))
    for q, q_ref in zip(targets, refs, strict=True):
        T = arm.fk(q)
        best = arm.ik_nearest(T, q_ref)
        np.testing.assert_allclose(arm.fk(best), T, rtol=0, atol=POSE_TOL)
        assert _within_limits(best, description)
        # each unlimited joint turns the shorter way from the reference
        assert np.all(np.abs(best - q_ref)[unlimited] <= math.pi + 1e-12)
        # and no solution, shifted by any whole turns, is nearer
        nearest = min(
            float(np.linalg.norm(nearest_equivalent(s, q_ref, unlimited) - q_ref))
            for s in arm.ik(T)
        )
        assert float(np.linalg.norm(best - q_ref)) <= nearest + 1e-12


def test_ik_nearest_from_the_target_itself_returns_it(arm, sample_q):
    rng = np.random.default_rng(23)
    for q in sample_q(rng, 200):
        np.testing.assert_allclose(arm.ik_nearest(arm.fk(q), q), q, rtol=0, atol=ANGLE_TOL)


def test_joint_1_turns_the_shorter_way(arm, description):
    # from q1 = 3.0 to a target whose q1 = -3.0: going down to -3.0 turns 6.0 rad, going up to
    # 2 pi - 3.0 = 3.2832 turns 0.2832 rad
    target = np.array([-3.0, 1.0, -1.0, 0.3, 0.5, 0.2])
    q_ref = np.array([3.0, 1.0, -1.0, 0.3, 0.5, 0.2])
    best = arm.ik_nearest(arm.fk(target), q_ref)
    assert best[0] == pytest.approx(2 * math.pi - 3.0, abs=1e-9)
    np.testing.assert_allclose(best[1:], target[1:], rtol=0, atol=1e-9)
    # the wrist joints, unlimited too, also unwrap: a reference a whole turn away
    q_ref_turned = target + np.array([0.0, 0.0, 0.0, 2 * math.pi, 0.0, -4 * math.pi])
    best = arm.ik_nearest(arm.fk(target), q_ref_turned)
    np.testing.assert_allclose(best, q_ref_turned, rtol=0, atol=1e-9)


# -- unreachable poses -------------------------------------------------------------------
# The wrist centre sits on the shoulder's circle of reach |a2 - a3| = 0.2 .. a2 + a3 = 0.8 m
# around the shoulder (rho, z) = (a1, d1) = (-0.15, 0.2) (or, turned by pi, (0.15, 0.2)).

UNREACHABLE = [
    ("too-far", (2.0, 0.0, 0.2), UnreachableReason.TOO_FAR),
    ("too-far-diagonal", (0.6, 0.6, 0.6), UnreachableReason.TOO_FAR),
    ("too-close", (0.01, 0.0, 0.2), UnreachableReason.TOO_CLOSE),
    ("on-the-axis", (0.0, 0.0, 0.25), UnreachableReason.TOO_CLOSE),
    ("too-high", (0.3, 0.0, 1.2), UnreachableReason.TOO_HIGH),
    ("too-low", (0.3, 0.0, -0.7), UnreachableReason.TOO_LOW),
    # within the circle of reach but only with q2 below pi/6 (q2 = 0, q3 = -0.3 reaches it)
    ("limits-q2", (-0.15 + 0.3 + 0.5 * math.cos(0.3), 0.0, 0.2 - 0.5 * math.sin(0.3)), None),
    # at table height, nearer than the annulus [0.26, 0.51] m allows
    ("limits-table-near", (0.2, 0.0, 0.05), UnreachableReason.JOINT_LIMITS),
    ("limits-table-far", (0.0, -0.6, 0.05), UnreachableReason.JOINT_LIMITS),
]


@pytest.mark.parametrize(
    ("position", "reason"),
    [(p, r or UnreachableReason.JOINT_LIMITS) for _, p, r in UNREACHABLE],
    ids=[name for name, _, _ in UNREACHABLE],
)
def test_unreachable_positions_say_why(arm, position, reason):
    T = _pose(position)
    assert arm.ik(T) == []
    with pytest.raises(UnreachableError) as info:
        arm.ik_nearest(T, arm.description.rest_q)
    assert info.value.reason is reason
    assert reason.value in str(info.value)


# the bound each refusal names, from the geometry above: reach radii a2 + a3 = 0.8 m and
# |a2 - a3| = 0.2 m about the shoulder, heights d1 -+ 0.8 m = -0.6 .. 1 m, q2 in [pi/6, pi/2]
# and q3 in [-2 pi/3, -pi/8] (4 significant digits)
Q2_LIMITS = "[0.5236, 1.571]"
Q3_LIMITS = "[-2.094, -0.3927]"
BOUNDS = {
    "too-far": ["exceeds the reach radius a2 + a3 = 0.8 m"],
    "too-far-diagonal": ["exceeds the reach radius a2 + a3 = 0.8 m"],
    "too-close": ["is below the inner reach radius |a2 - a3| = 0.2 m"],
    "on-the-axis": ["is below the inner reach radius |a2 - a3| = 0.2 m"],
    "too-high": ["z = 1.2 m is above the highest reach d1 + a2 + a3 = 1 m"],
    "too-low": ["z = -0.7 m is below the lowest reach d1 - a2 - a3 = -0.6 m"],
    "limits-q2": [f"rad outside {Q2_LIMITS}"],
    "limits-table-near": [f"j2 = -2.041 rad outside {Q2_LIMITS}", f"rad outside {Q3_LIMITS}"],
    "limits-table-far": [f"rad outside {Q2_LIMITS}", f"rad outside {Q3_LIMITS}"],
}


@pytest.mark.parametrize(
    ("name", "position"), [(n, p) for n, p, _ in UNREACHABLE], ids=[n for n, _, _ in UNREACHABLE]
)
def test_unreachable_positions_name_the_target_and_the_bound(arm, name, position):
    """One line in the `what: value and bound` form: the position, the reason, then the
    quantity that is out and the bound it passes."""
    with pytest.raises(UnreachableError) as info:
        arm.ik_nearest(_pose(position), arm.description.rest_q)
    message = str(info.value)
    assert "\n" not in message
    x, y, z = position
    assert message.startswith(
        f"position ({x:.4g}, {y:.4g}, {z:.4g}) m {info.value.reason.predicate}: "
    )
    for bound in BOUNDS[name]:
        assert bound in message, message


@pytest.mark.parametrize(("z", "reason"), [(1.0 + 1e-9, "highest"), (-0.6 - 1e-12, "lowest")])
def test_a_height_just_past_the_reach_does_not_read_as_on_it(arm, z, reason):
    with pytest.raises(UnreachableError) as info:
        arm.ik_nearest(_pose((0.3, 0.0, z)), arm.description.rest_q)
    found = re.search(rf"z = (\S+) m is \w+ the {reason} reach [^=]+= (\S+) m", str(info.value))
    assert found is not None, str(info.value)
    value, bound = float(found[1]), float(found[2])
    assert value != bound and (value > bound) == (reason == "highest")
    assert abs(value - z) <= 1e-9 * abs(z)  # printed with the digits that tell it apart


def test_a_pose_only_a_limited_wrist_cannot_take_names_that_joint(description):
    # j5 limited to [-0.5, 0.5] rad: a pose made with q5 = 1.2 (or its flip -1.2) is out
    joints = list(description.joints)
    joints[4] = dataclasses.replace(joints[4], lower=-0.5, upper=0.5)
    arm = Arm(dataclasses.replace(description, joints=tuple(joints)))
    q = np.array([0.7, 1.0, -1.0, -0.4, 1.2, 2.5])
    T = arm.fk(q)
    assert arm.ik(T) == []
    with pytest.raises(UnreachableError) as info:
        arm.ik_nearest(T, q)
    assert info.value.reason is UnreachableReason.JOINT_LIMITS
    message = str(info.value)
    assert message.startswith("pose at (")
    name = description.joints[4].name
    assert f"{name} = 1.2 rad outside [-0.5, 0.5]" in message
    assert f"{name} = -1.2 rad outside [-0.5, 0.5]" in message
    assert description.joints[1].name + " =" not in message  # the arm itself reaches it


def test_reference_configuration_must_be_finite(arm):
    T = arm.fk(arm.description.rest_q)
    for q_ref in (np.full(6, math.nan), np.zeros(5), np.array([0, 1, -1, math.inf, 0, 0.0])):
        with pytest.raises(UnreachableError) as info:
            arm.ik_nearest(T, q_ref)
        assert info.value.reason is UnreachableReason.NON_FINITE


def _bad_poses(arm):
    good = arm.fk(arm.description.rest_q)
    nan, inf = good.copy(), good.copy()
    nan[0, 3] = math.nan
    inf[1, 1] = math.inf
    scaled = good.copy()
    scaled[:3, :3] *= 2.0
    mirrored = good.copy()
    mirrored[:3, 0] *= -1.0  # det R = -1
    last_row = good.copy()
    last_row[3, 0] = 0.5
    return [
        ("nan", nan, UnreachableReason.NON_FINITE),
        ("inf", inf, UnreachableReason.NON_FINITE),
        ("scaled", scaled, UnreachableReason.NOT_A_ROTATION),
        ("mirrored", mirrored, UnreachableReason.NOT_A_ROTATION),
        ("last-row", last_row, UnreachableReason.NOT_A_ROTATION),
        ("3x3", good[:3, :3], UnreachableReason.NOT_A_ROTATION),
    ]


@pytest.mark.parametrize(
    "case", range(6), ids=["nan", "inf", "scaled", "mirrored", "last-row", "3x3"]
)
def test_malformed_poses_raise_from_both_entry_points(arm, case):
    _, T, reason = _bad_poses(arm)[case]
    with pytest.raises(UnreachableError) as info:
        arm.ik(T)
    assert info.value.reason is reason
    with pytest.raises(UnreachableError) as info:
        arm.ik_nearest(T, arm.description.rest_q)
    assert info.value.reason is reason


# -- joint limits and singularities ------------------------------------------------------


def _limit_configurations(description):
    lo, hi = description.lower, description.upper
    mid2, mid3 = 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2])
    rows = [(q2, mid3) for q2 in (lo[1], hi[1])] + [(mid2, q3) for q3 in (lo[2], hi[2])]
    rows += [(q2, q3) for q2 in (lo[1], hi[1]) for q3 in (lo[2], hi[2])]  # the corners
    return [np.array([0.7, q2, q3, -0.4, 1.1, 2.5]) for q2, q3 in rows]


def test_poses_right_at_the_q2_q3_limits_are_solved_within_limits(arm, description):
    unlimited = ~description.limited
    for q in _limit_configurations(description):
        T = arm.fk(q)
        solutions = arm.ik(T)
        assert solutions, f"no solution at the limit q = {q}"
        for s in solutions:
            assert _within_limits(s, description), s
            np.testing.assert_allclose(arm.fk(s), T, rtol=0, atol=POSE_TOL)
        assert min(_angle_gap(s, q, unlimited) for s in solutions) < ANGLE_TOL
        best = arm.ik_nearest(T, q)
        assert _within_limits(best, description)
        np.testing.assert_allclose(best, q, rtol=0, atol=ANGLE_TOL)


def test_poses_just_beyond_the_limits_are_refused(arm, description):
    lo, hi = description.lower, description.upper
    for index, value in (
        (1, lo[1] - 1e-4),
        (1, hi[1] + 1e-4),
        (2, lo[2] - 1e-4),
        (2, hi[2] + 1e-4),
    ):
        q = np.array([0.7, 1.0, -1.0, -0.4, 1.1, 2.5])
        q[index] = value
        for s in arm.ik(arm.fk(q)):  # any other branch that reaches it is within limits
            assert _within_limits(s, description)
            assert _angle_gap(s, q, ~description.limited) > 1e-5


@pytest.mark.parametrize("q5", [0.0, math.pi, 1e-12, -1e-10])
def test_singular_wrist_still_reproduces_the_pose(arm, description, q5):
    rng = np.random.default_rng(24)
    for _ in range(20):
        q = np.array([rng.uniform(-3, 3), 1.0, -1.2, rng.uniform(-3, 3), q5, rng.uniform(-3, 3)])
        T = arm.fk(q)
        solutions = arm.ik(T)
        assert solutions
        for s in solutions:
            assert _within_limits(s, description)
            np.testing.assert_allclose(arm.fk(s), T, rtol=0, atol=POSE_TOL)
        best = arm.ik_nearest(T, q)
        np.testing.assert_allclose(arm.fk(best), T, rtol=0, atol=POSE_TOL)


def test_singular_wrist_keeps_the_reference_q4(arm):
    # at q5 = 0 only q4 + q6 is fixed: the nearest solution keeps q4 where the reference has it
    target = np.array([0.5, 1.0, -1.2, 0.9, 0.0, -0.4])
    q_ref = np.array([0.5, 1.0, -1.2, 1.3, 0.0, 0.0])
    best = arm.ik_nearest(arm.fk(target), q_ref)
    np.testing.assert_allclose(arm.fk(best), arm.fk(target), rtol=0, atol=POSE_TOL)
    assert best[3] == pytest.approx(1.3, abs=1e-12)
    assert best[3] + best[5] == pytest.approx(0.9 - 0.4, abs=1e-9)


@pytest.mark.parametrize("turns", [-2, -1, 1, 2, 3])
def test_limits_given_whole_turns_away_describe_the_same_arm(description, sample_q, turns):
    # q2 and q3 limits shifted by 2 pi k: the same reachable poses, the solutions shifted by
    # 2 pi k into the limits (atan2 gives angles near 0, so k up to 3 needs a real unwrap)
    shift = 2 * math.pi * turns
    joints = list(description.joints)
    for i in (1, 2):
        joints[i] = dataclasses.replace(
            joints[i], lower=joints[i].lower + shift, upper=joints[i].upper + shift
        )
    turned = dataclasses.replace(description, joints=tuple(joints))
    arm = Arm(turned)
    rng = np.random.default_rng(25)
    for q in sample_q(rng, 100):
        q_turned = q + np.array([0, shift, shift, 0, 0, 0])
        T = arm.fk(q_turned)
        solutions = arm.ik(T)
        assert solutions
        for s in solutions:
            assert _within_limits(s, turned)
            np.testing.assert_allclose(arm.fk(s), T, rtol=0, atol=POSE_TOL)
        np.testing.assert_allclose(arm.ik_nearest(T, q_turned), q_turned, rtol=0, atol=ANGLE_TOL)
