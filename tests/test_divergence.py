"""A diverging simulation stops and says so: the plant's per-tick check, and `pickplace step`
with a plant ten times lighter than the controller's model (exit 1, one line, no metrics or
figures)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from process_helpers import PICKPLACE

from pickplace.errors import PickPlaceError, SimulationDivergedError
from pickplace.model.loader import load_description
from pickplace.sim.closed_loop import ClosedLoop, simulate
from pickplace.sim.plant import DIVERGED_SPEED, Plant, PlantOptions

DESC = load_description()


def _holding_torque(plant: Plant) -> np.ndarray:
    return pin.rnea(plant.arm.model, plant.arm.data, plant.q, plant.qd, np.zeros(6))


def test_non_finite_torque_stops_the_plant_and_keeps_its_last_state() -> None:
    plant = Plant(DESC, DESC.rest_q)
    plant.step(_holding_torque(plant))
    q, qd, t = plant.q.copy(), plant.qd.copy(), plant.t
    tau = _holding_torque(plant)
    tau[2] = np.nan
    with pytest.raises(SimulationDivergedError) as info:
        plant.step(tau)
    error = info.value
    assert isinstance(error, PickPlaceError)
    assert error.t == pytest.approx(t + DESC.dt, abs=1e-12)
    assert 1 <= error.joint <= 3  # NaN spreads from joint 3 towards the base in the ABA
    assert re.fullmatch(
        rf"simulation diverged at t = {t + DESC.dt:.2f} s \(joint {error.joint}\): "
        "non-finite state",
        str(error),
    )
    # the bad state was not taken on: whoever catches this sees the last finite state
    np.testing.assert_array_equal(plant.q, q)
    np.testing.assert_array_equal(plant.qd, qd)
    assert plant.t == t


@pytest.mark.parametrize("joint", [1, 4, 6])
def test_joint_faster_than_the_bound_is_named(joint: int) -> None:
    qd0 = np.zeros(6)
    qd0[joint - 1] = 1.5 * DIVERGED_SPEED  # [rad/s] finite, but beyond any real joint
    plant = Plant(DESC, DESC.rest_q, qd0=qd0)
    with pytest.raises(SimulationDivergedError) as info:
        plant.step(_holding_torque(plant))
    assert info.value.joint == joint
    assert f"(joint {joint}): joint speeds 1.5e+03 rad/s together" in str(info.value)
    assert f"beyond {DIVERGED_SPEED:g} rad/s" in str(info.value)


def test_fast_but_physical_speed_is_not_divergence() -> None:
    qd0 = np.zeros(6)
    qd0[5] = 0.5 * DIVERGED_SPEED  # [rad/s] j6 spinning alone about its own symmetric axis
    plant = Plant(DESC, DESC.rest_q, qd0=qd0)
    for _ in range(5):
        plant.step(_holding_torque(plant))
    assert np.all(np.isfinite(plant.q))


def test_light_plant_diverges_before_any_nan_reaches_the_log() -> None:
    """mass scale 0.1: the controller's torque is 10x too large for the light plant, the
    loop is unstable (effective Kd dt = 1.5 for j4-j6); the run raises instead of logging."""
    loop = ClosedLoop(DESC, DESC.rest_q.copy(), plant_options=PlantOptions(mass_scale=0.1))
    target = np.array([0.5, 1.2, -1.2, 0.0, 0.0, 0.0])
    with pytest.raises(SimulationDivergedError) as info:
        simulate(loop, [target], hold=np.inf, timeout=2.0)
    # measured 0.94 s with the bound at 1000 rad/s (NaN came at tick 49, 0.98 s, unchecked)
    assert 0.5 < info.value.t < 1.0
    assert np.all(np.isfinite(loop.plant.q)) and np.all(np.isfinite(loop.plant.qd))


def test_cli_step_with_diverging_plant_exits_1_without_outputs(tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = subprocess.run(
        [
            PICKPLACE,
            "step",
            "--to",
            "0.5,1.2,-1.2,0,0,0",
            "--mass-scale",
            "0.1",
            "--duration",
            "2",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 1, result.stderr
    assert result.stdout == ""  # no metrics table
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr
    assert re.match(
        r"pickplace: error: simulation diverged at t = 0\.\d\d s \(joint \d\)", lines[0]
    )
    assert not out.exists()  # no figure, no step.json, not even the folder it made
