"""One task on the direct, bus-free port (`task.direct_port`), with `run_demo`'s report.

What `run_demo` does in process, minus the bus: the robot ticks once while the client would
wait for the server, the bricks are placed, the recording starts, the TaskRunner runs to its
end, and the report is built by the same function from the same recording.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from pickplace.errors import ConfigError
from pickplace.model.controller_kind import ControllerKind
from pickplace.model.description import RobotDescription
from pickplace.model.reference_kind import ReferenceKind
from pickplace.nodes.motion_server import GoalPlanner
from pickplace.nodes.robot import Robot
from pickplace.run.report import Report, build_report
from pickplace.run.state_recorder import Recorder
from pickplace.sim.plant import PlantOptions
from pickplace.task.direct_port import DirectPort
from pickplace.task.pattern import Pattern
from pickplace.task.runner import MotionSettings, TaskRunner


@dataclass(frozen=True)
class RunSpec:
    """One task run: the pattern, the robot, its plant and controller, the task settings."""

    pattern: Pattern
    description: RobotDescription
    plant_options: PlantOptions | None = None
    controller: ControllerKind | None = None  # None: the description's
    reference: ReferenceKind = ReferenceKind.STEP
    max_retries: int = 2


class DirectRun:
    """One task on a direct port; `run()` runs it and returns its report."""

    def __init__(self, spec: RunSpec) -> None:
        if spec.max_retries < 0:
            raise ConfigError(f"retries must be >= 0, got {spec.max_retries}")
        self.spec = spec
        self.wall_start = time.perf_counter()
        self.robot = Robot(
            spec.description, plant_options=spec.plant_options, controller=spec.controller
        )
        self.recorder = Recorder()
        self.port = DirectPort(self.robot, GoalPlanner(spec.description), [self.recorder.add])
        # as on the bus: the client's wait for the server lets the robot tick once, then
        # the bricks are placed and the recording starts
        self.robot.tick()
        refused = self.robot.set_bricks(spec.pattern.start_bricks())
        if refused:
            raise ConfigError(f"the robot refused the bricks: {refused}")
        self.recorder.recording = True
        self.runner = TaskRunner(
            spec.pattern,
            self.port,
            MotionSettings(reference=spec.reference),
            max_retries=spec.max_retries,
        )
        self.t_start = self.port.now()

    def run(self) -> Report:
        """Run the task to its end; its report."""
        while not self.runner.finished:
            self.runner.step()
        self.recorder.recording = False
        spec = self.spec
        return build_report(
            spec.pattern,
            spec.description,
            spec.reference,
            self.runner,
            self.recorder,
            self.robot.world.snapshot(),
            self.port.now() - self.t_start,
            time.perf_counter() - self.wall_start,
        )


def run_direct(spec: RunSpec) -> Report:
    """Run one task on a direct port; its report (as `run_demo` builds it)."""
    return DirectRun(spec).run()
