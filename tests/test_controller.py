"""The computed-torque controller in the closed loop: second-order error dynamics, step
response with the seed's gains (and the failure of the literal Kv reading), saturation, and
payload known or unknown to the controller."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from pickplace.errors import ConfigError
from pickplace.model.arm import Arm
from pickplace.model.loader import load_description
from pickplace.sim.closed_loop import ClosedLoop, simulate
from pickplace.sim.controller import ComputedTorqueController, Gains
from pickplace.sim.metrics import step_metrics
from pickplace.sim.plant import PlantOptions
from pickplace.sim.reference import ReferenceSample

DESC = load_description()  # immutable: safe to share between tests
DT = DESC.dt
NAMES = tuple(j.name for j in DESC.joints)
KP = DESC.column("kp")
KD = DESC.column("kd")
LIMIT = DESC.column("torque_limit")
LOWER, UPPER = DESC.lower, DESC.upper

QA = np.array([-1.0, 0.8, -1.6, -1.0, -0.8, -1.0])  # [rad] mid-range start of the 6-joint step
QB = np.array([1.0, 1.3, -0.9, 1.0, 0.8, 1.0])  # [rad] mid-range target


def _random_states(n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    lower = np.where(DESC.limited, LOWER, -np.pi)
    upper = np.where(DESC.limited, UPPER, np.pi)
    return [(rng.uniform(lower, upper), rng.uniform(-1.0, 1.0, 6)) for _ in range(n)]


# -- the control law, one tick --------------------------------------------------------------


def test_gains_from_description_are_the_seed_table_in_si() -> None:
    gains = Gains.from_description(DESC)
    np.testing.assert_array_equal(gains.kp, [15, 15, 8, 10, 10, 10])
    # seed Table 4 Kv per 20 ms tick -> Kd = Kv / dt [1/s]
    np.testing.assert_allclose(gains.kd, np.array([0.15, 0.15, 0.1, 0.1, 0.1, 0.1]) / DT)
    np.testing.assert_array_equal(gains.ki, np.zeros(6))
    assert not gains.kp.flags.writeable


@pytest.mark.parametrize(
    "field, value",
    [
        ("kp", np.full(5, 1.0)),
        ("kd", np.array([1, 1, 1, 1, 1, -1.0])),
        ("ki", np.array([0, 0, 0, 0, 0, np.nan])),
        ("torque_limit", np.array([1, 1, 1, 1, 1, np.inf])),
    ],
)
def test_bad_gains_raise_config_error(field: str, value: np.ndarray) -> None:
    good = {"kp": KP, "kd": KD, "ki": np.zeros(6), "torque_limit": LIMIT}
    with pytest.raises(ConfigError, match=field):
        Gains(**{**good, field: value})


def test_update_is_m_phi_plus_c_qd_plus_g() -> None:
    """tau = M(q) Phi + C(q, qd) qd + G(q), recomputed term by term from the arm's pieces."""
    arm = Arm(DESC)
    check = Arm(DESC)  # a separate model, so the controller's workspace cannot leak in
    controller = ComputedTorqueController(arm)
    rng = np.random.default_rng(11)
    for q, qd in _random_states(20, seed=12):
        ref = ReferenceSample(
            q + rng.uniform(-0.01, 0.01, 6), rng.uniform(-0.1, 0.1, 6), rng.uniform(-1, 1, 6)
        )
        out = controller.update(q, qd, ref)
        phi = ref.qdd + KP * (ref.q - q) + KD * (ref.qd - qd)
        expected = check.mass_matrix(q) @ phi + check.coriolis(q, qd) + check.gravity(q)
        assert not out.saturated.any()  # small errors: far from the torque limits
        # 1e-9 N m: two evaluation orders of the same sums of ~100 N m terms (rounding ~1e-13)
        np.testing.assert_allclose(out.tau, expected, rtol=0, atol=1e-9)


