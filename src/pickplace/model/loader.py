"""Robot descriptions and arms from their files, checked whole: fields, then physics.

`pickplace.model.description` parses a description's fields; `pickplace.model.feasibility`
checks that its motors can hold and move the arm. Everything that reads a robot file goes
through here, so no description reaches a controller unchecked.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pickplace.errors import DescriptionError
from pickplace.files import load_toml
from pickplace.model.arm import Arm
from pickplace.model.description import (
    RobotDescription,
    default_description_path,
    parse_description,
)
from pickplace.model.feasibility import check_feasible


def load_description(path: str | Path | None = None) -> RobotDescription:
    """Read and validate a robot description; None reads the shipped seed arm.

    Every problem raises `DescriptionError` with one message naming the file and the field
    (missing or unknown key, wrong length, NaN or inf, non-positive mass, inertia not positive
    definite, lower limit above upper, ...). Only a regular file of at most 1 MiB is read
    (`pickplace.files`); the fields are checked by `parse_description` (ranges, stability of
    the gains), then the physics by `check_feasible` (the motors must hold the arm up against
    gravity, follow a 1 rad step of each joint unclipped, not throw a joint in a step's first
    tick, and the torque held over a tick must not throw a light link).
    """
    path = default_description_path() if path is None else Path(path)
    raw = load_toml(path, "robot description", DescriptionError)
    return description_from(raw, source=str(path))


def description_from(raw: Mapping[str, Any], source: str = "<description>") -> RobotDescription:
    """A description from TOML tables already read, checked as `load_description` does."""
    description = parse_description(raw, source)
    check_feasible(description)
    return description


def load_arm(path: str | Path | None = None) -> Arm:
    """The arm of a description file (checked, see `load_description`); None: the seed's."""
    return Arm(load_description(path))
