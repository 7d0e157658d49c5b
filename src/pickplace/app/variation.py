"""What a sweep can vary, on its own so the CLI can list it without loading the sweep."""

from __future__ import annotations

import enum


class Variation(enum.Enum):
    """A parameter a sweep can vary (`--vary NAME=LO:HI`), with its unit in the comment."""

    MASS_SCALE = "mass_scale"  # plant masses and inertias = model's x this
    UNKNOWN_PAYLOAD = "unknown_payload"  # [kg] at the ee, unknown to the controller
    VISCOUS_FRICTION = "viscous_friction"  # [N m s/rad] on every joint
    COULOMB_FRICTION = "coulomb_friction"  # [N m] on every joint
    MOTOR_LAG = "motor_lag"  # [s] first-order motor time constant
    BRICK_JITTER = "brick_jitter"  # [m] start x and y each moved by up to this
    BRICK_YAW_JITTER = "brick_yaw_jitter"  # [rad] start yaw turned by up to this


# the value when not varied (the seed's ideal plant, the pattern as written)
NOMINAL = {v: (1.0 if v is Variation.MASS_SCALE else 0.0) for v in Variation}