def test_integral_term_accumulates_only_where_not_saturated() -> None:
    ki = np.array([2.0, 2.0, 2.0, 2.0, 2.0, 2.0])
    limit = LIMIT.copy()
    limit[3] = 1e-3  # j4 pinned at its limit by any error: its integral must not wind up
    gains = Gains(kp=KP, kd=KD, ki=ki, torque_limit=limit)
    arm, check = Arm(DESC), Arm(DESC)
    controller = ComputedTorqueController(arm, gains)
    q = np.array(DESC.rest_q)
    qd = np.zeros(6)
    ref = ReferenceSample(q + 0.05, np.zeros(6), np.zeros(6))
    e = ref.q - q
    first = controller.update(q, qd, ref)
    assert first.saturated.tolist() == [False, False, False, True, False, False]
    second = controller.update(q, qd, ref)
    integral = np.where(first.saturated, 0.0, e) * DT  # one tick of e, not on the pinned joint
    phi = KP * e + ki * integral
    expected = pin.rnea(check.model, check.data, q, qd, phi)
    expected[3] = np.clip(expected[3], -limit[3], limit[3])
    np.testing.assert_allclose(second.tau, expected, rtol=0, atol=1e-9)
    controller.reset()
    np.testing.assert_allclose(controller.update(q, qd, ref).tau, first.tau, rtol=0, atol=1e-12)


# -- closed loop: the error dynamics ---------------------------------------------------------


def test_error_follows_the_discrete_second_order_prediction() -> None:
    """Perfect model, no saturation: x_{k+1} = (A - B K) x_k for each joint, x = [e, de].

    With Phi held over a tick and qdd = Phi at the tick's start, the error of each joint is the
    zero-order-hold double integrator e'' = -Phi, exactly A = [[1, dt], [0, 1]],
    B = [dt^2/2, dt], K = [kp, kd]. What remains comes from M, C, G changing inside the tick.
    """
    rng = np.random.default_rng(2024)
    q0 = np.array(DESC.rest_q)
    step = rng.uniform(-0.1, 0.1, 6)  # [rad] small: no joint clips (asserted below)
    loop = ClosedLoop(DESC, q0)
    log = simulate(loop, [q0 + step], hold=math.inf, timeout=3.0)
    assert not log.saturated.any()

    e = log.q_ref - log.q
    de = -log.qd  # step reference: qd* = 0
    A = np.array([[1.0, DT], [0.0, 1.0]])
    B = np.array([DT**2 / 2.0, DT])
    for j in range(6):
        F = A - np.outer(B, [KP[j], KD[j]])
        x = np.stack([e[:, j], de[:, j]], axis=1)  # (N, 2)
        residual = np.abs(x[1:] - x[:-1] @ F.T).max(axis=0) / abs(step[j])
        # Measured max residual per unit step (this seed): 1.4e-4 in e and 2.1e-2 1/s in de
        # on j3, which has the largest gravity slope (j2 7.6e-5 and 1.1e-2; j1, j5, j6 below
        # 3e-6 and 4e-4). The de:e ratio of ~3/dt is that of an acceleration drifting
        # linearly inside the tick, i.e. M, C, G moving with q. Tolerances ~3x the largest.
        # For scale: dropping the dt^2/2 term would leave kp dt^2/2 = 3e-3 per unit step.
        assert residual[0] < 4e-4, f"{NAMES[j]}: one-tick residual in e {residual[0]:.2e}"
        assert residual[1] < 6e-2, f"{NAMES[j]}: one-tick residual in de {residual[1]:.2e}"

        # The whole response propagated from x_0 alone stays near the prediction too. The
        # in-tick gravity drift acts like an extra damping term dt/2 M^-1 dG/dq (about 7 % of
        # kd on j3), so the measured deviation is 7.0 % of the step on j3, 2.3 % on j2,
        # under 0.8 % elsewhere (8.3 % on j3 with other seeds). Tolerance 12 % of the step.
        predicted = np.empty_like(x)
        predicted[0] = x[0]
        for k in range(1, len(x)):
            predicted[k] = F @ predicted[k - 1]
        drift = np.abs(predicted[:, 0] - x[:, 0]).max() / abs(step[j])
        assert drift < 0.12, f"{NAMES[j]}: propagated prediction off by {drift:.1%} of the step"


