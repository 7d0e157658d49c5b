"""The simulated arm: rigid-body dynamics integrated under a zero-order-held torque.

The plant owns its own `Arm`, so its masses or payload can differ from the controller's model
(the seed's "accurate knowledge of the dynamics" limitation). Friction and a first-order motor
lag are options, all off by default.
"""

from __future__ import annotations

import functools
import math
import numbers
from dataclasses import dataclass, field
from typing import NoReturn

import numpy as np
import pinocchio as pin

from pickplace.errors import ConfigError, SimulationDivergedError
from pickplace.model.arm import Arm
from pickplace.model.description import N_JOINTS, RobotDescription

# Cash and Karp (1990, ACM TOMS 16(3)) 6-stage explicit Runge-Kutta tableau, 5th-order weights.
# Six force evaluations per step, one step per tick: more accurate than two RK4 steps (eight).
RK_C = (0.0, 1 / 5, 3 / 10, 3 / 5, 1.0, 7 / 8)
RK_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (3 / 10, -9 / 10, 6 / 5),
    (-11 / 54, 5 / 2, -70 / 27, 35 / 27),
    (1631 / 55296, 175 / 512, 575 / 13824, 44275 / 110592, 253 / 4096),
)
RK_B = (37 / 378, 0.0, 250 / 621, 125 / 594, 0.0, 512 / 1771)
RK_STABILITY = 3.73  # |h lambda| bound of this method on a real negative eigenvalue
# [rad/s] a joint faster than this has diverged: 10x the highest velocity limit a description
# may state (100 rad/s), ~9500 rpm at the joint. The seed's steps peak below 5 rad/s.
DIVERGED_SPEED = 1000.0
_DIVERGED_SPEED_SQUARED = DIVERGED_SPEED**2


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
    # Runge-Kutta steps per control tick, at least; raised for stiff friction. One 5th-order
    # step per 20 ms tick keeps q within 1e-6 rad of a 0.1 ms integration over 20 s of
    # full-range steps (worst of 20 random runs: 5.5e-8 rad; classic RK4 needs two steps).
    substeps: int = 1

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


