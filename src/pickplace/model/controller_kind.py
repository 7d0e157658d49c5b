"""Which joint controller drives the arm (named by the description, `--controller`)."""

from __future__ import annotations

import enum


class ControllerKind(enum.Enum):
    """The seed's computed torque (the parity default) or the robust one."""

    SEED = "seed"  # computed torque on the nominal model, PID outer loop
    ROBUST = "robust"  # the same plus a disturbance observer (see robust_controller)
