"""The bus-free direct port against `run_demo`: same joint trajectory, same report.

`run_demo` runs in process on the local bus; its Recorder (the real class, with one hook that
keeps a reference to it) holds every joint state its client received. The direct port's
recorder must hold the same states: q within 1e-9 rad at every tick, and the report must be
equal field for field except the wall time.
"""

from __future__ import annotations

import numpy as np
import pytest

import pickplace.run.task_run as task_run_module
from pickplace.model.arm import Arm
from pickplace.model.controller_kind import ControllerKind
from pickplace.model.description import RobotDescription
from pickplace.run.demo import run_demo
from pickplace.run.direct_run import DirectRun, RunSpec
from pickplace.run.options import RobotOptions
from pickplace.run.report import Report
from pickplace.run.state_recorder import Recorder
from pickplace.sim.plant import PlantOptions
from pickplace.task.pattern import Pattern, load_pattern
from pickplace.task.runner import BrickStatus

TRAJECTORY_TOLERANCE = 1e-9  # [rad]

CASES = {
    "ideal plant, seed controller": (None, None),
    # 2 % mass error and 50 g unknown: the seed's descents fail and retry (failures covered)
    "model error, seed controller": (
        PlantOptions(mass_scale=1.02, unknown_payload=0.05),
        ControllerKind.SEED,
    ),
    "model error, friction, lag, robust controller": (
        PlantOptions(
            mass_scale=0.85,
            unknown_payload=0.4,
            viscous_friction=(0.5,) * 6,
            coulomb_friction=(0.02,) * 6,  # small: Coulomb friction multiplies the substeps
            motor_time_constant=0.01,
        ),
        ControllerKind.ROBUST,
    ),
    # torques 20x too large for this plant: it diverges, the goals abort with the reason
    "diverging simulation": (PlantOptions(mass_scale=0.05), ControllerKind.SEED),
}


def _demo_states(monkeypatch, pattern: Pattern, robot: RobotOptions) -> tuple[Report, Recorder]:
    recorders: list[Recorder] = []

    class KeptRecorder(Recorder):
        def __init__(self) -> None:
            super().__init__()
            recorders.append(self)

    monkeypatch.setattr(task_run_module, "Recorder", KeptRecorder)
    report = run_demo(pattern, robot=robot)
    assert len(recorders) == 1
    return report, recorders[0]


@pytest.mark.parametrize("case", list(CASES))
def test_direct_port_matches_run_demo(
    case: str, description: RobotDescription, monkeypatch
) -> None:
    plant_options, controller = CASES[case]
    pattern = load_pattern("row", Arm(description))
    robot = RobotOptions(description, plant_options=plant_options, controller=controller)
    demo_report, demo_recorder = _demo_states(monkeypatch, pattern, robot)

    run = DirectRun(RunSpec(pattern, description, plant_options, controller))
    direct_report = run.run()

    demo_states, direct_states = demo_recorder.states, run.recorder.states
    assert len(direct_states) == len(demo_states) > 50  # the diverging case ends after 61
    t_demo = np.array([s.t for s in demo_states])
    t_direct = np.array([s.t for s in direct_states])
    np.testing.assert_array_equal(t_direct, t_demo)
    q_demo = np.array([s.q for s in demo_states])
    q_direct = np.array([s.q for s in direct_states])
    assert np.max(np.abs(q_direct - q_demo)) <= TRAJECTORY_TOLERANCE
    assert [s.held for s in direct_states] == [s.held for s in demo_states]

    demo_json, direct_json = demo_report.to_json(), direct_report.to_json()
    demo_json.pop("wall_time_s")
    direct_json.pop("wall_time_s")
    assert direct_json == demo_json
    assert direct_report.final_bricks == demo_report.final_bricks
    assert direct_report.violations == demo_report.violations


def test_a_diverging_run_fails_its_bricks_with_the_reason(description: RobotDescription) -> None:
    pattern = load_pattern("row", Arm(description))
    plant_options, controller = CASES["diverging simulation"]
    report = DirectRun(RunSpec(pattern, description, plant_options, controller)).run()
    assert all(b.status is not BrickStatus.PLACED for b in report.bricks)
    assert any("simulation diverged" in b.reason for b in report.bricks)


def test_cases_cover_success_and_failure(description: RobotDescription) -> None:
    """The parity cases above are not all the easy path: the seed with model error fails."""
    pattern = load_pattern("row", Arm(description))
    plant_options, controller = CASES["model error, seed controller"]
    report = DirectRun(RunSpec(pattern, description, plant_options, controller)).run()
    assert any(b.status is not BrickStatus.PLACED for b in report.bricks)
    assert any(b.attempts > 1 for b in report.bricks)
    nominal = DirectRun(RunSpec(pattern, description)).run()
    assert nominal.all_placed
