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


# [low, high] each variation may take, and why: beyond them a run is not a robot any more,
# or (friction) its stiffness multiplies the integration substeps without bound
BOUNDS = {
    Variation.MASS_SCALE: (0.01, 100.0),  # as `pickplace step --mass-scale`
    Variation.UNKNOWN_PAYLOAD: (0.0, 100.0),  # [kg] as the description's payload range
    Variation.VISCOUS_FRICTION: (0.0, 10.0),  # [N m s/rad]
    Variation.COULOMB_FRICTION: (0.0, 1.0),  # [N m] ~1000 substeps a tick at 1 N m already
    Variation.MOTOR_LAG: (0.0, 1.0),  # [s] as `pickplace step --motor-lag`
    Variation.BRICK_JITTER: (0.0, 0.1),  # [m] a start moved by more leaves the workspace
    Variation.BRICK_YAW_JITTER: (0.0, 3.141592653589793),  # [rad] half a turn covers all
}
