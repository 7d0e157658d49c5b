"""A computed-torque controller that survives model error: the seed's law plus a disturbance
observer in joint-acceleration space.

Computed torque on a nominal model turns the arm into six double integrators, qdd = Phi,
only when the model is right. With wrong masses, an unknown payload or friction the arm
instead does qdd = Phi + d, where d (rad/s^2, per joint) lumps every mismatch. The observer
estimates d each tick from what the arm did against what the model predicted for the torque
actually applied (after saturation):

    d_meas = (qd_k - qd_{k-1}) / dt - FD_model(q_{k-1}, qd_{k-1}, tau_{k-1})
    d_hat += alpha (d_meas - d_hat)          # first-order low-pass, time constant T_f

and the outer loop subtracts it: Phi = qdd* + Kp e + Kd de - d_hat. At rest under a constant
disturbance d_hat converges to d, so the steady-state error is zero (where the seed's law
leaves e = d / Kp). Because d_meas uses the torque that was applied, a clipped torque cannot
wind the estimate up (the saturation shows up as a smaller predicted acceleration, not as a
disturbance). The estimate belongs to the plant, not to a goal, so a new target keeps it.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from pickplace.model.arm import Arm
from pickplace.sim.controller import ControlOutput, Gains
from pickplace.sim.reference import ReferenceSample

# [s] observer time constant: 2.5 control ticks; fast enough to catch a payload while the
# lift starts, slow enough to average out the one-tick prediction error of fast moves
OBSERVER_TIME_CONSTANT = 0.05


class RobustController:
    """Computed torque with a disturbance observer; same interface as the seed's controller.

    `arm` is the controller's model (it may differ from the plant's).
    """

    def __init__(
        self,
        arm: Arm,
        gains: Gains | None = None,
        time_constant: float = OBSERVER_TIME_CONSTANT,
    ) -> None:
        self.arm = arm
        self.gains = gains or Gains.from_description(arm.description)
        self.dt = arm.description.dt
        self.alpha = self.dt / (time_constant + self.dt)  # low-pass weight per tick
        self.estimate = np.zeros(6)  # [rad/s^2] (6,) d_hat
        self._qd_last: np.ndarray | None = None  # [rad/s] (6,) velocity at the last update
        self._predicted = np.zeros(6)  # [rad/s^2] (6,) model's acceleration for the last tau

    def reset(self) -> None:
        """A new goal: nothing to forget (the disturbance estimate is the plant's)."""

    def update(self, q: np.ndarray, qd: np.ndarray, ref: ReferenceSample) -> ControlOutput:
        """Torque for the measured state (q, qd) and the reference at this tick."""
        g = self.gains
        if self._qd_last is not None:
            measured = (qd - self._qd_last) / self.dt  # [rad/s^2] mean over the last tick
            self.estimate += self.alpha * (measured - self._predicted - self.estimate)
        phi = g.kp * (ref.q - q)
        phi += g.kd * (ref.qd - qd)
        phi += ref.qdd
        phi -= self.estimate
        model, data = self.arm.model, self.arm.data
        tau = pin.rnea(model, data, q, qd, phi)
        limit = g.torque_limit
        saturated = abs(tau) > limit
        if np.count_nonzero(saturated):
            tau = np.minimum(np.maximum(tau, -limit), limit)
            self._predicted = pin.aba(model, data, q, qd, tau).copy()
        else:
            self._predicted = phi  # unclipped, the model's acceleration is Phi exactly
        self._qd_last = qd
        return ControlOutput(tau, saturated)
