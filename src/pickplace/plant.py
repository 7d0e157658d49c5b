"""The simulated arm: rigid-body dynamics integrated under a zero-order-held torque.

The plant owns its own `Arm`, so its masses or payload can differ from the controller's model
(the seed's "accurate knowledge of the dynamics" limitation). Friction and a first-order motor
lag are options, all off by default.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from pickplace.arm import Arm
from pickplace.description import N_JOINTS, RobotDescription
from pickplace.errors import ConfigError

RK4_STABILITY = 2.78  # |h lambda| bound of classic RK4 on a real negative eigenvalue


def _zeros() -> tuple[float, ...]:
    return (0.0,) * N_JOINTS


@dataclass(frozen=True)
class PlantOptions:
    """What makes the plant differ from the ideal rigid arm; the defaults are the seed's."""

    viscous_friction: tuple[float, ...] = field(default_factory=_zeros)  # [N m s/rad] (6,)
    coulomb_friction: tuple[float, ...] = field(default_factory=_zeros)  # [N m] (6,)
    coulomb_smoothing: float = 0.01  # [rad/s] Coulomb force is Fc tanh(qd / this)
    motor_time_constant: float = 0.0  # [s] first-order torque lag; 0 = ideal motor
    mass_scale: float = 1.0  # plant link masses and inertias = description's x this
    unknown_payload: float = 0.0  # [kg] extra ee mass the controller does not know about
    # RK4 steps per control tick, at least; raised for stiff friction. 2 (10 ms) keeps q within
    # 1e-6 rad of a 0.1 ms integration over 20 s of full-range steps; 1 step drifts ~1e-5.
    substeps: int = 2

    def __post_init__(self) -> None:
        for name in ("viscous_friction", "coulomb_friction"):
            values = getattr(self, name)
            if len(values) != N_JOINTS or not all(math.isfinite(v) and v >= 0 for v in values):
                raise ConfigError(f"{name} must be {N_JOINTS} finite values >= 0, got {values}")
        checks = {
            "coulomb_smoothing": self.coulomb_smoothing > 0,
            "motor_time_constant": self.motor_time_constant >= 0,
            "mass_scale": self.mass_scale > 0,
            "unknown_payload": self.unknown_payload >= 0,
        }
        for name, ok in checks.items():
            value = getattr(self, name)
            if not (math.isfinite(value) and ok):
                raise ConfigError(f"plant option {name} is out of range: {value}")
        substeps = self.substeps
        if isinstance(substeps, bool) or not isinstance(substeps, numbers.Integral) or substeps < 1:
            raise ConfigError(f"plant option substeps must be an integer >= 1, got {substeps}")


@dataclass(frozen=True)
class PlantState:
    """Snapshot of the plant: time and joint state (arrays are copies)."""

    t: float  # [s]
    q: np.ndarray  # [rad] (6,)
    qd: np.ndarray  # [rad/s] (6,)


