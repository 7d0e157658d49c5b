"""The robust controller's steady state under model error, against the seed's droop.

At rest the seed's computed torque balances the plant's gravity with its own model's:
M_hat(q) Kp e = g(q) - g_hat(q), so it droops by e = Kp^-1 M_hat(q)^-1 (g - g_hat), the
gravity-torque error seen through the controller's model. The robust controller's
disturbance observer must take that error out: steady-state error near zero.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib

import numpy as np
import pinocchio as pin
import pytest
from description_helpers import dump

from pickplace.errors import DescriptionError
from pickplace.model.arm import Arm
from pickplace.model.controller_kind import ControllerKind
from pickplace.model.description import RobotDescription, check_controller, default_description_path
from pickplace.model.loader import description_from, load_description
from pickplace.model.stability import observer_loop_matrix
from pickplace.sim.closed_loop import ClosedLoop, simulate
from pickplace.sim.plant import Plant, PlantOptions
from pickplace.sim.reference import StepReference
from pickplace.sim.robust_controller import RobustController

HOLD_TICKS = 1000  # 20 s at 50 Hz: the slowest decay, exp(-kd t / 2) on j3, is e^-50 by then
TARGET = np.array([0.4, 1.1, -1.3, 0.2, -0.3, 0.1])  # [rad] arm reaching out, inside limits


def _settle(description, controller, options, known_payload=0.0) -> ClosedLoop:
    loop = ClosedLoop(description, TARGET, plant_options=options, controller=controller)
    loop.set_payload(known_payload)
    loop.set_target(TARGET)
    for _ in range(HOLD_TICKS):
        loop.tick()
    return loop


def _predicted_droop(loop: ClosedLoop, description: RobotDescription) -> np.ndarray:
    """[rad] (6,) Kp^-1 M_hat^-1 (g_plant - g_model) at the loop's final configuration."""
    q = loop.plant.q
    tau_error = loop.plant.arm.gravity(q) - loop.controller.arm.gravity(q)
    accel_error = np.linalg.solve(loop.controller.arm.mass_matrix(q), tau_error)
    return accel_error / description.column("kp")


@pytest.mark.parametrize(
    ("mass_scale", "unknown_payload", "known_payload"),
    [(1.0, 0.3, 0.0), (1.0, 0.5, 1.0), (0.8, 0.2, 1.0), (1.2, 0.0, 0.0)],
)
def test_robust_removes_the_droop_the_seed_keeps(
    description: RobotDescription, mass_scale: float, unknown_payload: float, known_payload: float
) -> None:
    options = PlantOptions(mass_scale=mass_scale, unknown_payload=unknown_payload)
    seed = _settle(description, ControllerKind.SEED, options, known_payload)
    droop = TARGET - seed.plant.q
    predicted = _predicted_droop(seed, description)
    # the seed's droop is real (mm at the tool) and is the one the gravity error predicts
    assert np.max(np.abs(droop)) > 5e-3
    np.testing.assert_allclose(droop, predicted, rtol=1e-6, atol=1e-9)
    assert np.max(np.abs(seed.plant.qd)) < 1e-9  # it is a steady state

    robust = _settle(description, ControllerKind.ROBUST, options, known_payload)
    error = TARGET - robust.plant.q
    # measured 1e-12 - 1e-10 rad; 1e-7 rad is 0.1 um at the 1 m reach
    assert np.max(np.abs(error)) < 1e-7
    assert np.max(np.abs(error)) < 1e-4 * np.max(np.abs(droop))


def test_robust_estimate_survives_a_new_target(description: RobotDescription) -> None:
    """The disturbance estimate is the plant's: a new goal does not reset it."""
    options = PlantOptions(unknown_payload=0.4)
    loop = _settle(description, ControllerKind.ROBUST, options)
    assert isinstance(loop.controller, RobustController)
    estimate = loop.controller.estimate.copy()
    assert np.max(np.abs(estimate)) > 0.05  # [rad/s^2] the payload's gravity, seen
    loop.set_target(TARGET)
    np.testing.assert_array_equal(loop.controller.estimate, estimate)


