"""The plant: 5th-order Runge-Kutta under a zero-order-held torque, and its options (friction,
motor lag, model error, unknown payload)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pickplace.errors import ConfigError
from pickplace.model.arm import Arm
from pickplace.model.loader import load_description
from pickplace.sim.closed_loop import ClosedLoop, simulate
from pickplace.sim.plant import RK_A, RK_B, RK_C, Plant, PlantOptions

DESC = load_description()  # immutable: safe to share between tests
DT = DESC.dt
LOWER = np.where(DESC.limited, DESC.lower, -np.pi)
UPPER = np.where(DESC.limited, DESC.upper, np.pi)


@pytest.mark.slow
def test_integration_matches_a_fine_reference_within_1e_6_rad() -> None:
    """One Cash-Karp step per tick (the default) against the same method at 200 steps per
    tick (0.1 ms), over a 20 s closed-loop run with 4 targets.

    The targets are drawn over the whole joint ranges (joint 1 and the wrist anywhere in
    [-pi, pi), j2 and j3 up to their limits), as a pick-and-place task may ask.
    """
    rng = np.random.default_rng(100)
    targets = rng.uniform(LOWER, UPPER, size=(4, 6))

    def run(options: PlantOptions | None):
        loop = ClosedLoop(DESC, DESC.rest_q, plant_options=options)
        return simulate(loop, targets, hold=math.inf, timeout=5.0)

    coarse = run(None)
    fine = run(PlantOptions(substeps=200))
    assert coarse.t[-1] == pytest.approx(20.0 - DT)
    np.testing.assert_array_equal(coarse.t, fine.t)
    deviation = float(np.abs(coarse.q - fine.q).max())
    # measured with these targets: 1.9e-8 rad; the bound is the accuracy the plant promises
    assert deviation <= 1e-6, f"q deviates from the 0.1 ms solution by {deviation:.3e} rad"


def test_gravity_compensation_holds_the_arm_still() -> None:
    q0 = np.array([0.4, 0.9, -1.3, 0.5, -0.7, 0.2])
    plant = Plant(DESC, q0)
    tau = plant.arm.gravity(q0)
    for _ in range(50):
        plant.step(tau)
    # measured 0 rad: at rest under G(q) every stage has zero acceleration up to
    # rounding (~1e-16 rad/s^2); 1e-12 leaves room for another BLAS
    np.testing.assert_allclose(plant.q, q0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(plant.qd, 0.0, rtol=0, atol=1e-12)
    assert plant.t == pytest.approx(50 * DT)


def _passive_swing(options: PlantOptions, ticks: int = 25) -> tuple[np.ndarray, np.ndarray]:
    """Zero torque from an upright arm for `ticks` ticks: energies (N+1,), qd (N+1, 6)."""
    plant = Plant(DESC, np.array([0.0, 1.2, -1.0, 0.0, 0.0, 0.0]), options=options)
    energy, qd = [plant.arm.energy(plant.q, plant.qd)], [plant.qd.copy()]
    for _ in range(ticks):
        plant.step(np.zeros(6))
        energy.append(plant.arm.energy(plant.q, plant.qd))
        qd.append(plant.qd.copy())
    return np.array(energy), np.array(qd)


def test_viscous_friction_slows_a_passive_swing() -> None:
    # substeps=10: the falling arm reaches 45 rad/s within 0.5 s, too fast for 20 ms steps
    # to conserve energy; at 2 ms the frictionless drift is 7.3e-6 of the energy (measured)
    b = (0.0, 2.0, 2.0, 0.0, 0.0, 0.0)  # [N m s/rad]
    free_energy, free_qd = _passive_swing(PlantOptions(substeps=10))
    energy, qd = _passive_swing(PlantOptions(viscous_friction=b, substeps=10))
    assert np.abs(free_energy - free_energy[0]).max() < 1e-4 * free_energy[0]
    # friction only dissipates: energy falls every tick (measured by >= 6.6e-3 J per tick)
    assert np.all(np.diff(energy) < 0)
    # ... by dE/dt = -qd^T B qd; the trapezoid rule over 20 ms ticks is within 0.08 % of the
    # energy lost (77.1 J of 121 J, measured); tolerance 1 %
    power = (qd**2) @ np.array(b)
    dissipated = float(np.sum(power[1:] + power[:-1]) * DT / 2.0)
    assert energy[0] - energy[-1] == pytest.approx(dissipated, rel=0.01)
    # and the swing is slower: measured peak speeds 0.49x (j2) and 0.37x (j3) of the free ones
    peak, free_peak = np.abs(qd).max(axis=0), np.abs(free_qd).max(axis=0)
    assert np.all(peak[1:3] < 0.7 * free_peak[1:3])


def _stability(z: float) -> float:
    """|R(z)| of the plant's Runge-Kutta tableau: R(z) = 1 + z b^T (I - z A)^-1 1."""
    n = len(RK_C)
    A = np.zeros((n, n))
    for i, row in enumerate(RK_A):
        A[i, : len(row)] = row
    b = np.array(RK_B)
    return abs(1.0 + z * b @ np.linalg.solve(np.eye(n) - z * A, np.ones(n)))


