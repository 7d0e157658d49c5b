"""Step-response metrics of a logged run, per joint."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from pickplace.sim.log import SimulationLog

SETTLING_BAND = 0.02  # settled: within 2 % of the step size from then on
SMALL_STEP = 1e-9  # [rad] a joint that moves less than this has no step response


@dataclass(frozen=True)
class JointStepMetrics:
    """One joint's response to one step; NaN where undefined (no step, never reached)."""

    joint: str
    start: float  # [rad]
    target: float  # [rad] as reached (unlimited joints on the short side)
    rise_time: float  # [s] from 10 % to 90 % of the step
    overshoot: float  # [%] of the step size, 0 when it never passes the target
    settling_time: float  # [s] after the step, when it enters the 2 % band for good
    peak_torque: float  # [N m] max |tau|


@dataclass(frozen=True)
class StepMetrics:
    """Per-joint metrics and when the end effector reached the target."""

    joints: tuple[JointStepMetrics, ...]  # (6,)
    reached_time: float  # [s] after the step; NaN if never within the threshold

    def to_json(self) -> dict:
        """A JSON-ready dict, NaN written as null."""

        def clean(value: object) -> object:
            return None if isinstance(value, float) and math.isnan(value) else value

        return {
            "reached_time_s": clean(self.reached_time),
            "joints": [{k: clean(v) for k, v in asdict(j).items()} for j in self.joints],
        }


def _first_time(t: np.ndarray, condition: np.ndarray) -> float:
    hits = np.flatnonzero(condition)
    return float(t[hits[0]]) if hits.size else math.nan


def step_metrics(log: SimulationLog, joint_names: tuple[str, ...], target: int = 0) -> StepMetrics:
    """Metrics of the step to `log.targets[target]`, measured over that target's samples."""
    rows = log.target_index == target
    t = log.t[rows] - log.t[rows][0]
    q, tau = log.q[rows], log.tau[rows]
    start = q[0]
    goal = log.q_ref[rows][-1]  # final reference: the target as unwrapped by the reference
    joints = []
    for j, name in enumerate(joint_names):
        delta = goal[j] - start[j]
        peak = float(np.max(np.abs(tau[:, j])))
        if abs(delta) < SMALL_STEP:
            joints.append(JointStepMetrics(name, start[j], goal[j], *(math.nan,) * 3, peak))
            continue
        progress = (q[:, j] - start[j]) / delta  # 0 at the start, 1 at the target
        rise = _first_time(t, progress >= 0.9) - _first_time(t, progress >= 0.1)
        overshoot = max(0.0, float(np.max(progress)) - 1.0) * 100.0
        outside = np.flatnonzero(np.abs(progress - 1.0) > SETTLING_BAND)
        if outside.size == 0:
            settling = 0.0
        elif outside[-1] + 1 < len(t):
            settling = float(t[outside[-1] + 1])
        else:
            settling = math.nan
        joints.append(
            JointStepMetrics(name, float(start[j]), float(goal[j]), rise, overshoot, settling, peak)
        )
    reached = log.reached_t[target] - log.t[rows][0]
    return StepMetrics(tuple(joints), float(reached))
