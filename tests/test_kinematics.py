"""Forward kinematics and the Jacobian, checked against an independent DH product and FD."""

from __future__ import annotations

import math

import numpy as np
import pytest

N_CONFIGS = 1000
FK_TOL = 1e-12  # [m] and [-]: entries of the 4x4 pose
FD_STEP = 1e-6  # [rad] central finite-difference step
JAC_TOL = 1e-8  # [m/rad] and [rad/rad]: O(h^2) truncation ~1e-12, rounding ~eps/h ~1e-10


def test_fk_equals_independent_dh_product(arm, sample_q, dh_frames):
    rng = np.random.default_rng(1)
    worst = 0.0
    for q in sample_q(rng, N_CONFIGS):
        worst = max(worst, float(np.max(np.abs(arm.fk(q) - dh_frames(q)[-1]))))
    assert worst < FK_TOL


def test_fk_beyond_the_limits_still_follows_dh(arm, dh_frames):
    # FK is pure geometry: it must not care about joint limits or angle wrapping
    rng = np.random.default_rng(2)
    for q in rng.uniform(-3 * math.pi, 3 * math.pi, size=(100, 6)):
        np.testing.assert_allclose(arm.fk(q), dh_frames(q)[-1], rtol=0, atol=FK_TOL)


# Hand computation from the DH table (d, a, alpha):
#   j1 (0.2, -0.15, pi/2), j2 (0, 0.3, 0), j3 (0, 0.5, 0), j4 (0, 0, -pi/2), j5 (0, 0, pi/2),
#   j6 (0, 0, 0);  A_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i).
#
# q = 0: A1 = [[1,0,0,-0.15],[0,0,-1,0],[0,1,0,0.2]] (Rx(pi/2), offset (a1, 0, d1));
#   A2 A3 = Tx(0.3) Tx(0.5) = Tx(0.8); A4 A5 = Rx(-pi/2) Rx(pi/2) = I; A6 = I.
#   p = R1 (0.8, 0, 0) + (-0.15, 0, 0.2) = (0.65, 0, 0.2), R = Rx(pi/2).
T_ZERO = [
    [1.0, 0.0, 0.0, 0.65],
    [0.0, 0.0, -1.0, 0.0],
    [0.0, 1.0, 0.0, 0.2],
    [0.0, 0.0, 0.0, 1.0],
]
#
# q = (pi/2, pi/2, -pi/2, pi/2, pi/2, pi/2):
#   A1 = [[0,0,1,0],[1,0,0,-0.15],[0,1,0,0.2]]
#   A2 = [[0,-1,0,0],[1,0,0,0.3],[0,0,1,0]],  A3 = [[0,1,0,0],[-1,0,0,-0.5],[0,0,1,0]]
#   A2 A3 = [[1,0,0,0.5],[0,1,0,0.3],[0,0,1,0]]  (q2 + q3 = 0; elbow point (0.5, 0.3))
#   T03: R03 = R1 = [[0,0,1],[1,0,0],[0,1,0]], p = R1 (0.5, 0.3, 0) + (0, -0.15, 0.2)
#        = (0, 0.5, 0.3) + (0, -0.15, 0.2) = (0, 0.35, 0.5)
#   A4 = [[0,0,-1],[1,0,0],[0,-1,0]], A5 = [[0,0,1],[1,0,0],[0,1,0]],
#   A6 = [[0,-1,0],[1,0,0],[0,0,1]]
#   A4 A5 = [[0,-1,0],[0,0,1],[-1,0,0]],  A4 A5 A6 = [[-1,0,0],[0,0,1],[0,1,0]]
#   R06 = R03 (A4 A5 A6) = [[0,1,0],[-1,0,0],[0,0,1]]
T_RIGHT_ANGLES = [
    [0.0, 1.0, 0.0, 0.0],
    [-1.0, 0.0, 0.0, 0.35],
    [0.0, 0.0, 1.0, 0.5],
    [0.0, 0.0, 0.0, 1.0],
]
#
# rest q = (0, 1.4, -1.4, 0, 0, 0): q2 + q3 = 0 and the wrist is straight, so R = Rx(pi/2) as
#   at q = 0; planar r = 0.3 cos 1.4 + 0.5, h = 0.3 sin 1.4 with cos 1.4 = 0.16996714290024104,
#   sin 1.4 = 0.98544972998846010:  x = -0.15 + 0.3 (0.16996714290024104) + 0.5
#   = 0.40099014287007230,  z = 0.2 + 0.3 (0.98544972998846010) = 0.49563491899653805.
T_REST = [
    [1.0, 0.0, 0.0, 0.40099014287007230],
    [0.0, 0.0, -1.0, 0.0],
    [0.0, 1.0, 0.0, 0.49563491899653805],
    [0.0, 0.0, 0.0, 1.0],
]