def test_tableau_has_order_5_and_the_stated_stability_bound() -> None:
    n = len(RK_C)
    A = np.zeros((n, n))
    for i, row in enumerate(RK_A):
        A[i, : len(row)] = row
    b, c = np.array(RK_B), np.array(RK_C)
    assert np.allclose(A.sum(axis=1), c, atol=1e-15)  # consistent nodes
    # the 17 order conditions up to 5 (Butcher trees), written out to order 4 plus the
    # order-5 bushy and tall trees; each to round-off
    conditions = {
        "b.1 = 1": (b.sum(), 1.0),
        "b.c = 1/2": (b @ c, 1 / 2),
        "b.c^2 = 1/3": (b @ c**2, 1 / 3),
        "b.Ac = 1/6": (b @ A @ c, 1 / 6),
        "b.c^3 = 1/4": (b @ c**3, 1 / 4),
        "b.(c*Ac) = 1/8": (b @ (c * (A @ c)), 1 / 8),
        "b.Ac^2 = 1/12": (b @ A @ c**2, 1 / 12),
        "b.AAc = 1/24": (b @ A @ A @ c, 1 / 24),
        "b.c^4 = 1/5": (b @ c**4, 1 / 5),
        "b.AAAc = 1/120": (b @ A @ A @ A @ c, 1 / 120),
        "b.(c^2*Ac) = 1/10": (b @ (c**2 * (A @ c)), 1 / 10),
        "b.(Ac)^2 = 1/20": (b @ (A @ c) ** 2, 1 / 20),
    }
    for name, (value, expected) in conditions.items():
        assert value == pytest.approx(expected, abs=1e-14), name
    # stable on the negative real axis down to -3.73 (used by the stiff-friction rule)
    assert all(_stability(-x) <= 1.0 for x in np.linspace(0.0, 3.73, 400))
    assert _stability(-3.75) > 1.0


def test_coulomb_friction_raises_substeps_and_stays_stable() -> None:
    q0 = np.array(DESC.rest_q)
    target = q0 + np.array([0.5, 0.1, -0.2, 0.5, 0.5, 0.5])
    fc = (1.0, 1.0, 1.0, 0.05, 0.05, 0.05)  # [N m]
    options = PlantOptions(coulomb_friction=fc)
    loop = ClosedLoop(DESC, q0, plant_options=options)
    # slope Fc / smoothing = 5 N m s/rad on a wrist inertia of 1e-3 kg m^2: rate 5000 1/s,
    # so the plant's method (stable to |h lambda| = 3.73, see the test below, used with a
    # factor 2 of margin) needs h <= 0.37 ms
    inertia = np.diag(loop.plant.arm.mass_matrix(q0))
    rate = np.max(np.array(fc) / options.coulomb_smoothing / inertia)
    assert loop.plant.steps_per_tick == math.ceil(DT * rate / (0.5 * 3.73))
    assert loop.plant.steps_per_tick > options.substeps

    log = simulate(loop, [target], hold=math.inf, timeout=2.0)
    assert np.all(np.isfinite(log.q)) and np.all(np.isfinite(log.qd))
    # bounded: measured peak 0.64 rad/s (j1), below the frictionless run's 0.75 rad/s
    assert np.abs(log.qd).max() < 1.0
    # the wrist's PD torque (~5e-3 N m) is below its 0.05 N m Coulomb force: it barely creeps
    # (measured peak 3.8e-3 rad/s). Forced to one step per tick the same run chatters
    # at up to 0.3 rad/s on the wrist, which is what the raised substeps prevent.
    assert np.abs(log.qd[:, 3:]).max() < 0.01

    forced = ClosedLoop(DESC, q0, plant_options=options)
    forced.plant.steps_per_tick = 1
    chatter = simulate(forced, [target], hold=math.inf, timeout=2.0)
    assert np.abs(chatter.qd[:, 3:]).max() > 0.05


def test_motor_lag_is_a_first_order_response() -> None:
    lag = 0.05  # [s]
    q0 = np.array(DESC.rest_q)
    plant = Plant(DESC, q0, options=PlantOptions(motor_time_constant=lag))
    # the motor starts holding the arm at rest (G(q0)), not switched off
    tau0 = Arm(DESC).gravity(q0)
    np.testing.assert_allclose(plant.tau_applied, tau0, rtol=0, atol=1e-12)
    tau = np.array([10.0, 80.0, 30.0, 0.1, -0.2, 0.05])  # [N m]
    plant.step(tau)
    # closed form of the first-order lag: the applied torque covers 1 - exp(-t / T) of the
    # gap to the command; both sides are the same exp, so the tolerance is rounding (1e-12)
    np.testing.assert_allclose(
        plant.tau_applied - tau0, (tau - tau0) * (1.0 - math.exp(-DT / lag)), rtol=1e-12, atol=1e-12
    )
    plant.step(tau)
    np.testing.assert_allclose(
        plant.tau_applied - tau0,
        (tau - tau0) * (1.0 - math.exp(-2.0 * DT / lag)),
        rtol=1e-12,
        atol=1e-12,
    )
    # without a lag the command applies at once
    ideal = Plant(DESC, q0)
    ideal.step(tau)
    np.testing.assert_array_equal(ideal.tau_applied, tau)


