"""pickplace: simulate and command a 6-DOF crane-like arm doing pick-and-place."""

from importlib.metadata import PackageNotFoundError, version

from pickplace.arm import Arm
from pickplace.description import RobotDescription, load_description
from pickplace.errors import (
    ConfigError,
    DescriptionError,
    PickPlaceError,
    UnreachableError,
    UnreachableReason,
)

try:
    __version__ = version("pickplace")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0"

__all__ = [
    "Arm",
    "ConfigError",
    "DescriptionError",
    "PickPlaceError",
    "RobotDescription",
    "UnreachableError",
    "UnreachableReason",
    "__version__",
    "load_description",
]
