"""How a run is set up: what the task, the robot and the outputs each need, checked when
made (`ConfigError`, one line)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pickplace.errors import ConfigError
from pickplace.model.controller_kind import ControllerKind
from pickplace.model.description import RobotDescription
from pickplace.model.reference_kind import ReferenceKind
from pickplace.nodes.system import DEFAULT_ROBOT_NAME
from pickplace.sim.plant import PlantOptions
from pickplace.stop_request import StopRequest
from pickplace.task.client_port import RECONNECT
from pickplace.task.observer import RunObserver


def _quiet(line: str) -> None:
    """The default progress sink: says nothing."""


@dataclass(frozen=True)
class TaskOptions:
    """How the task runs, wherever the robot is; the defaults run it silently."""

    reference: ReferenceKind = ReferenceKind.STEP
    max_retries: int = 2  # per phase, before the brick fails
    reconnect: float = RECONNECT  # [s] wall: how long to wait for a robot that vanished
    progress: Callable[[str], None] = field(default=_quiet, compare=False)  # one line an event
    # told about the bricks, every recorded joint state and every transition (e.g. a view)
    observers: Sequence[RunObserver] = field(default=(), compare=False)
    # set from any thread (a view's Cancel button, the command line's signal handler): read
    # at the task's every step and between two output files; None: nothing asks
    stop: StopRequest | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.reference, ReferenceKind):
            kinds = ", ".join(k.value for k in ReferenceKind)
            raise ConfigError(
                f"reference must be a ReferenceKind ({kinds}), got {self.reference!r}"
            )
        if isinstance(self.max_retries, bool) or not isinstance(self.max_retries, int):
            raise ConfigError(f"retries must be an integer, got {self.max_retries!r}")
        if self.max_retries < 0:
            raise ConfigError(f"retries must be >= 0, got {self.max_retries}")
        if not (self.reconnect >= 0 and math.isfinite(self.reconnect)):
            raise ConfigError(f"reconnect must be a finite number >= 0, got {self.reconnect}")


@dataclass(frozen=True)
class RobotOptions:
    """The robot: its description and name, and (in process only) how it is simulated."""

    # None: the seed arm. A description, not an Arm: an Arm's model data changes as it
    # computes, and a run builds its own
    description: RobotDescription | None = None
    name: str = DEFAULT_ROBOT_NAME
    speed: float | None = None  # in process: simulate at most this times real time
    plant_options: PlantOptions | None = None  # in process: None is the ideal plant
    controller: ControllerKind | None = None  # in process: None is the description's

    def __post_init__(self) -> None:
        if self.description is not None and not isinstance(self.description, RobotDescription):
            raise ConfigError(
                f"the robot must be a RobotDescription (an Arm's is arm.description), "
                f"got {type(self.description).__name__}"
            )
        if self.speed is not None and not self.speed > 0:
            raise ConfigError(f"speed must be > 0, got {self.speed}")


@dataclass(frozen=True)
class OutputOptions:
    """What a run writes; the defaults write nothing."""

    out: Path | None = None  # write report.json (and the figures) here
    figures: bool = True  # with `out`: also the four PNGs and task.gif
    record: Path | None = None  # write the run into this MCAP file (recording.mcap_recording)
