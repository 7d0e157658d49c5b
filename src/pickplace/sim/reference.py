"""Joint references: where the controller wants the arm at each instant.

`step` is the seed's (q* jumps to the target, the parity default); `smooth` is a quintic
time scaling that brings every joint to rest at its target at the same instant, its duration
the shortest that respects each joint's velocity and acceleration limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pickplace.model.angles import nearest_equivalent
from pickplace.model.description import RobotDescription
from pickplace.model.reference_kind import ReferenceKind

# Peaks of the quintic s(u) = 10u^3 - 15u^4 + 6u^5 on u in [0, 1]
QUINTIC_PEAK_VELOCITY = 15.0 / 8.0  # max ds/du
QUINTIC_PEAK_ACCELERATION = 10.0 / math.sqrt(3.0)  # max d2s/du2


@dataclass(frozen=True)
class ReferenceSample:
    """Desired joint position, velocity and acceleration at one instant."""

    q: np.ndarray  # [rad] (6,)
    qd: np.ndarray  # [rad/s] (6,)
    qdd: np.ndarray  # [rad/s^2] (6,)


class Reference:
    """Base class: a target, the time it starts, and `sample(t)`."""

    def __init__(self, target: np.ndarray, t0: float) -> None:
        self.target = np.array(target, dtype=np.float64)  # [rad] (6,)
        self.t0 = t0  # [s]
        self.duration = 0.0  # [s] until the reference rests at the target

    def sample(self, t: float) -> ReferenceSample:
        """The reference at time t [s]."""
        raise NotImplementedError

    def sample_tick(self, t: float, dt: float) -> ReferenceSample:
        """The reference at t, with qdd the mean acceleration over the tick [t, t + dt].

        The controller holds its torque for the whole tick, so the acceleration to feed
        forward is the tick's mean, (qd*(t + dt) - qd*(t)) / dt, not the value at t: a
        brake shorter than a tick, or a quintic's changing acceleration, is then followed
        without the lag a point sample leaves.
        """
        now = self.sample(t)
        mean = (self.sample(t + dt).qd - now.qd) / dt
        return ReferenceSample(now.q, now.qd, mean)


class StepReference(Reference):
    """q* = target from t0 on, with zero velocity and acceleration (seed section 3)."""

    def __init__(self, target: np.ndarray, t0: float = 0.0) -> None:
        super().__init__(target, t0)
        zero = np.zeros_like(self.target)
        self._sample = ReferenceSample(self.target, zero, zero)

    def sample(self, t: float) -> ReferenceSample:
        """The target, whatever t is."""
        return self._sample

    def sample_tick(self, t: float, dt: float) -> ReferenceSample:
        """The target (constant, so no mean acceleration to compute)."""
        return self._sample


class SmoothReference(Reference):
    """Quintic time scaling from `start` (at rest) to `target`, all joints arriving together."""

    def __init__(
        self,
        start: np.ndarray,
        target: np.ndarray,
        t0: float,
        velocity_limit: np.ndarray,
        acceleration_limit: np.ndarray,
    ) -> None:
        super().__init__(target, t0)
        self.start = np.array(start, dtype=np.float64)
        self.delta = self.target - self.start
        distance = np.abs(self.delta)
        by_velocity = QUINTIC_PEAK_VELOCITY * distance / velocity_limit
        by_acceleration = np.sqrt(QUINTIC_PEAK_ACCELERATION * distance / acceleration_limit)
        self.duration = float(max(np.max(by_velocity), np.max(by_acceleration)))

    def sample(self, t: float) -> ReferenceSample:
        """Position, velocity and acceleration of the quintic at time t [s]."""
        if self.duration == 0.0 or t >= self.t0 + self.duration:
            zero = np.zeros_like(self.target)
            return ReferenceSample(self.target, zero, zero)
        u = max(0.0, (t - self.t0) / self.duration)
        s = u**3 * (10.0 - 15.0 * u + 6.0 * u * u)
        ds = 30.0 * u * u * (1.0 - u) ** 2 / self.duration
        dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / self.duration**2
        return ReferenceSample(self.start + s * self.delta, ds * self.delta, dds * self.delta)


class StopReference(Reference):
    """Brake each joint from velocity `qd0` at its stop acceleration, then hold still.

    Used when a goal is canceled or aborted: the arm stops as fast as the description allows
    and stays where it stopped, instead of springing back to where the cancel found it.
    """

    def __init__(
        self, q0: np.ndarray, qd0: np.ndarray, t0: float, deceleration: np.ndarray
    ) -> None:
        self.q0 = np.array(q0, dtype=np.float64)
        self.qd0 = np.array(qd0, dtype=np.float64)
        self.stop_times = np.abs(self.qd0) / deceleration  # [s] (6,)
        self.braking = -np.sign(self.qd0) * deceleration  # [rad/s^2] (6,)
        target = self.q0 + 0.5 * self.qd0 * self.stop_times
        super().__init__(target, t0)
        self.duration = float(np.max(self.stop_times))

    def sample(self, t: float) -> ReferenceSample:
        """Position, velocity and acceleration of the braking profile at time t [s]."""
        s = np.clip(t - self.t0, 0.0, self.stop_times)  # per-joint time spent braking
        moving = (t - self.t0) < self.stop_times
        q = self.q0 + self.qd0 * s + 0.5 * self.braking * s * s
        return ReferenceSample(q, self.qd0 + self.braking * s, np.where(moving, self.braking, 0.0))


def make_reference(
    kind: ReferenceKind,
    description: RobotDescription,
    q_now: np.ndarray,
    target: np.ndarray,
    t0: float,
) -> Reference:
    """A reference of `kind` from `q_now` to `target`, starting at t0 [s].

    Unlimited joints (joint 1 and the wrist) aim at the equivalent of the target that is
    nearest `q_now`, so they turn the shorter way (seed section 3).
    """
    goal = nearest_equivalent(
        np.asarray(target, float), np.asarray(q_now, float), ~description.limited
    )
    if kind is ReferenceKind.STEP:
        return StepReference(goal, t0)
    return SmoothReference(
        q_now,
        goal,
        t0,
        description.column("velocity_limit"),
        description.column("acceleration_limit"),
    )