def _joint_vector(values: object, what: str) -> np.ndarray:
    """`values` as a (6,) float array of finite numbers, or a ConfigError naming `what`."""
    try:
        array = np.array(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be {N_JOINTS} numbers, got {values!r}") from None
    if array.shape != (N_JOINTS,) or not np.all(np.isfinite(array)):
        raise ConfigError(f"{what} must be {N_JOINTS} finite numbers, got {values!r}")
    return array


class Plant:
    """Integrates forward dynamics over each control tick with the torque held constant.

    A 5th-order explicit Runge-Kutta method (Cash-Karp weights) with `steps_per_tick` fixed
    steps per tick: the torque is constant within a tick (zero-order hold), so the right-hand
    side is smooth there and the method keeps its order. With a motor lag the applied torque
    at each stage is the exact exponential response. Each stage's state is one matrix product
    of the tick's start state and the earlier stages' accelerations (see `_tableau`), so a
    stage costs two numpy calls besides its forward dynamics.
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
        # the state (t, q, qd): each tick replaces the arrays, never writes into them
        self.t = 0.0  # [s]
        self.q = _joint_vector(q0, "start configuration q0 [rad]")  # [rad] (6,)
        self.qd = np.zeros(N_JOINTS) if qd0 is None else _joint_vector(qd0, "qd0 [rad/s]")
        self.set_payload(0.0)
        # [N m] (6,) motor output at the end of the last tick. It starts at the torque that holds
        # the initial state (zero acceleration), not at zero: with a motor lag, a motor starting
        # switched off would let the arm drop under gravity for the first time constants.
        self.tau_applied = pin.rnea(self._model, self._data, self.q, self.qd, np.zeros(N_JOINTS))
        self.tau_applied += self.friction(self.qd)
        self.steps_per_tick = max(self.options.substeps, self._stiff_substeps())
        self._stages = np.zeros((2 + len(RK_C), N_JOINTS))  # P = [q0; qd0; qdd_1..qdd_6]
        self._weights: tuple | None = None  # (n, h, stage rows, C_end), see _tableau
        self._aba = functools.partial(pin.aba, self._model, self._data)  # (q, qd, tau) -> qdd

    def _stiff_substeps(self) -> int:
        """Steps per tick that keep the friction's stiff velocity decay stable."""
        if not self._has_friction:
            return 1
        # d(friction)/d(qd) at qd = 0, divided by the smallest joint inertia on the diagonal
        slope = self._viscous + self._coulomb / self.options.coulomb_smoothing
        inertia = np.diag(self.arm.mass_matrix(self.q))
        rate = float(np.max(slope / inertia))
        return max(1, math.ceil(self.dt * rate / (0.5 * RK_STABILITY)))

    def set_payload(self, known_mass: float) -> None:
        """Carry `known_mass` [kg] at the ee, plus the options' unknown payload."""
        self.arm.set_payload(known_mass + self.options.unknown_payload)

    def friction(self, qd: np.ndarray) -> np.ndarray:
        """[N m] (6,) friction torque opposing the joint velocities."""
        coulomb = self._coulomb * np.tanh(qd / self.options.coulomb_smoothing)
        return self._viscous * qd + coulomb

    def _accel(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        return pin.aba(self._model, self._data, q, qd, tau - self.friction(qd))

    def _tableau(self, n: int) -> tuple[float, list[tuple], np.ndarray]:
        """Step h; for stages 2..6 (j, C_j, rows of P it reads, (2, 6) state, its q and qd
        rows, its qdd row of P); C_end. Views are made once: the step only fills them.

        With P = [q0; qd0; qdd_1; ...; qdd_6] (8, 6), each stage's [q_j; qd_j] is C_j P:
        q_j = q0 + c_j h qd0 + h^2 sum_k (A A)_jk qdd_k and qd_j = qd0 + h sum_k A_jk qdd_k.
        One matrix product per stage instead of chains of vector sums.
        """
        if self._weights is None or self._weights[0] != n:
            h = self.dt / n
            stages = len(RK_C)
            A = np.zeros((stages, stages))
            for j, row in enumerate(RK_A):
                A[j, : len(row)] = row
            AA = A @ A
            P = self._stages
            rows = []
            for j in range(1, stages):  # stage 1 is the start state itself
                C = np.zeros((2, 2 + j))
                C[0, 0], C[0, 1], C[0, 2:] = 1.0, RK_C[j] * h, h * h * AA[j, :j]
                C[1, 1], C[1, 2:] = 1.0, h * A[j, :j]
                state = np.zeros((2, N_JOINTS))
                rows.append((j, C, P[: 2 + j], state, state[0], state[1], P[2 + j]))
            b = np.array(RK_B)
            end = np.zeros((2, 2 + stages))
            end[0, 0], end[0, 1], end[0, 2:] = 1.0, h, h * h * (b @ A)
            end[1, 1], end[1, 2:] = 1.0, h * b
            self._weights = (n, h, rows, end)
        _, h, rows, end = self._weights
        return h, rows, end

    def step(self, tau_command: np.ndarray) -> None:
        """Advance one control tick (dt) with `tau_command` [N m] (6,) held constant."""
        n = self.steps_per_tick
        h, rows, end = self._tableau(n)
        lag = self.options.motor_time_constant
        tau0 = self.tau_applied
        gap = tau0 - tau_command
        # the innermost call of the whole simulation: bound once, with no Python layer
        accel = self._accel if self._has_friction else self._aba

        P = self._stages
        q, qd = self.q, self.qd
        tau = tau_command
        for k in range(n):
            P[0], P[1] = q, qd
            if lag > 0.0:
                tau = tau0 if k == 0 else tau_command + gap * math.exp(-k * h / lag)
            P[2] = accel(q, qd, tau)  # stage 1 is the start state itself
            for j, C, earlier, state, q_j, qd_j, qdd_out in rows:
                np.dot(C, earlier, state)  # state = [q_j; qd_j]
                if lag > 0.0:  # first-order response from tau0 towards the command
                    tau = tau_command + gap * math.exp(-(k + RK_C[j]) * h / lag)
                qdd_out[:] = accel(q_j, qd_j, tau)
            # a fresh array every step: callers may keep the old q and qd (the log does)
            q, qd = end @ P
        # Divergence check, ~1 us a tick: |qd|^2 is NaN (fails the <=) if any speed is
        # non-finite, and q . q is non-finite if any angle is. The state is not taken on.
        if not (qd @ qd <= _DIVERGED_SPEED_SQUARED and math.isfinite(q @ q)):
            self._diverged(q, qd)
        if lag > 0.0:
            self.tau_applied = tau_command + gap * math.exp(-self.dt / lag)
        else:
            self.tau_applied = tau_command
        self.q, self.qd = q, qd
        self.t += self.dt

    def _diverged(self, q: np.ndarray, qd: np.ndarray) -> NoReturn:
        """Raise `SimulationDivergedError` naming the first joint that shows it."""
        t = self.t + self.dt
        bad = ~(np.isfinite(q) & np.isfinite(qd))
        if bad.any():
            joint = int(np.argmax(bad))
            raise SimulationDivergedError(t, joint + 1, "non-finite state")
        joint = int(np.argmax(np.abs(qd)))  # the fastest joint; the bound is on all of them
        raise SimulationDivergedError(
            t,
            joint + 1,
            f"joint speeds {float(np.linalg.norm(qd)):.3g} rad/s together (this joint "
            f"{abs(qd[joint]):.3g}), beyond {DIVERGED_SPEED:g} rad/s",
        )
