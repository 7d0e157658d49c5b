"""The closed loop (plant + controller + reference) and `simulate`, which logs a run.

One tick: read the plant state, sample the reference, compute the torque, hold it for dt.
Samples are logged at the start of each tick, before the torque is applied.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from pickplace.errors import ConfigError
from pickplace.model.arm import Arm
from pickplace.model.controller_kind import ControllerKind
from pickplace.model.description import RobotDescription, check_controller
from pickplace.sim.controller import ComputedTorqueController, ControlOutput, Gains
from pickplace.sim.log import SimulationLog
from pickplace.sim.plant import Plant, PlantOptions
from pickplace.sim.reference import (
    Reference,
    ReferenceKind,
    StepReference,
    StopReference,
    make_reference,
)
from pickplace.sim.robust_controller import RobustController


class ClosedLoop:
    """A plant driven by the computed-torque controller towards the current reference.

    The plant and the controller each build their own model: from `description`, and
    from `controller_description` if given (a model error). `controller` picks the seed's
    or the robust controller (None: the description's).
    """

    def __init__(
        self,
        description: RobotDescription,
        q0: np.ndarray,
        *,
        plant_options: PlantOptions | None = None,
        gains: Gains | None = None,
        controller_description: RobotDescription | None = None,
        controller: ControllerKind | None = None,
    ) -> None:
        self.description = description
        self.plant = Plant(description, q0, options=plant_options)
        # the controller's own model: it may differ from the plant's (model error, payload)
        model = Arm(description if controller_description is None else controller_description)
        kind = description.controller if controller is None else controller
        check_controller(description, kind)  # a flag may pick one the file did not
        self.controller: ComputedTorqueController | RobustController
        if kind is ControllerKind.ROBUST:
            self.controller = RobustController(model, gains)
        else:
            self.controller = ComputedTorqueController(model, gains)
        self.reference: Reference = StepReference(self.plant.q.copy(), 0.0)
        self.last_output = ControlOutput(np.zeros(6), np.zeros(6, dtype=bool))

    @property
    def t(self) -> float:
        """[s] simulated time."""
        return self.plant.t

    def set_payload(self, mass: float) -> None:
        """Carry `mass` [kg] at the ee, known to both the plant and the controller."""
        self.plant.set_payload(mass)
        self.controller.arm.set_payload(mass)

    def set_target(self, target: np.ndarray, kind: ReferenceKind = ReferenceKind.STEP) -> None:
        """Move towards joint target [rad] (6,) from the current state, starting now.

        Raises `ConfigError` for a target that is not six finite angles.
        """
        goal = np.asarray(target, dtype=np.float64)
        if goal.shape != (6,) or not np.all(np.isfinite(goal)):
            raise ConfigError(f"joint target must be 6 finite angles [rad], got {target!r}")
        self.reference = make_reference(kind, self.description, self.plant.q, goal, self.t)
        self.controller.reset()

    def hold(self) -> None:
        """Brake to a stop as fast as the description allows, then hold there."""
        self.reference = StopReference(
            self.plant.q, self.plant.qd, self.t, self.description.column("stop_acceleration")
        )
        self.controller.reset()

    def halt(self, t: float) -> None:
        """Stop the arm dead where it is and hold there from time `t` [s] (after a tick that
        diverged at `t`: the clock still advances, so listeners see time go on).

        The plant kept its last finite state; its speeds are zeroed (a simulated emergency
        brake, which no real arm has, but a simulation that diverged has no better state to
        offer), the integral is forgotten and the reference holds the current angles.
        """
        plant = self.plant
        plant.t = max(plant.t, t)
        plant.qd = np.zeros_like(plant.qd)
        plant.tau_applied = np.zeros_like(plant.tau_applied)
        self.reference = StepReference(plant.q.copy(), plant.t)
        self.controller.reset()
        self.last_output = ControlOutput(np.zeros(6), np.zeros(6, dtype=bool))

    def tick(self) -> ControlOutput:
        """One control period: compute the torque from the current state and apply it."""
        plant = self.plant
        sample = self.reference.sample_tick(plant.t, plant.dt)
        self.last_output = self.controller.update(plant.q, plant.qd, sample)
        plant.step(self.last_output.tau)
        return self.last_output


TargetCallback = Callable[[float, np.ndarray, np.ndarray], np.ndarray | None]


def simulate(
    loop: ClosedLoop,
    targets: Sequence[np.ndarray] | None = None,
    *,
    reference: ReferenceKind = ReferenceKind.STEP,
    hold: float = 2.0,
    timeout: float = 10.0,
    callback: TargetCallback | None = None,
    duration: float | None = None,
) -> SimulationLog:
    """Run the loop and log every tick.

    With `targets` (joint configurations [rad]), each becomes the reference in turn; the next
    starts `hold` seconds after the end effector first came within the reach threshold of the
    current one's pose, or `timeout` seconds after it started if it never did. With
    `callback(t, q, qd) -> target or None` (None keeps the current target) the loop runs for
    `duration` seconds instead.
    """
    _check_run_arguments(targets, callback, duration, hold, timeout)
    goals = _goals(targets)
    arm = loop.plant.arm
    threshold = loop.description.reach_threshold
    goal_points = [arm.ee_position(g) for g in goals]
    reached_t = np.full(len(goals), np.nan)

    rows: list[tuple] = []
    index = -1
    t_switch = 0.0  # [s] when the current target ends
    t_end = loop.t + duration if duration is not None else np.inf
    while True:
        plant = loop.plant
        t = plant.t
        if callback is not None:
            if t >= t_end - 1e-9:
                break
            new_target = callback(t, plant.q.copy(), plant.qd.copy())
            if new_target is not None:
                loop.set_target(new_target, reference)
        elif index < 0 or t >= t_switch - 1e-9:
            index += 1
            if index == len(goals):
                break
            loop.set_target(goals[index], reference)
            t_switch = t + timeout
        ee = arm.ee_position(plant.q)
        if (
            index >= 0
            and np.isnan(reached_t[index])
            and np.linalg.norm(ee - goal_points[index]) < threshold
        ):
            reached_t[index] = t
            t_switch = min(t_switch, t + hold)
        q, qd = plant.q, plant.qd  # the tick replaces these arrays, it never writes into them
        ref_q = loop.reference.sample(t).q
        out = loop.tick()
        rows.append((t, q, qd, ref_q, out.tau, out.saturated, ee, index))
    return _to_log(rows, goals, reached_t)


def _check_run_arguments(
    targets: Sequence[np.ndarray] | None,
    callback: TargetCallback | None,
    duration: float | None,
    hold: float,
    timeout: float,
) -> None:
    """Raise `ConfigError` for a combination of `simulate`'s arguments that cannot run."""
    if (targets is None) == (callback is None):
        raise ConfigError("simulate needs exactly one of targets or callback")
    if callback is not None and not (
        duration is not None and math.isfinite(duration) and duration > 0
    ):
        raise ConfigError(f"simulate with a callback needs a finite duration > 0, got {duration}")
    if not (math.isfinite(timeout) and timeout > 0):
        raise ConfigError(f"simulate: timeout must be a finite number > 0, got {timeout}")
    if not hold >= 0:  # also rejects NaN; inf means: stay on each target until its timeout
        raise ConfigError(f"simulate: hold must be >= 0, got {hold}")


def _goals(targets: Sequence[np.ndarray] | None) -> np.ndarray:
    """[rad] (K, 6) the joint targets, checked; (0, 6) for none (a callback's run)."""
    if targets is None:
        return np.zeros((0, 6))
    try:
        goals = np.array(targets, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError("simulate: targets must be a sequence of 6-vectors [rad]") from None
    if goals.ndim != 2 or goals.shape[0] == 0 or goals.shape[1] != 6:
        raise ConfigError(
            f"simulate: targets must have shape (K, 6) with K >= 1, got {goals.shape}"
        )
    if not np.all(np.isfinite(goals)):
        raise ConfigError("simulate: targets must be finite")
    return goals


def _to_log(rows: list[tuple], goals: np.ndarray, reached_t: np.ndarray) -> SimulationLog:
    columns: list[Any] = list(zip(*rows, strict=True)) if rows else [()] * 8
    t, q, qd, q_ref, tau, saturated, ee, index = columns
    return SimulationLog(
        t=np.array(t, dtype=np.float64),
        q=np.array(q, dtype=np.float64).reshape(-1, 6),
        qd=np.array(qd, dtype=np.float64).reshape(-1, 6),
        q_ref=np.array(q_ref, dtype=np.float64).reshape(-1, 6),
        tau=np.array(tau, dtype=np.float64).reshape(-1, 6),
        saturated=np.array(saturated, dtype=bool).reshape(-1, 6),
        ee=np.array(ee, dtype=np.float64).reshape(-1, 3),
        target_index=np.array(index, dtype=np.int64),
        targets=goals,
        reached_t=reached_t,
    )
