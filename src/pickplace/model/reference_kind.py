"""The kinds of joint reference a motion can follow (shared by the simulation and messages)."""

from __future__ import annotations

import enum


class ReferenceKind(enum.Enum):
    """How the reference moves from the current configuration to a new target."""

    STEP = "step"  # q* jumps to the target at once, as in the seed
    SMOOTH = "smooth"  # quintic in time, all joints arriving together
