"""Rigid-body dynamics as facts: M, G, C, energy, and the payload, against independent maths.

The independent model below uses only the DH frames (conftest `dh_frames`) and the
description's masses, com and inertia (in DH frame i, about the com), with gravity 9.81 m/s^2
along -z of the base.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pickplace.model.arm import Arm

G_ACC = 9.81  # [m/s^2]
N_CONFIGS = 100


def _links(description, frames):
    """Per link: mass [kg], com [m] (3,) in the base frame, inertia [kg m^2] (3, 3) in base axes."""
    out = []
    for joint, T in zip(description.joints, frames[1:], strict=True):
        com = T[:3, :3] @ joint.com + T[:3, 3]
        out.append((joint.mass, com, T[:3, :3] @ joint.inertia @ T[:3, :3].T))
    return out


def _potential(description, frames) -> float:
    """[J] sum of m_i g z_com_i (zero at base height)."""
    return sum(m * G_ACC * com[2] for m, com, _ in _links(description, frames))


def _mass_matrix(description, frames) -> np.ndarray:
    """[kg m^2] (6, 6) sum over links of m Jv^T Jv + Jw^T I Jw from the DH joint axes."""
    M = np.zeros((6, 6))
    for i, (m, com, inertia) in enumerate(_links(description, frames)):
        Jv, Jw = np.zeros((3, 6)), np.zeros((3, 6))
        for j in range(i + 1):  # joint j + 1 turns about z_j through o_j
            z, o = frames[j][:3, 2], frames[j][:3, 3]
            Jv[:, j] = np.cross(z, com - o)
            Jw[:, j] = z
        M += m * Jv.T @ Jv + Jw.T @ inertia @ Jw
    return M


def _states(sample_q, seed: int, n: int = N_CONFIGS):
    rng = np.random.default_rng(seed)
    return rng, sample_q(rng, n), rng.uniform(-2.0, 2.0, size=(n, 6))


def test_mass_matrix_is_symmetric_positive_definite(arm, sample_q):
    _, qs, _ = _states(sample_q, 10)
    smallest = math.inf
    for q in qs:
        M = arm.mass_matrix(q)
        np.testing.assert_array_equal(M, M.T)
        smallest = min(smallest, float(np.linalg.eigvalsh(M)[0]))
    assert smallest > 1e-4  # [kg m^2] the wrist's own inertia bounds it well away from 0


def test_mass_matrix_equals_independent_sum_over_links(arm, description, sample_q, dh_frames):
    _, qs, _ = _states(sample_q, 11)
    for q in qs:
        expected = _mass_matrix(description, dh_frames(q))
        np.testing.assert_allclose(arm.mass_matrix(q), expected, rtol=0, atol=1e-12)


def test_gravity_is_the_gradient_of_potential_energy(arm, description, sample_q, dh_frames):
    _, qs, _ = _states(sample_q, 12)
    step = 1e-5  # [rad]; V ~ 100 J: truncation ~1e-10 V, rounding ~eps V / h ~1e-9 N m
    worst = 0.0
    for q in qs:
        grad = np.empty(6)
        for i in range(6):
            e = np.zeros(6)
            e[i] = step
            grad[i] = (
                _potential(description, dh_frames(q + e))
                - _potential(description, dh_frames(q - e))
            ) / (2 * step)
        worst = max(worst, float(np.max(np.abs(arm.gravity(q) - grad))))
    assert worst < 1e-7  # [N m]


def test_energy_equals_independent_kinetic_plus_potential(arm, description, sample_q, dh_frames):
    _, qs, qds = _states(sample_q, 13)
    for q, qd in zip(qs, qds, strict=True):
        frames = dh_frames(q)
        expected = 0.5 * qd @ _mass_matrix(description, frames) @ qd + _potential(
            description, frames
        )
        assert arm.energy(q, qd) == pytest.approx(expected, rel=0, abs=1e-11)


def test_inverse_dynamics_undoes_forward_dynamics(arm, sample_q):
    rng, qs, qds = _states(sample_q, 14)
    for q, qd in zip(qs, qds, strict=True):
        tau = rng.normal(0.0, 20.0, 6)  # [N m]
        qdd = arm.forward_dynamics(q, qd, tau)
        np.testing.assert_allclose(arm.inverse_dynamics(q, qd, qdd), tau, rtol=0, atol=1e-9)
        # and the equation of motion it solves, term by term
        M, nle = arm.mass_matrix(q), arm.nonlinear_effects(q, qd)
        np.testing.assert_allclose(M @ qdd + nle, tau, rtol=0, atol=1e-9)


def test_coriolis_is_nonlinear_effects_minus_gravity_and_vanishes_at_rest(arm, sample_q):
    _, qs, qds = _states(sample_q, 15)
    for q, qd in zip(qs, qds, strict=True):
        np.testing.assert_allclose(
            arm.coriolis(q, qd), arm.nonlinear_effects(q, qd) - arm.gravity(q), rtol=0, atol=1e-12
        )
        np.testing.assert_array_equal(arm.coriolis(q, np.zeros(6)), np.zeros(6))
        np.testing.assert_array_equal(arm.nonlinear_effects(q, np.zeros(6)), arm.gravity(q))
        # quadratic in the velocity
        np.testing.assert_allclose(arm.coriolis(q, 2 * qd), 4 * arm.coriolis(q, qd), atol=1e-11)


def test_coriolis_follows_from_the_mass_matrix(arm, sample_q):
    # Lagrange: C(q, qd) qd = dM/dt qd - 1/2 d/dq (qd^T M qd), M differentiated numerically
    _, qs, qds = _states(sample_q, 16, n=50)
    step = 1e-5  # [rad]
    worst = 0.0
    for q, qd in zip(qs, qds, strict=True):
        M_dot = (arm.mass_matrix(q + step * qd) - arm.mass_matrix(q - step * qd)) / (2 * step)
        grad = np.empty(6)
        for k in range(6):
            e = np.zeros(6)
            e[k] = step
            grad[k] = qd @ (arm.mass_matrix(q + e) - arm.mass_matrix(q - e)) @ qd / (2 * step)
        expected = M_dot @ qd - 0.5 * grad
        worst = max(worst, float(np.max(np.abs(arm.coriolis(q, qd) - expected))))
        # the skew symmetry of dM/dt - 2C, seen along qd: qd^T dM/dt qd = 2 qd^T C qd
        assert qd @ M_dot @ qd == pytest.approx(2 * qd @ arm.coriolis(q, qd), abs=1e-7)
    assert worst < 1e-7  # [N m]


def test_power_balance(arm, sample_q):
    # dE/dt along the motion equals the power qd . tau put in by the joints. Random torques on
    # the light wrist give qdd up to ~1e5 rad/s^2, so a fourth-order central stencil is used
    # (along s -> (q + s qd, qd + s qdd), whose tangent at s = 0 is the motion's).
    rng, qs, qds = _states(sample_q, 17)
    step = 1e-4  # [s]
    worst = 0.0
    for q, qd in zip(qs, qds, strict=True):
        tau = rng.normal(0.0, 20.0, 6)  # [N m]
        qdd = arm.forward_dynamics(q, qd, tau)

        def energy(s: float, q=q, qd=qd, qdd=qdd) -> float:
            return arm.energy(q + s * qd, qd + s * qdd)

        dE = (8 * (energy(step) - energy(-step)) - (energy(2 * step) - energy(-2 * step))) / (
            12 * step
        )
        worst = max(worst, abs(dE - qd @ tau) / (np.abs(qd) @ np.abs(tau)))
    assert worst < 1e-9  # relative to sum |qd_i tau_i|


def _passive_drift(arm, x0: np.ndarray, h: float, duration: float) -> tuple[float, float]:
    """Classical RK4 of the arm with tau = 0: (max |E(t) - E(0)| [J], peak kinetic energy [J])."""
    zero = np.zeros(6)

    def f(x: np.ndarray) -> np.ndarray:
        q, qd = x[:6], x[6:]
        return np.concatenate([qd, arm.forward_dynamics(q, qd, zero)])

    x = x0.copy()
    e0 = arm.energy(x[:6], x[6:])
    drift, kinetic_peak = 0.0, 0.0
    for _ in range(round(duration / h)):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        drift = max(drift, abs(arm.energy(x[:6], x[6:]) - e0))
        kinetic_peak = max(kinetic_peak, 0.5 * x[6:] @ arm.mass_matrix(x[:6]) @ x[6:])
    return drift, kinetic_peak


def test_passive_arm_conserves_energy(arm, description):
    # tau = 0 for 2 s from the rest pose with a push; the plant has no joint limits, so the arm
    # falls and whips round (joint speeds up to ~20 rad/s). RK4 at h = 0.5 ms keeps the energy
    # to ~3e-7 relative; at 1 ms it is ~4e-6, and the ratio ~16 = 2^4 shows the drift is the
    # integrator's fourth-order error, not an inconsistency between dynamics and energy.
    x0 = np.concatenate([description.rest_q, [0.8, -0.5, 1.0, 2.0, -1.5, 3.0]])
    e0 = arm.energy(x0[:6], x0[6:])  # [J] ~116
    fine, kinetic_peak = _passive_drift(arm, x0, h=0.5e-3, duration=2.0)
    coarse, _ = _passive_drift(arm, x0, h=1e-3, duration=2.0)
    assert kinetic_peak > 0.5 * e0  # it really fell and swung: a non-trivial test
    assert fine < 1e-6 * e0
    assert 8.0 < coarse / fine < 32.0  # fourth-order convergence


# -- payload ------------------------------------------------------------------------------


def _horizontal_lever(arm: Arm, q: np.ndarray, dh_frames, axis_frame: int) -> float:
    """[m] signed horizontal lever arm of the ee about the (horizontal) z axis of a DH frame.

    A vertical force -m g e_z at the ee position p acts on a joint turning about the unit
    horizontal axis z through o with torque -m g (p - o) . (e_z x z); G holds it, so G grows by
    m g (p - o) . (e_z x z): (e_z x z) is horizontal and perpendicular to the axis.
    """
    frame = dh_frames(q)[axis_frame]
    z, o = frame[:3, 2], frame[:3, 3]
    assert abs(z[2]) < 1e-15  # the axis is horizontal
    return float((arm.ee_position(q) - o) @ np.cross([0.0, 0.0, 1.0], z))


def test_payload_adds_its_weight_times_the_lever_arm(description, sample_q, dh_frames):
    arm = Arm(description)
    mass = 1.0  # [kg]
    _, qs, _ = _states(sample_q, 18)
    for q in qs:
        before = arm.gravity(q)
        arm.set_payload(mass)
        after = arm.gravity(q)
        arm.set_payload(0.0)
        # joint 2 turns about z_1, through the origin of DH frame 1; joint 3 about z_2
        lever2 = _horizontal_lever(arm, q, dh_frames, 1)
        lever3 = _horizontal_lever(arm, q, dh_frames, 2)
        assert after[1] - before[1] == pytest.approx(mass * G_ACC * lever2, rel=0, abs=1e-9)
        assert after[2] - before[2] == pytest.approx(mass * G_ACC * lever3, rel=0, abs=1e-9)
        # joint 1 turns about the vertical: weight gives it no torque; the wrist centre is
        # on the wrist axes, so a point mass there loads none of them either
        np.testing.assert_allclose(after[[0, 3, 4, 5]], before[[0, 3, 4, 5]], rtol=0, atol=1e-9)


def test_payload_at_the_rest_pose_by_hand(description):
    # rest: q2 + q3 = 0, joint 1 at 0; frame 1's origin is (a1, 0, d1) = (-0.15, 0, 0.2),
    # ee x = 0.40099014287007230 (test_kinematics), so the lever arm is 0.55099014287007230 m
    arm = Arm(description)
    before = arm.gravity(description.rest_q)
    arm.set_payload(description.payload_mass)
    assert arm.payload_mass == 1.0
    delta = arm.gravity(description.rest_q) - before
    assert delta[1] == pytest.approx(1.0 * 9.81 * 0.55099014287007230, rel=0, abs=1e-9)


@pytest.mark.parametrize(
    ("mass", "com"),
    [(None, (0.0, 0.0, 0.0)), (0.7, (0.05, 0.1, 0.02))],
    ids=["seed", "offset-com"],
)
def test_dropping_the_payload_restores_the_model_exactly(description, sample_q, mass, com):
    # also for a link 6 whose com is off the ee origin (a description other than the seed's):
    # there, adding and removing a zero mass must not round the com by an ulp
    last = dataclasses.replace(
        description.joints[5],
        mass=description.joints[5].mass if mass is None else mass,
        com=np.array(com),
    )
    arm = Arm(dataclasses.replace(description, joints=(*description.joints[:5], last)))
    _, qs, _ = _states(sample_q, 19, n=200)
    reference = [(arm.gravity(q), arm.mass_matrix(q)) for q in qs]
    arm.set_payload(1.0)
    arm.set_payload(0.0)
    assert arm.payload_mass == 0.0
    for q, (gravity, mass_matrix) in zip(qs, reference, strict=True):
        np.testing.assert_array_equal(arm.gravity(q), gravity)
        np.testing.assert_array_equal(arm.mass_matrix(q), mass_matrix)


@pytest.mark.parametrize("mass", [-1.0, math.nan, math.inf])
def test_payload_rejects_bad_masses(description, mass):
    arm = Arm(description)
    with pytest.raises(ValueError, match="payload mass"):
        arm.set_payload(mass)
    assert arm.payload_mass == 0.0
