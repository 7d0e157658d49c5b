"""A bus-free MotionPort: the real TaskRunner and the motion server's goal logic on a Robot.

The bus path (`run_demo` in process) and this one run the same code where it matters: the
robot's tick (`Robot`), the goal checks, inverse kinematics, reach tolerance and timeouts
(`GoalPlanner` and its executions), the statechart and its failure handling (`TaskRunner`),
the report (`build_report`). Only the transport is gone: goals, commands and joint states
are handed over as the same message objects, in the same order as on the local bus, so a
run gives the same joint trajectory and report as `run_demo` with the same parameters.

Two ways to drive it: `poll` ticks the robot itself until the goal ends (one run at a time),
or, with `drive=False`, `poll` only reports and an outside loop ticks many robots together
(`tick_parts`: apply the commands, control, step the plant batched, `finish_tick`).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

from pickplace.arm import Arm
from pickplace.controller_kind import ControllerKind
from pickplace.demo import build_report
from pickplace.description import RobotDescription
from pickplace.errors import ConfigError
from pickplace.messages import (
    ErrorCode,
    GoalRequest,
    GoalStatus,
    GripCommand,
    JointCommand,
    JointState,
)
from pickplace.motion_server import Execution, GoalPlanner, GoalRejectedError, end_commands
from pickplace.pattern import Pattern
from pickplace.plant import PlantOptions
from pickplace.recording import Recorder
from pickplace.reference import ReferenceKind
from pickplace.robot import Robot
from pickplace.task import Motion, MotionPort, MotionSettings, Outcome, TaskRunner

CLIENT_ID = "direct"


@dataclass
class DirectGoal:
    """The token of one goal: its execution while it runs, its outcome once it ended."""

    goal_id: str
    execution: Execution | None = None
    outcome: Outcome | None = None


class DirectPort(MotionPort):
    """The TaskRunner's MotionPort on a `Robot`, with no bus; see the module docstring."""

    def __init__(self, robot: Robot, planner: GoalPlanner, *, drive: bool = True) -> None:
        self.robot = robot
        self.planner = planner
        self.drive = drive
        self.recorder = Recorder()  # every state after a tick, while recording
        self.waiting = False  # (drive=False) the last poll needs the robot to tick
        self._active: DirectGoal | None = None
        self._ids = itertools.count(1)

    # -- MotionPort ------------------------------------------------------------------------

    def start(self, motion: Motion) -> DirectGoal:
        """Plan the goal as the motion server would and hand its commands to the robot."""
        token = DirectGoal(f"goal-{next(self._ids)}")
        if self._active is not None:
            reason = f"goal {self._active.goal_id} is running"
            token.outcome = Outcome(False, "rejected", ErrorCode.BUSY, reason)
            return token
        request = GoalRequest(token.goal_id, CLIENT_ID, motion.goal)
        state = self.robot.state
        try:
            token.execution = self.planner.plan(motion.action, request, state)
        except GoalRejectedError as rejection:
            token.outcome = Outcome(False, "rejected", rejection.code, str(rejection))
            return token
        self._active = token
        self._deliver(token.execution.start(state))
        return token

    def poll(self, token: object, timeout: float) -> Outcome | None:
        """The outcome; driving, ticks until there is one (the goal's simulated timeout
        bounds it), else None while it runs. `timeout` (wall) does not apply."""
        assert isinstance(token, DirectGoal)
        if self.drive:
            while token.outcome is None:
                self.after_tick(self.robot.tick())
        self.waiting = token.outcome is None
        return token.outcome

    def cancel(self, token: object) -> Outcome:
        """Cancel the goal (the arm holds) and return its outcome."""
        assert isinstance(token, DirectGoal)
        if token is self._active:
            self._finish(GoalStatus.CANCELED, ErrorCode.CANCELED, "canceled by the client")
        assert token.outcome is not None
        return token.outcome

    def now(self) -> float:
        """[s] the robot's simulated time."""
        return self.robot.state.t

    # -- the robot side --------------------------------------------------------------------

    def after_tick(self, state: JointState) -> None:
        """What the motion server and the recorder do with each new joint state."""
        self.recorder.add(state)
        active = self._active
        if active is not None and active.execution is not None:
            progress = active.execution.step(state)
            if progress.status is not None:
                self._finish(progress.status, progress.code, progress.message)

    def _finish(self, status: GoalStatus, code: ErrorCode, message: str) -> None:
        active = self._active
        assert active is not None
        self._active = None
        active.outcome = Outcome(status is GoalStatus.SUCCEEDED, status.value, code, message)
        self._deliver(end_commands(status))

    def _deliver(self, commands: list[JointCommand | GripCommand]) -> None:
        for command in commands:
            if isinstance(command, JointCommand):
                self.robot.command(command)
            else:
                self.robot.grip(command)


@dataclass(frozen=True)
class RunSpec:
    """One task run: the pattern, the robot, its plant and controller, the task settings."""

    pattern: Pattern
    description: RobotDescription
    plant_options: PlantOptions | None = None
    controller: ControllerKind | None = None
    reference: ReferenceKind = ReferenceKind.STEP
    max_retries: int = 2


class DirectRun:
    """One task on a direct port, stepped by `run()` or, batched, from outside."""

    def __init__(self, spec: RunSpec, *, drive: bool = True) -> None:
        if spec.max_retries < 0:
            raise ConfigError(f"retries must be >= 0, got {spec.max_retries}")
        self.spec = spec
        self.wall_start = time.perf_counter()
        self.robot = Robot(
            spec.description, plant_options=spec.plant_options, controller=spec.controller
        )
        self.port = DirectPort(self.robot, GoalPlanner(spec.description), drive=drive)
        # as on the bus: the client's wait for the server lets the robot tick once, then
        # the bricks are placed and the recording starts
        self.robot.tick()
        refused = self.robot.set_bricks(spec.pattern.start_bricks())
        if refused:
            raise ConfigError(f"the robot refused the bricks: {refused}")
        self.port.recorder.recording = True
        self.runner = TaskRunner(
            spec.pattern,
            self.port,
            MotionSettings(reference=spec.reference),
            max_retries=spec.max_retries,
        )
        self.t_start = self.port.now()

    def advance(self) -> bool:
        """Step the runner until it waits for a tick (drive=False) or the task is over;
        True while the task runs."""
        runner = self.runner
        while not runner.finished:
            runner.step()
            if self.port.waiting:
                return True
        return False

    def run(self) -> dict:
        """Run the task to its end; the report."""
        while not self.runner.finished:
            self.runner.step()
        return self.report()

    def report(self) -> dict:
        """The report of the finished task (`run_demo`'s fields)."""
        self.port.recorder.recording = False
        wall = time.perf_counter() - self.wall_start
        report, _ = build_report(
            self.spec.pattern,
            Arm(self.spec.description),
            self.spec.reference,
            self.runner,
            self.port.recorder,
            self.robot.world.snapshot(),
            self.t_start,
            self.port.now(),
            wall,
        )
        return report


def run_direct(spec: RunSpec) -> dict:
    """Run one task on a direct port; its report (as `run_demo` writes it)."""
    return DirectRun(spec).run()