class Plant:
    """Integrates forward dynamics over each control tick with the torque held constant.

    Classic RK4 with `steps_per_tick` fixed steps per tick: the torque is constant within a
    tick (zero-order hold), so the right-hand side is smooth there and RK4 keeps its order.
    With a motor lag the applied torque inside the tick is the exact exponential response.
    """

    def __init__(
        self,
        description: RobotDescription,
        q0: np.ndarray,
        qd0: np.ndarray | None = None,
        options: PlantOptions | None = None,
    ) -> None:
        self.options = options or PlantOptions()
        self.arm = Arm(description.scaled(self.options.mass_scale))
        self.dt = description.dt
        self._model, self._data = self.arm.model, self.arm.data
        self._viscous = np.array(self.options.viscous_friction)
        self._coulomb = np.array(self.options.coulomb_friction)
        self._has_friction = bool(np.any(self._viscous) or np.any(self._coulomb))
        self.t = 0.0
        self.q = np.array(q0, dtype=np.float64)
        self.qd = np.zeros(N_JOINTS) if qd0 is None else np.array(qd0, dtype=np.float64)
        self.set_payload(0.0)
        # [N m] (6,) motor output at the end of the last tick. It starts at the torque that holds
        # the initial state (zero acceleration), not at zero: with a motor lag, a motor starting
        # switched off would let the arm drop under gravity for the first time constants.
        self.tau_applied = pin.rnea(self._model, self._data, self.q, self.qd, np.zeros(N_JOINTS))
        self.tau_applied += self.friction(self.qd)
        self.steps_per_tick = max(self.options.substeps, self._stiff_substeps())

    def _stiff_substeps(self) -> int:
        """RK4 steps per tick that keep the friction's stiff velocity decay stable."""
        if not self._has_friction:
            return 1
        # d(friction)/d(qd) at qd = 0, divided by the smallest joint inertia on the diagonal
        slope = self._viscous + self._coulomb / self.options.coulomb_smoothing
        inertia = np.diag(self.arm.mass_matrix(self.q))
        rate = float(np.max(slope / inertia))
        return max(1, math.ceil(self.dt * rate / (0.5 * RK4_STABILITY)))

    def set_payload(self, known_mass: float) -> None:
        """Carry `known_mass` [kg] at the ee, plus the options' unknown payload."""
        self.arm.set_payload(known_mass + self.options.unknown_payload)

    def state(self) -> PlantState:
        """The current (t, q, qd), copied."""
        return PlantState(self.t, self.q.copy(), self.qd.copy())

    def friction(self, qd: np.ndarray) -> np.ndarray:
        """[N m] (6,) friction torque opposing the joint velocities."""
        coulomb = self._coulomb * np.tanh(qd / self.options.coulomb_smoothing)
        return self._viscous * qd + coulomb

    def _accel(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        if self._has_friction:
            tau = tau - self.friction(qd)
        return pin.aba(self._model, self._data, q, qd, tau)

    def step(self, tau_command: np.ndarray) -> None:
        """Advance one control tick (dt) with `tau_command` [N m] (6,) held constant."""
        n = self.steps_per_tick
        h = self.dt / n
        half = 0.5 * h
        lag = self.options.motor_time_constant
        tau0 = self.tau_applied
        q, v = self.q, self.qd
        for k in range(n):
            if lag > 0.0:
                # exact first-order response from tau0 towards the command, at the RK4 nodes
                t0 = k * h
                gap = tau0 - tau_command
                tau_a = tau_command + gap * math.exp(-t0 / lag)
                tau_b = tau_command + gap * math.exp(-(t0 + half) / lag)
                tau_c = tau_command + gap * math.exp(-(t0 + h) / lag)
            else:
                tau_a = tau_b = tau_c = tau_command
            # classic RK4 on (q, v); in-place updates keep the per-step numpy calls few
            a1 = self._accel(q, v, tau_a)
            v2 = a1 * half
            v2 += v
            q2 = v * half
            q2 += q
            a2 = self._accel(q2, v2, tau_b)
            v3 = a2 * half
            v3 += v
            q3 = v2 * half
            q3 += q
            a3 = self._accel(q3, v3, tau_b)
            v4 = a3 * h
            v4 += v
            q4 = v3 * h
            q4 += q
            a4 = self._accel(q4, v4, tau_c)
            v2 += v3  # q_next = q + h/6 (v + 2 v2 + 2 v3 + v4)
            v2 *= 2.0
            v2 += v
            v2 += v4
            v2 *= h / 6.0
            v2 += q
            a2 += a3  # v_next = v + h/6 (a1 + 2 a2 + 2 a3 + a4)
            a2 *= 2.0
            a2 += a1
            a2 += a4
            a2 *= h / 6.0
            a2 += v
            q, v = v2, a2
        if lag > 0.0:
            self.tau_applied = tau_command + (tau0 - tau_command) * math.exp(-self.dt / lag)
        else:
            self.tau_applied = tau_command
        self.q, self.qd = q, v
        self.t += self.dt
