"""pickplace: simulate and command a 6-DOF crane-like arm doing pick-and-place.

The working set of the library, by layer (each subpackage imports only those before it):

- `pickplace.model`: the robot description (`load_description`, `load_arm`), `Arm`
  (Pinocchio kinematics and dynamics, IK), the workspace and the URDF export;
- `pickplace.sim`: plant, controller, references, the closed loop (`simulate`), metrics and
  the world of bricks;
- `pickplace.comm`: typed messages, the bus interface, the in-process and Zenoh buses;
- `pickplace.nodes`: the robot node, the motion server, `MotionClient`, `InProcessSystem`;
- `pickplace.task`: patterns, the statechart and the task runner;
- `pickplace.recording`: MCAP recording of a run and reading one back;
- `pickplace.view`: figures, the animation, the statechart picture and the live 3D view;
- `pickplace.run`: `run_demo` (with its `TaskOptions`, `RobotOptions` and `OutputOptions`)
  and its `Report`, and one run on the direct (bus-free) port (`run_direct`); a
  `StopRequest` ends a run early (the library installs no signal handler);
- `pickplace.sweep`: many randomised runs, on local processes or Dask;
- `pickplace.cli`: the `pickplace` command, a thin shell over the rest.

Examples that use it are in the project's `examples/` folder. The names are imported on
first use (PEP 562), so that `python -m pickplace COMMAND` loads only what that command
needs; `from pickplace import X` works as for any package.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from pickplace.version import __version__

if TYPE_CHECKING:  # what type checkers and editors see
    from pickplace.comm.bus import Bus, BusError, Keys, RequestRefusedError
    from pickplace.comm.messages import MessageError
    from pickplace.errors import (
        ConfigError,
        DescriptionError,
        ExitCode,
        PickPlaceError,
        UnreachableError,
        UnreachableReason,
    )
    from pickplace.model.arm import Arm
    from pickplace.model.brick import Brick
    from pickplace.model.controller_kind import ControllerKind
    from pickplace.model.description import RobotDescription
    from pickplace.model.loader import load_arm, load_description
    from pickplace.model.reference_kind import ReferenceKind
    from pickplace.nodes.motion_client import GoalHandle, MotionClient
    from pickplace.nodes.system import InProcessSystem
    from pickplace.run.demo import run_demo
    from pickplace.run.direct_run import RunSpec, run_direct
    from pickplace.run.options import OutputOptions, RobotOptions, TaskOptions
    from pickplace.run.outputs import write_outputs
    from pickplace.run.report import BrickResult, Report
    from pickplace.sim.closed_loop import ClosedLoop, simulate
    from pickplace.sim.log import SimulationLog
    from pickplace.sim.metrics import StepMetrics, step_metrics
    from pickplace.sim.plant import PlantOptions
    from pickplace.stop_request import Stopped, StopRequest
    from pickplace.task.pattern import Pattern, PatternError, load_pattern
    from pickplace.task.runner import BrickStatus, OutcomeStatus
    from pickplace.task.statechart import TaskState

_WHERE = {  # name -> the module that defines it (imported on first use)
    "TaskOptions": "pickplace.run.options",
    "RobotOptions": "pickplace.run.options",
    "OutputOptions": "pickplace.run.options",
    "run_demo": "pickplace.run.demo",
    "write_outputs": "pickplace.run.outputs",
    "RunSpec": "pickplace.run.direct_run",
    "run_direct": "pickplace.run.direct_run",
    "BrickResult": "pickplace.run.report",
    "Report": "pickplace.run.report",
    "Bus": "pickplace.comm.bus",
    "BusError": "pickplace.comm.bus",
    "Keys": "pickplace.comm.bus",
    "RequestRefusedError": "pickplace.comm.bus",
    "MessageError": "pickplace.comm.messages",
    "ConfigError": "pickplace.errors",
    "DescriptionError": "pickplace.errors",
    "ExitCode": "pickplace.errors",
    "PickPlaceError": "pickplace.errors",
    "UnreachableError": "pickplace.errors",
    "UnreachableReason": "pickplace.errors",
    "Arm": "pickplace.model.arm",
    "Brick": "pickplace.model.brick",
    "ControllerKind": "pickplace.model.controller_kind",
    "RobotDescription": "pickplace.model.description",
    "load_arm": "pickplace.model.loader",
    "load_description": "pickplace.model.loader",
    "ReferenceKind": "pickplace.model.reference_kind",
    "GoalHandle": "pickplace.nodes.motion_client",
    "MotionClient": "pickplace.nodes.motion_client",
    "InProcessSystem": "pickplace.nodes.system",
    "ClosedLoop": "pickplace.sim.closed_loop",
    "simulate": "pickplace.sim.closed_loop",
    "SimulationLog": "pickplace.sim.log",
    "StepMetrics": "pickplace.sim.metrics",
    "step_metrics": "pickplace.sim.metrics",
    "PlantOptions": "pickplace.sim.plant",
    "Pattern": "pickplace.task.pattern",
    "PatternError": "pickplace.task.pattern",
    "load_pattern": "pickplace.task.pattern",
    "BrickStatus": "pickplace.task.runner",
    "OutcomeStatus": "pickplace.task.runner",
    "TaskState": "pickplace.task.statechart",
    "StopRequest": "pickplace.stop_request",
    "Stopped": "pickplace.stop_request",
}

__all__ = [
    "Arm",
    "Brick",
    "BrickResult",
    "BrickStatus",
    "Bus",
    "BusError",
    "ClosedLoop",
    "ConfigError",
    "ControllerKind",
    "DescriptionError",
    "ExitCode",
    "GoalHandle",
    "InProcessSystem",
    "Keys",
    "MessageError",
    "MotionClient",
    "OutcomeStatus",
    "OutputOptions",
    "Pattern",
    "PatternError",
    "PickPlaceError",
    "PlantOptions",
    "ReferenceKind",
    "Report",
    "RequestRefusedError",
    "RobotDescription",
    "RobotOptions",
    "RunSpec",
    "SimulationLog",
    "StepMetrics",
    "StopRequest",
    "Stopped",
    "TaskOptions",
    "TaskState",
    "UnreachableError",
    "UnreachableReason",
    "__version__",
    "load_arm",
    "load_description",
    "load_pattern",
    "run_demo",
    "run_direct",
    "simulate",
    "step_metrics",
    "write_outputs",
]


def __getattr__(name: str) -> Any:
    """Import a name of the working set on first use."""
    if name not in _WHERE:
        raise AttributeError(f"module 'pickplace' has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name]), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
