"""The robust controller's steady state under model error, against the seed's droop.

At rest the seed's computed torque balances the plant's gravity with its own model's:
M_hat(q) Kp e = g(q) - g_hat(q), so it droops by e = Kp^-1 M_hat(q)^-1 (g - g_hat), the
gravity-torque error seen through the controller's model. The robust controller's
disturbance observer must take that error out: steady-state error near zero.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from pickplace.errors import DescriptionError
from pickplace.model.controller_kind import ControllerKind
from pickplace.model.description import (
    RobotDescription,
    default_description_path,
    load_description,
    parse_description,
)
from pickplace.sim.closed_loop import ClosedLoop
from pickplace.sim.plant import PlantOptions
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
    robust = parse_description(raw)
    assert robust.controller is ControllerKind.ROBUST
    loop = ClosedLoop(robust, np.array(robust.rest_q))
    assert isinstance(loop.controller, RobustController)
    raw["control"]["controller"] = "fuzzy"
    with pytest.raises(DescriptionError, match=r"control\.controller"):
        parse_description(raw)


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
