"""A computed-torque controller that survives model error: the seed's law plus a disturbance
observer in joint-acceleration space.

Computed torque on a nominal model turns the arm into six double integrators, qdd = Phi,
only when the model is right. With wrong masses, an unknown payload or friction the arm
instead does qdd = Phi + d, where d (rad/s^2, per joint) lumps every mismatch. The observer
estimates d each tick from what the arm did against what the model predicts for the torque
actually applied (after saturation), both as means over the tick:

    d_meas = (qd_k - qd_{k-1}) / dt - (a_start + a_end) / 2
    a_start = FD_model(q_{k-1}, qd_{k-1}, tau_{k-1}),  a_end = FD_model(q_k, qd_k, tau_{k-1})
    d_hat += alpha (d_meas - d_hat)          # first-order low-pass, time constant T_f

The model's mean acceleration over the tick is taken by the trapezoid rule. The start value
alone would count as disturbance what is only the arm's own dynamics changing within the
held tick (inertia, Coriolis and gravity at the new pose): at 10-25 Hz with gains near the
natural-frequency bound that error fed back through d_hat and made a nominal arm diverge
(exact model, no clipping), where the seed's law ran the same steps cleanly.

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
from pickplace.model.stability import OBSERVER_TIME_CONSTANT
from pickplace.sim.controller import ControlOutput, Gains
from pickplace.sim.reference import ReferenceSample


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
        # the last tick's start: q [rad], qd [rad/s], the torque held [N m] and the model's
        # acceleration for it there [rad/s^2], each (6,); None before the first update
        self._last: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        """A new goal: nothing to forget (the disturbance estimate is the plant's)."""

    def update(self, q: np.ndarray, qd: np.ndarray, ref: ReferenceSample) -> ControlOutput:
        """Torque for the measured state (q, qd) and the reference at this tick."""
        g = self.gains
        model, data = self.arm.model, self.arm.data
        if self._last is not None:
            _, qd_start, tau_held, a_start = self._last
            measured = (qd - qd_start) / self.dt  # [rad/s^2] mean over the last tick
            a_end = pin.aba(model, data, q, qd, tau_held)  # the model, at the tick's end
            predicted = 0.5 * (a_start + a_end)
            self.estimate += self.alpha * (measured - predicted - self.estimate)
        phi = g.kp * (ref.q - q)
        phi += g.kd * (ref.qd - qd)
        phi += ref.qdd
        phi -= self.estimate
        tau = pin.rnea(model, data, q, qd, phi)
        limit = g.torque_limit
        saturated = abs(tau) > limit
        if np.count_nonzero(saturated):
            tau = np.minimum(np.maximum(tau, -limit), limit)
            a_start = pin.aba(model, data, q, qd, tau).copy()
        else:
            a_start = phi  # unclipped, the model's acceleration is Phi exactly
        self._last = (q, qd, tau, a_start)
        return ControlOutput(tau, saturated)
