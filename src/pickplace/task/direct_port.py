"""A bus-free MotionPort: the real TaskRunner and the motion server's goal logic on a Robot.

The bus path (`run_demo` in process) and this one run the same code where it matters: the
robot's tick (`Robot`), the goal checks, inverse kinematics, reach tolerance and timeouts
(`GoalPlanner` and its executions), the statechart and its failure handling (`TaskRunner`).
Only the transport is gone: goals, commands and joint states are handed over as the same
message objects, in the same order as on the local bus, so a run gives the same joint
trajectory as `run_demo` with the same parameters.

`poll` ticks the robot itself until the goal ends; every joint state after a tick goes to
the `on_state` listeners (a recorder) and then to the running goal, as on the bus.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field

from pickplace.comm.messages import (
    ErrorCode,
    GoalRequest,
    GoalStatus,
    GripCommand,
    JointCommand,
    JointState,
)
from pickplace.nodes.motion_server import Execution, GoalPlanner, GoalRejectedError, end_commands
from pickplace.nodes.robot import Robot
from pickplace.task.runner import Motion, Outcome, OutcomeStatus

CLIENT_ID = "direct"


@dataclass
class DirectGoal:
    """The token of one goal: its execution while it runs, its outcome once it ended."""

    goal_id: str
    execution: Execution | None = None
    outcome: Outcome | None = None


@dataclass
class DirectPort:
    """The TaskRunner's MotionPort on a `Robot`, with no bus; see the module docstring."""

    robot: Robot
    planner: GoalPlanner
    on_state: list[Callable[[JointState], object]] = field(default_factory=list)
    _active: DirectGoal | None = None
    _ids: itertools.count[int] = field(default_factory=lambda: itertools.count(1))

    def start(self, motion: Motion) -> DirectGoal:
        """Plan the goal as the motion server would and hand its commands to the robot."""
        token = DirectGoal(f"goal-{next(self._ids)}")
        if self._active is not None:
            reason = f"goal {self._active.goal_id} is running"
            token.outcome = Outcome(OutcomeStatus.REJECTED, ErrorCode.BUSY, reason)
            return token
        request = GoalRequest(token.goal_id, CLIENT_ID, motion.goal)
        state = self.robot.state
        try:
            execution = self.planner.plan(motion.action, request, state)
        except GoalRejectedError as rejection:
            token.outcome = Outcome(OutcomeStatus.REJECTED, rejection.code, str(rejection))
            return token
        token.execution = execution
        self._active = token
        self._deliver(execution.start(state))
        return token

    def poll(self, token: DirectGoal, timeout: float) -> Outcome:
        """The outcome, ticking the robot until there is one (the goal's simulated timeout
        bounds it; `timeout`, a wall time for remote robots, does not apply)."""
        while token.outcome is None:
            self.after_tick(self.robot.tick())
        return token.outcome

    def cancel(self, token: DirectGoal) -> Outcome:
        """Cancel the goal (the arm holds) and return its outcome."""
        if token is self._active:
            self._finish(GoalStatus.CANCELED, ErrorCode.CANCELED, "canceled by the client")
        assert token.outcome is not None
        return token.outcome

    def now(self) -> float:
        """[s] the robot's simulated time."""
        return self.robot.state.t

    def after_tick(self, state: JointState) -> None:
        """What the listeners and the motion server do with each new joint state."""
        for listener in self.on_state:
            listener(state)
        active = self._active
        if active is None or active.execution is None:
            return
        if state.fault:  # the simulation diverged: as the server, abort with the reason
            self._finish(GoalStatus.ABORTED, ErrorCode.SIMULATION_DIVERGED, state.fault)
            return
        progress = active.execution.step(state)
        if progress.status is not None:
            self._finish(progress.status, progress.code, progress.message)

    def _finish(self, status: GoalStatus, code: ErrorCode, message: str) -> None:
        active = self._active
        assert active is not None
        self._active = None
        active.outcome = Outcome(OutcomeStatus.of(status), code, message)
        self._deliver(end_commands(status))

    def _deliver(self, commands: list[JointCommand | GripCommand]) -> None:
        for command in commands:
            if isinstance(command, JointCommand):
                self.robot.command(command)
            else:
                self.robot.grip(command)