def test_controller_is_selectable_in_the_description(description: RobotDescription) -> None:
    assert description.controller is ControllerKind.SEED  # the shipped default: parity
    raw = _raw_shipped()
    raw["control"]["controller"] = "robust"
    robust = description_from(raw)
    assert robust.controller is ControllerKind.ROBUST
    loop = ClosedLoop(robust, np.array(robust.rest_q))
    assert isinstance(loop.controller, RobustController)
    raw["control"]["controller"] = "fuzzy"
    with pytest.raises(DescriptionError, match=r"control\.controller"):
        description_from(raw)


def _raw_shipped() -> dict:
    return tomllib.loads(default_description_path().read_text(encoding="utf-8"))


def test_robust_controller_holds_on_the_ideal_plant() -> None:
    """No model error: the robust controller holds exactly where the seed's does."""
    description = load_description()
    loop = _settle(description, ControllerKind.ROBUST, PlantOptions())
    assert np.max(np.abs(TARGET - loop.plant.q)) < 1e-9


def test_demo_runs_the_controller_asked_for(tmp_path, capsys) -> None:
    """`pickplace demo --controller robust` places every brick; the flag is refused with a
    remote robot (whose controller was chosen when it started), before any connection."""
    import json

    from pickplace.cli.main import main

    assert main(["demo", "--controller", "robust", "--no-figures", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert all(b["status"] == "placed" for b in report["bricks"])
    capsys.readouterr()
    code = main(["demo", "--controller", "robust", "--connect", "tcp/127.0.0.1:9"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "--controller applies in process" in err[0]


def _with_gains(kp: float, kd: float, rate_hz: float, **joint_fields: float) -> RobotDescription:
    """The shipped arm with every joint's kp, kd (and `joint_fields`) at `rate_hz`, unchecked:
    the loop below is built from its parts, as the loader's rule is what is under test."""
    base = load_description()
    joints = tuple(dataclasses.replace(j, kp=kp, kd=kd, **joint_fields) for j in base.joints)
    return dataclasses.replace(base, joints=joints, rate_hz=rate_hz)


def test_nominal_robust_loop_at_10_hz_takes_the_corner_step() -> None:
    """Exact model, no clipping, 10 Hz, gains at the natural-frequency bound: with the
    observer's prediction taken at the tick's start only, the arm's own dynamics changing
    within a 0.1 s tick read as disturbance and this step diverged at t = 1.40 s (the seed's
    law ran it cleanly). The trapezoid prediction keeps it a nominal loop."""
    # (the loader refuses these gains now, 0.4 rad a tick > 0.3: built past it, as the loop
    # is what is under test)
    desc = dataclasses.replace(_with_gains(16.0, 4.8, 10.0), controller=ControllerKind.ROBUST)
    lower = np.where(desc.limited, desc.lower, -np.pi)
    upper = np.where(desc.limited, desc.upper, np.pi)
    loop = ClosedLoop(desc, lower.copy())
    log = simulate(loop, [upper.copy()], hold=math.inf, timeout=2.0)  # raises if it diverges
    assert np.max(np.abs(log.qd)) < 30.0  # [rad/s] measured 15.1 (diverged: > 1e3)


@pytest.mark.parametrize(
    ("kp", "kd", "rate_hz", "mass_scale"),
    [(0.2, 6.8, 10.0, 0.5), (0.2, 6.8, 10.0, 2.0), (15.0, 7.5, 50.0, 0.5), (15.0, 7.5, 50.0, 2.0),
     (16.0, 4.8, 10.0, 0.5), (16.0, 4.8, 10.0, 2.0)],
)  # fmt: skip
def test_observer_loop_model_predicts_the_real_loop_under_mass_error(
    kp: float, kd: float, rate_hz: float, mass_scale: float
) -> None:
    """The robust rule's linear model against the real plant and controller: gravity off and
    torque limits out of the way (neither is what the model is about), a 1e-6 rad offset
    grows or decays per tick at the predicted pole radius (measured within 0.3 %)."""
    desc = _with_gains(kp, kd, rate_hz, torque_limit=1e5)
    predicted = max(abs(np.linalg.eigvals(observer_loop_matrix(kp, kd, desc.dt, 1 / mass_scale))))
    plant = Plant(desc, desc.rest_q + 1e-6, options=PlantOptions(mass_scale=mass_scale))
    controller = RobustController(Arm(desc))
    for arm in (plant.arm, controller.arm):
        arm.model.gravity = pin.Motion.Zero()
    reference = StepReference(desc.rest_q.copy(), 0.0)
    sizes = []  # norm of (q error [rad], qd dt [rad]) after each tick
    while len(sizes) < 300 and (not sizes or sizes[-1] < 1e-3):
        sample = reference.sample_tick(plant.t, plant.dt)
        plant.step(controller.update(plant.q, plant.qd, sample).tau)
        sizes.append(float(np.linalg.norm(np.r_[plant.q - desc.rest_q, plant.qd * desc.dt])))
    measured = (sizes[-1] / sizes[-41]) ** (1 / 40)
    if predicted < 1.0:
        assert measured == pytest.approx(predicted, rel=0.01)
    else:  # 1.30 predicted; 1.16 over the window, which still holds the other modes
        assert measured > 1.1 and sizes[-1] >= 1e-3


def test_gains_the_observer_destabilizes_are_refused_for_the_robust_controller(tmp_path, capsys):
    """kp 0.2, kd 6.8 at 10 Hz: a stable, overdamped seed loop, but the robust controller's
    loop has pole radius 1.30 when the masses are half the model's. Refused when the file or
    a flag picks the robust controller, naming the joint, the error and the radius."""
    from pickplace.cli.main import main

    raw = _raw_shipped()
    raw["control"]["rate_hz"] = 10.0
    for joint in raw["joint"]:
        joint.update(kp=0.2, kd=6.8)
    seed = description_from(raw)  # the seed's loop is fine
    raw["control"]["controller"] = "robust"
    with pytest.raises(DescriptionError) as refused:
        description_from(raw, "robot.toml")
    assert re.fullmatch(
        r"robot\.toml: joint\[0\]\.kp/kd: gains kp = 0\.2, kd = 6\.8 at 10 Hz with the robust "
        r"controller: .*masses are off by x0\.5: pole radius 1\.299\d* >= 1 .*",
        str(refused.value),
    ), refused.value
    with pytest.raises(DescriptionError, match=r"joint\[0\]\.kp/kd"):
        ClosedLoop(seed, seed.rest_q.copy(), controller=ControllerKind.ROBUST)

    path = tmp_path / "robot.toml"
    raw["control"]["controller"] = "seed"
    path.write_text(dump(raw))
    out = tmp_path / "out"
    for argv in (
        ["demo", "--robot", str(path), "--controller", "robust", "--out", str(out)],
        ["sweep", "--robot", str(path), "--controller", "robust", "--runs", "1", "--out", str(out)],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "with the robust controller" in err, err
        assert not out.exists()  # refused before any folder


def test_the_shipped_gains_suit_the_robust_controller_with_margin() -> None:
    """Largest pole radius over masses x0.5 to x2: 0.957 on j3 (see the observer model)."""
    desc = load_description()
    radii = [
        max(abs(np.linalg.eigvals(observer_loop_matrix(j.kp, j.kd, desc.dt, g))))
        for j in desc.joints
        for g in np.geomspace(0.5, 2.0, 13)
    ]
    assert max(radii) < 0.97
    check_controller(desc, ControllerKind.ROBUST)