def test_motor_lag_holds_a_resting_arm() -> None:
    """A loop holding its start pose does not sag while a lagged motor 'spins up'."""
    q0 = np.array(DESC.rest_q)
    loop = ClosedLoop(DESC, q0, plant_options=PlantOptions(motor_time_constant=0.05))
    log = simulate(loop, [q0], hold=math.inf, timeout=1.0)
    # measured 7e-16 rad; a motor starting from zero torque let j3 drop 0.25 rad here
    assert np.abs(log.q - q0).max() < 1e-9


def test_motor_lag_inside_the_tick_matches_a_fine_integration() -> None:
    """The lagged torque is applied inside the tick too, not only at its end."""
    q0 = np.array(DESC.rest_q)

    def run(options: PlantOptions):
        loop = ClosedLoop(DESC, q0, plant_options=options)
        return simulate(loop, [q0 + 0.3], hold=math.inf, timeout=2.0)

    lagged = run(PlantOptions(motor_time_constant=0.05))
    fine = run(PlantOptions(motor_time_constant=0.05, substeps=100))
    ideal = run(PlantOptions())
    deviation = np.abs(lagged.q - fine.q).max()
    # measured 1.3e-7 rad at 2 substeps, while the lag itself moves the response by
    # 7.4e-2 rad: tolerance 1e-6 (a lag much shorter than the 10 ms step is less accurate:
    # 4e-6 rad at T = 10 ms, 2.6e-5 at 5 ms)
    assert deviation < 1e-6, f"lagged plant off the fine integration by {deviation:.2e} rad"
    assert np.abs(lagged.q - ideal.q).max() > 1e-2


def test_mass_scale_changes_the_plant_model_only() -> None:
    rng = np.random.default_rng(5)
    loop = ClosedLoop(DESC, DESC.rest_q, plant_options=PlantOptions(mass_scale=1.5))
    reference = Arm(DESC)
    for q in rng.uniform(LOWER, UPPER, size=(10, 6)):
        m_ctrl = loop.controller.arm.mass_matrix(q)
        # M and G are linear in the link masses and inertias: scaled exactly, up to rounding
        np.testing.assert_allclose(
            loop.plant.arm.mass_matrix(q), 1.5 * m_ctrl, rtol=1e-12, atol=1e-14
        )
        np.testing.assert_allclose(
            loop.plant.arm.gravity(q), 1.5 * loop.controller.arm.gravity(q), rtol=1e-12, atol=1e-12
        )
        np.testing.assert_array_equal(m_ctrl, reference.mass_matrix(q))


def test_unknown_payload_is_in_the_plant_only() -> None:
    loop = ClosedLoop(DESC, DESC.rest_q, plant_options=PlantOptions(unknown_payload=0.7))
    assert loop.plant.arm.payload_mass == pytest.approx(0.7)
    assert loop.controller.arm.payload_mass == 0.0
    loop.set_payload(1.0)  # a known payload adds to the unknown one in the plant
    assert loop.plant.arm.payload_mass == pytest.approx(1.7)
    assert loop.controller.arm.payload_mass == 1.0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"viscous_friction": (0.0,) * 5},
        {"viscous_friction": (0.0, 0.0, -1.0, 0.0, 0.0, 0.0)},
        {"coulomb_friction": (0.0, 0.0, 0.0, 0.0, 0.0, math.nan)},
        {"coulomb_friction": (math.inf,) * 6},
        {"coulomb_smoothing": 0.0},
        {"motor_time_constant": -0.01},
        {"motor_time_constant": math.nan},
        {"mass_scale": 0.0},
        {"mass_scale": math.inf},
        {"unknown_payload": -1.0},
        {"substeps": 0},
        {"substeps": 2.5},
    ],
)
def test_bad_plant_options_raise_config_error(kwargs: dict) -> None:
    with pytest.raises(ConfigError, match=next(iter(kwargs))):
        PlantOptions(**kwargs)


@pytest.mark.parametrize(
    "q0", [np.zeros(5), np.full(6, np.nan), [0.0] * 5 + [np.inf], "abc"], ids=str
)
def test_a_bad_start_configuration_is_a_config_error(q0) -> None:
    with pytest.raises(ConfigError, match="start configuration"):
        ClosedLoop(DESC, q0)