def _six_joint_step(gains: Gains | None) -> tuple:
    loop = ClosedLoop(DESC, QA, gains=gains)
    log = simulate(loop, [QB], hold=math.inf, timeout=6.0)
    return log, step_metrics(log, NAMES)


def test_six_joint_step_with_seed_gains_rises_in_about_a_second() -> None:
    """The seed's reported behaviour: every joint rises (10-90 %) in about 1 s."""
    log, metrics = _six_joint_step(None)
    assert log.t[-1] >= 6.0 - DT - 1e-9  # the full 6 s were run
    for m in metrics.joints:
        # measured: rise 0.74-1.16 s (j3 slowest: kp 8, kd 5), overshoot <= 1.75 % (wrist),
        # settling 1.1-1.8 s
        assert 0.6 <= m.rise_time <= 1.2, f"{m.joint}: rise {m.rise_time:.2f} s"
        assert m.overshoot <= 5.0, f"{m.joint}: overshoot {m.overshoot:.2f} %"
        assert math.isfinite(m.settling_time), f"{m.joint}: never settles in the 2 % band"
        assert m.settling_time < 6.0
    assert np.all(log.q >= LOWER) and np.all(log.q <= UPPER), "a joint left its limits"
    assert math.isfinite(metrics.reached_time)


def test_literal_kv_reading_is_badly_underdamped() -> None:
    """Kd = seed Kv taken as 1/s (0.15, ...): damping ratio ~0.02, the step rings far out.

    The finding in docs/robot-description.md, "The Kv column": the seed's Kv is per tick.
    """
    # Kd = kd * dt = 0.15, 0.15, 0.1, ... [1/s]: the seed's Table 4 numbers read as SI
    literal = Gains(kp=KP, kd=KD * DT, ki=DESC.column("ki"), torque_limit=LIMIT)
    np.testing.assert_allclose(literal.kd, [0.15, 0.15, 0.1, 0.1, 0.1, 0.1])
    log, metrics = _six_joint_step(literal)
    for m in metrics.joints:
        # measured: 96 % (j1, torque-limited) to 822 % (j3); none settles within 6 s
        assert m.overshoot > 50.0, f"{m.joint}: overshoot only {m.overshoot:.1f} %"
        assert math.isnan(m.settling_time), f"{m.joint}: settled at {m.settling_time} s"
    limited = DESC.limited
    outside = (log.q[:, limited] < LOWER[limited]) | (log.q[:, limited] > UPPER[limited])
    assert outside[:, 0].any() and outside[:, 1].any(), "q2 and q3 both leave their limits"
    assert math.isnan(metrics.reached_time)


# -- saturation ------------------------------------------------------------------------------