@pytest.mark.parametrize(
    ("q", "expected"),
    [
        ([0.0] * 6, T_ZERO),
        (
            [math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2, math.pi / 2, math.pi / 2],
            T_RIGHT_ANGLES,
        ),
        ([0.0, 1.4, -1.4, 0.0, 0.0, 0.0], T_REST),
    ],
    ids=["zero", "right-angles", "rest"],
)
def test_fk_at_hand_computed_configurations(arm, q, expected):
    np.testing.assert_allclose(arm.fk(np.array(q)), np.array(expected), rtol=0, atol=FK_TOL)


def test_rest_pose_in_the_description_is_the_hand_computed_one(arm, description):
    np.testing.assert_array_equal(description.rest_q, [0.0, 1.4, -1.4, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(
        arm.ee_position(description.rest_q), np.array(T_REST)[:3, 3], atol=FK_TOL
    )


def test_ee_position_is_the_fk_translation(arm, sample_q):
    rng = np.random.default_rng(3)
    for q in sample_q(rng, 50):
        np.testing.assert_array_equal(arm.ee_position(q), arm.fk(q)[:3, 3])


def test_wrist_centre_depends_on_q1_to_q3_only(arm, sample_q):
    rng = np.random.default_rng(4)
    for q in sample_q(rng, 50):
        moved = q.copy()
        moved[3:] = rng.uniform(-math.pi, math.pi, 3)
        np.testing.assert_allclose(arm.ee_position(moved), arm.ee_position(q), rtol=0, atol=1e-15)


def _log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector [rad] (3,) of a rotation matrix, written independently of Pinocchio."""
    vee = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])  # sin(t) axis
    angle = math.atan2(float(np.linalg.norm(vee)), 0.5 * (np.trace(R) - 1.0))
    return vee if angle < 1e-12 else vee * (angle / math.sin(angle))


def _jacobian_fd(arm, q: np.ndarray) -> np.ndarray:
    """(6, 6) [v; omega] by central differences of FK, in base-frame axes."""
    J = np.empty((6, 6))
    for i in range(6):
        step = np.zeros(6)
        step[i] = FD_STEP
        plus, minus = arm.fk(q + step), arm.fk(q - step)
        J[:3, i] = (plus[:3, 3] - minus[:3, 3]) / (2 * FD_STEP)
        # R(q + h e_i) R(q - h e_i)^T = exp(2 h [omega_i]x) with omega_i in base axes
        J[3:, i] = _log_so3(plus[:3, :3] @ minus[:3, :3].T) / (2 * FD_STEP)
    return J


def test_jacobian_matches_finite_differences(arm, sample_q):
    rng = np.random.default_rng(5)
    worst = 0.0
    for q in sample_q(rng, 200):
        worst = max(worst, float(np.max(np.abs(arm.jacobian(q) - _jacobian_fd(arm, q)))))
    assert worst < JAC_TOL


def test_jacobian_columns_are_joint_axes(arm, sample_q, dh_frames):
    # revolute joint i turns about z_{i-1} through o_{i-1}: J_i = [z x (p - o); z]
    rng = np.random.default_rng(6)
    for q in sample_q(rng, 100):
        frames = dh_frames(q)
        p = frames[-1][:3, 3]
        expected = np.empty((6, 6))
        for i in range(6):
            z, o = frames[i][:3, 2], frames[i][:3, 3]
            expected[:3, i] = np.cross(z, p - o)
            expected[3:, i] = z
        np.testing.assert_allclose(arm.jacobian(q), expected, rtol=0, atol=1e-12)
