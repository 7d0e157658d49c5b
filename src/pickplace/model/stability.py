"""Poles of the discrete closed loop of one joint under the seed's controller.

With computed torque and an exact model, each joint's acceleration is the outer-loop command
Phi, held for one control period dt (zero-order hold). For one joint, with x = q - q* (a
constant target; qd* = qdd* = 0) and I the integral of the error e = -x, the controller as
implemented (`ComputedTorqueController.update`) computes at tick k

    u_k = -Kp x_k - Kd v_k + Ki I_k        (I_k from the earlier ticks only)
    I_{k+1} = I_k - x_k dt                 (the integral is advanced after Phi)

and the plant integrates the double integrator exactly over the tick:

    x_{k+1} = x_k + dt v_k + dt^2 / 2 u_k
    v_{k+1} = v_k + dt u_k

So z_{k+1} = A z_k with z = (x, v, I) and

        | 1 - Kp dt^2/2   dt - Kd dt^2/2   Ki dt^2/2 |
    A = | -Kp dt          1 - Kd dt        Ki dt     |
        | -dt             0                1         |

Without the integral term (Ki = 0) the I row decouples (a pole at 1 that no state feeds) and
the loop is the upper-left 2 x 2 block. The poles are the eigenvalues of A; the loop is
stable when every pole lies inside the unit circle. Each pole z maps to the equivalent
continuous pole s = ln(z) / dt, whose damping ratio -Re(s) / |s| says how it rings (a
negative real z rings at the Nyquist frequency, and its damping ratio says how fast that
dies out).

The robust controller (`RobustController`) drops the integral term and subtracts a
disturbance estimate d: u_k = -Kp x_k - Kd v_k - d_k. Its observer low-pass filters, with
weight alpha = dt / (T_f + dt) per tick, the acceleration the arm showed beyond the model's
prediction. On an exact model that difference is zero and d decays on its own (a pole at
1 - alpha beside the PD poles). The observer exists for the model being wrong, though, and
then it closes a loop of its own: if the plant accelerates g times what the model predicts
(g = 1 / the mass error), it measures (g - 1) u_k, so with z = (x, v, d)

    x_{k+1} = x_k + dt v_k + g dt^2 / 2 u_k
    v_{k+1} = v_k + g dt u_k
    d_{k+1} = (1 - alpha) d_k + alpha (g - 1) u_k

The loader asks this loop to be stable for every g from 1 / ROBUST_MASS_ERROR to
ROBUST_MASS_ERROR: high Kd dt at a low rate with a fast observer is what fails.

The poles are those of the linear loop; they say nothing once the loop runs far from it. A
natural frequency sqrt(Kp) close to the control rate is such a case: the hold then lasts a
large part of a period, and the loop asks accelerations that the motors, and the computed
torque's decoupling of the joints, cannot deliver within a tick. The loop must sample each
natural period many times (digital control's usual rule of thumb is 10-30 samples per period
of the closed loop); the bound below asks ~21.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass

import numpy as np

# Thresholds: reasons in the comments, the seed's values for scale (radius 0.924-0.950,
# damping ratio 0.79-0.99, slowest time constant 0.25-0.39 s at 50 Hz).
MAX_POLE_RADIUS = 1.0  # a pole on or outside the unit circle: the error grows (unstable)
MIN_DAMPING_RATIO = 0.3  # below: a step overshoots by more than ~37 % and rings (badly damped)
MAX_TIME_CONSTANT = 60.0  # [s] slower: the error would outlast any goal timeout (10 s default)
# [rad per tick] sqrt(Kp) dt: the PD loop's natural frequency times the control period, at most
# 0.3, i.e. at least 2 pi / 0.3 ~ 21 ticks per natural period, the middle of digital control's
# 10-30. One joint alone diverged from 0.55-0.6 on (tools/fuzz_descriptions.py), but whole arms
# with several joints near the bound, at 10-25 Hz and with an exact model, diverge from 0.38
# on (5 of ~490 of such a family pass a bound of 0.5), and so do the seed's gains at
# 10 Hz (0.39) carrying a 2 kg tool. The seed is at 0.077 (50 Hz); its gains need 13 Hz.
MAX_NATURAL_FREQUENCY_TICK = 0.3
# [s] the robust controller's observer time constant: 2.5 ticks at the seed's 50 Hz; fast
# enough to catch a payload while the lift starts, slow enough to average the one-tick
# prediction error of fast moves
OBSERVER_TIME_CONSTANT = 0.05
# the factor the plant's masses may be off by, either way, with the robust controller's loop
# still stable: twice the +-20 % its sweep is shown to absorb, and then some
ROBUST_MASS_ERROR = 2.0
_MASS_ERRORS = np.geomspace(1.0 / ROBUST_MASS_ERROR, ROBUST_MASS_ERROR, 13)  # g, with 1


@dataclass(frozen=True)
class JointPoles:
    """The discrete closed-loop poles of one joint and what they mean."""

    poles: tuple[complex, ...]  # (2,) without integral term, (3,) with it
    dt: float  # [s] control period
    natural_frequency: float = 0.0  # [rad/s] sqrt(Kp) of the PD part

    @property
    def radius(self) -> float:
        """Largest |z|: below 1 the loop is stable; the error shrinks by this per tick."""
        return max(abs(z) for z in self.poles)

    @property
    def damping_ratio(self) -> float:
        """Smallest damping ratio of the equivalent continuous poles s = ln(z) / dt."""
        return min(_damping(z) for z in self.poles)

    @property
    def time_constant(self) -> float:
        """[s] Slowest decay, -dt / ln|z| of the largest pole (inf when |z| >= 1)."""
        r = self.radius
        if r >= 1.0:
            return math.inf
        if r == 0.0:
            return 0.0
        return -self.dt / math.log(r)

    def problem(self) -> str | None:
        """Why these gains are refused (one phrase naming the pole radius), or None."""
        r = self.radius
        if not r < MAX_POLE_RADIUS:
            return f"unstable closed loop: pole radius {r:.6g} >= {MAX_POLE_RADIUS:g}"
        tick = self.natural_frequency * self.dt
        if tick > MAX_NATURAL_FREQUENCY_TICK:
            return (
                f"closed loop too fast for the control rate: pole radius {r:.6g}, natural "
                f"frequency sqrt(kp) = {self.natural_frequency:.4g} rad/s is {tick:.3g} rad a "
                f"tick > {MAX_NATURAL_FREQUENCY_TICK:g} (fewer than "
                f"{2 * math.pi / MAX_NATURAL_FREQUENCY_TICK:.0f} ticks per period)"
            )
        zeta = self.damping_ratio
        if zeta < MIN_DAMPING_RATIO:
            return (
                f"badly damped closed loop: pole radius {r:.6g}, damping ratio {zeta:.3g} "
                f"< {MIN_DAMPING_RATIO:g}"
            )
        tau = self.time_constant
        if tau > MAX_TIME_CONSTANT:
            return (
                f"closed loop too slow: pole radius {r:.6g}, time constant {tau:.3g} s "
                f"> {MAX_TIME_CONSTANT:g} s"
            )
        return None


def _damping(z: complex) -> float:
    if z == 0:  # deadbeat: the error is gone after the tick
        return 1.0
    s = cmath.log(z)  # times 1/dt, which cancels in the ratio
    magnitude = abs(s)
    return 1.0 if magnitude == 0.0 else -s.real / magnitude


def closed_loop_matrix(kp: float, kd: float, ki: float, dt: float) -> np.ndarray:
    """A of the module docstring: (3, 3) with an integral term, (2, 2) without."""
    h2 = 0.5 * dt * dt
    if ki == 0.0:
        return np.array([[1.0 - kp * h2, dt - kd * h2], [-kp * dt, 1.0 - kd * dt]])
    return np.array(
        [
            [1.0 - kp * h2, dt - kd * h2, ki * h2],
            [-kp * dt, 1.0 - kd * dt, ki * dt],
            [-dt, 0.0, 1.0],
        ]
    )


def joint_poles(kp: float, kd: float, ki: float, dt: float) -> JointPoles:
    """Poles of one joint's discrete closed loop for gains Kp [1/s^2], Kd [1/s], Ki [1/s^3]
    at control period dt [s] (all finite; see the module docstring for the model)."""
    eigenvalues = np.linalg.eigvals(closed_loop_matrix(kp, kd, ki, dt))
    return JointPoles(tuple(complex(z) for z in eigenvalues), dt, math.sqrt(max(kp, 0.0)))


def observer_loop_matrix(kp: float, kd: float, dt: float, g: float) -> np.ndarray:
    """(3, 3) matrix of the robust controller's joint loop on a plant that accelerates g times
    what the model predicts (the module docstring's z = (x, v, d))."""
    alpha = dt / (OBSERVER_TIME_CONSTANT + dt)
    hold = np.array([0.5 * g * dt * dt, g * dt, alpha * (g - 1.0)])  # where u_k goes
    u = np.array([-kp, -kd, -1.0])  # u_k = -kp x - kd v - d
    base = np.array([[1.0, dt, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0 - alpha]])
    return base + np.outer(hold, u)


def robust_problem(kp: float, kd: float, dt: float) -> str | None:
    """Why the robust controller's loop with gains Kp [1/s^2], Kd [1/s] at period dt [s] is
    refused: unstable for some mass error within ROBUST_MASS_ERROR (naming the pole radius
    and the error); None if it is stable throughout."""
    stack = np.array([observer_loop_matrix(kp, kd, dt, g) for g in _MASS_ERRORS])  # (13, 3, 3)
    radii = np.abs(np.linalg.eigvals(stack)).max(axis=1)  # (13,)
    worst = int(radii.argmax())
    radius = float(radii[worst])
    if radius < MAX_POLE_RADIUS:
        return None
    scale = 1.0 / float(_MASS_ERRORS[worst])  # the plant's masses over the model's
    return (
        f"the robust controller's loop is unstable when the masses are off by x{scale:.3g}: "
        f"pole radius {radius:.6g} >= {MAX_POLE_RADIUS:g} (it must stay stable from "
        f"x{1 / ROBUST_MASS_ERROR:g} to x{ROBUST_MASS_ERROR:g}; lower kd or raise the rate)"
    )