def test_saturation_clips_exactly_where_the_unclipped_torque_exceeds_the_limit() -> None:
    # j1 through 3 rad, j2 over its full range with the arm stretched out (q3 near its upper
    # limit): j1, j2 and j3 all clip during the first ticks (measured 5, 7 and 4 ticks)
    start = np.array([-1.5, np.pi / 6, -0.4, 0.0, 0.0, 0.0])
    target = np.array([1.5, np.pi / 2, -0.4, 0.0, 0.0, 0.0])
    loop = ClosedLoop(DESC, start)
    log = simulate(loop, [target], hold=math.inf, timeout=3.0)

    assert np.all(np.abs(log.tau) <= LIMIT), "a commanded torque exceeds its limit"

    # Recompute the unclipped law independently from the logged state and reference.
    check = Arm(DESC)
    np.testing.assert_array_equal(log.q_ref, np.broadcast_to(target, log.q_ref.shape))
    unclipped = np.array(
        [
            check.mass_matrix(q) @ (KP * (q_ref - q) - KD * qd)
            + check.coriolis(q, qd)
            + check.gravity(q)
            for q, qd, q_ref in zip(log.q, log.qd, log.q_ref, strict=True)
        ]
    )
    # The flag comparison is only meaningful if no tick sits within rounding of a limit:
    # measured closest approach 0.43 N m, rounding of the two evaluations ~1e-13 N m.
    gap = np.abs(np.abs(unclipped) - LIMIT)
    assert gap.min() > 1e-6, f"a tick lies within {gap.min():.1e} N m of a torque limit"
    expected = np.abs(unclipped) > LIMIT
    np.testing.assert_array_equal(log.saturated, expected)
    # the test is not vacuous: j1, j2 and j3 clip at some ticks, and all run free later
    assert expected[:, :3].any(axis=0).all()
    assert not expected[-1].any()
    # clipped ticks are at the limit with the unclipped sign; free ticks are the law itself
    np.testing.assert_array_equal(log.tau[expected], (np.sign(unclipped) * LIMIT)[expected])
    # measured 8.5e-14 N m between RNEA and M Phi + C qd + G on the free ticks
    np.testing.assert_allclose(log.tau[~expected], unclipped[~expected], rtol=0, atol=1e-9)


# -- payload ---------------------------------------------------------------------------------

Q_HOLD = np.array([0.3, 0.8, -1.0, 0.2, 0.4, 0.1])  # [rad] arm stretched out: large gravity


def test_known_payload_has_no_steady_state_error() -> None:
    loop = ClosedLoop(DESC, DESC.rest_q)
    loop.set_payload(DESC.payload_mass)
    assert loop.plant.arm.payload_mass == loop.controller.arm.payload_mass == 1.0
    log = simulate(loop, [Q_HOLD], hold=math.inf, timeout=8.0)
    error = np.abs(log.q_ref[-1] - log.q[-1]).max()
    # measured 1.3e-9 rad after 8 s: the slowest decay, exp(-kd t / 2) on j3, is e^-20 by then
    assert error < 1e-4, f"steady-state error {error:.2e} rad with the payload known"


def test_unknown_payload_droops_as_the_gravity_torque_predicts() -> None:
    """Plant carries 1 kg the controller does not know: at rest, tau = G_plant, and
    tau = M_ctrl (Kp e) + G_ctrl, so Kp e = M_ctrl(q)^-1 (G_plant(q) - G_ctrl(q))."""
    loop = ClosedLoop(DESC, Q_HOLD, plant_options=PlantOptions(unknown_payload=1.0))
    assert loop.controller.arm.payload_mass == 0.0
    log = simulate(loop, [Q_HOLD], hold=math.inf, timeout=8.0)
    measured = log.q_ref[-1] - log.q[-1]

    # the prediction: solve the static equation at q = q* - e by fixed-point iteration
    ctrl, loaded = Arm(DESC), Arm(DESC)
    loaded.set_payload(1.0)
    predicted = np.zeros(6)
    for _ in range(100):
        q = Q_HOLD - predicted
        delta_g = loaded.gravity(q) - ctrl.gravity(q)
        predicted = np.linalg.solve(ctrl.mass_matrix(q), delta_g) / KP
    # predicted e = (0, 0.0465, 0.330, -0.334, 0, 0) rad: clearly visible, so the check bites
    assert np.abs(predicted).max() > 0.1
    # Measured agreement 1.4e-7 relative (the loop has settled to ~1e-7 rad/s); 1 % is
    # stricter than the ~10 % asked for and still far above that. atol for the zero joints.
    np.testing.assert_allclose(measured, predicted, rtol=0.01, atol=1e-5)
    # sign: the unknown weight pulls the end effector down (measured 5.8 cm below)
    target_z = ctrl.ee_position(Q_HOLD)[2]
    assert log.ee[-1, 2] < target_z - 0.03
