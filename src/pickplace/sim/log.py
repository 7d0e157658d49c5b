"""The record of a closed-loop run: one sample per control tick."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SimulationLog:
    """A run sampled at every control tick; N samples, arrays indexed [tick] or [tick, joint]."""

    t: np.ndarray  # [s] (N,)
    q: np.ndarray  # [rad] (N, 6)
    qd: np.ndarray  # [rad/s] (N, 6)
    q_ref: np.ndarray  # [rad] (N, 6) reference position
    tau: np.ndarray  # [N m] (N, 6) commanded torque over the tick that starts at t
    saturated: np.ndarray  # (N, 6) bool: joint clipped during that tick
    ee: np.ndarray  # [m] (N, 3) end-effector position
    target_index: np.ndarray  # (N,) int: which target was active (-1 with a callback)
    targets: np.ndarray  # [rad] (K, 6) targets as given (K = 0 with a callback)
    reached_t: np.ndarray  # [s] (K,) first time the ee was within the threshold; NaN if never

    def __post_init__(self) -> None:
        # frozen means frozen: a log handed out must not be edited through its arrays
        for name in (f.name for f in dataclasses.fields(self)):
            getattr(self, name).setflags(write=False)
