"""The seed's computed-torque controller, at the description's control rate (50 Hz).

tau = M(q) Phi + C(q, qd) qd + G(q), with Phi = qdd* + Kp e + Kd de + Ki int(e) and e = q* - q,
evaluated in one RNEA pass of the controller's own model (RNEA(q, qd, Phi) is exactly that
sum). de = qd* - qd uses the measured velocity, so a step in q* gives no derivative kick.
Gains are SI: Kd = seed Kv / dt (docs/robot-description.md, "The Kv column"). The output is
clipped per joint to the torque limit (saturation acts on tau; see the description file).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pickplace.errors import ConfigError
from pickplace.model.arm import Arm
from pickplace.model.description import RobotDescription
from pickplace.sim.reference import ReferenceSample


@dataclass(frozen=True)
class Gains:
    """Per-joint PID gains and torque limits, SI units, (6,) read-only arrays."""

    kp: np.ndarray  # [1/s^2]
    kd: np.ndarray  # [1/s]
    ki: np.ndarray  # [1/s^3]
    torque_limit: np.ndarray  # [N m]

    def __post_init__(self) -> None:
        for name in ("kp", "kd", "ki", "torque_limit"):
            value = np.array(getattr(self, name), dtype=np.float64)
            if value.shape != (6,) or not np.all(np.isfinite(value)) or np.any(value < 0):
                raise ConfigError(f"gain {name} must be 6 finite values >= 0, got {value}")
            value.flags.writeable = False
            object.__setattr__(self, name, value)

    @classmethod
    def from_description(cls, description: RobotDescription) -> Gains:
        """The description's gains (the seed's Table 4 in SI for the shipped arm)."""
        return cls(
            kp=description.column("kp"),
            kd=description.column("kd"),
            ki=description.column("ki"),
            torque_limit=description.column("torque_limit"),
        )


@dataclass(frozen=True)
class ControlOutput:
    """One tick of the controller."""

    tau: np.ndarray  # [N m] (6,) commanded, after saturation
    saturated: np.ndarray  # (6,) bool: which joints were clipped this tick


class ComputedTorqueController:
    """Computed torque with a PID outer loop, anti-windup and per-joint saturation.

    `arm` is the controller's model (it may differ from the plant's).
    """

    def __init__(self, arm: Arm, gains: Gains | None = None) -> None:
        self.arm = arm
        self.gains = gains or Gains.from_description(arm.description)
        self.dt = arm.description.dt
        self._integral = np.zeros(6)  # [rad s] integral of the error
        self._has_integral = bool(np.any(self.gains.ki > 0))

    def reset(self) -> None:
        """Forget the integral of the error (e.g. when a new goal starts)."""
        self._integral[:] = 0.0

    def update(self, q: np.ndarray, qd: np.ndarray, ref: ReferenceSample) -> ControlOutput:
        """Torque for the measured state (q, qd) and the reference at this tick.

        The reference is taken as given: `make_reference` has already put unlimited joints'
        targets on the short side, so the error here is not wrapped again.
        """
        g = self.gains
        e = ref.q - q
        phi = g.kp * e
        phi += g.kd * (ref.qd - qd)
        phi += ref.qdd
        if self._has_integral:
            phi += g.ki * self._integral
        tau = pin.rnea(self.arm.model, self.arm.data, q, qd, phi)
        limit = g.torque_limit
        saturated = abs(tau) > limit
        if np.count_nonzero(saturated):  # cheaper than .any() on a (6,) array
            tau = np.minimum(np.maximum(tau, -limit), limit)
        if self._has_integral:
            # anti-windup: integrate only where the actuator is not pinned at its limit
            self._integral += np.where(saturated, 0.0, e) * self.dt
        return ControlOutput(tau, saturated)
