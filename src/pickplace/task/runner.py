"""The pick-and-place task: the statechart driven by action outcomes, with real failure handling.

`TaskRunner.step()` never blocks for long: it starts the next motion or polls the running
one (for at most `poll_slice` seconds), and turns each outcome into a statechart event.

- SELECT takes the next pending brick in pattern order; a brick whose goal depends on a
  failed or skipped brick is skipped with the reason. None left: REST.
- PICKANDPLACE: PICK is above the brick, descend, grip close, lift; PLACE is above the goal,
  descend, grip open, retreat. Any rejected, aborted or lost motion restarts the current
  phase (from where the gripper state allows) up to `max_retries` times (each phase, REST
  and SETDOWN included, has its own count), then the brick is marked failed and the task
  goes on.
- A held brick is never left hanging: when its brick fails or the task is canceled, SETDOWN
  puts it back at its start pose. That spot is free by construction: the pattern check
  refuses any goal that overlaps a brick that has not moved yet.
- Cancel (Ctrl-C, `request_cancel()`, a task-cancel request over the bus, or a motion goal
  of ours canceled at the motion server) cancels the running motion, sets a held brick
  down, marks what is left as skipped and goes to REST.
- A ROBOT_GONE outcome (the port waited for a vanished robot in vain, or it came back as a
  new instance) ends the task at once: nothing can move any more, so the brick in hand
  fails and every pending one is skipped with the outcome's reason (`abandoned`).
  `stop_now()` does the same on request (a second Ctrl-C).
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, TypeVar

from pickplace.comm.messages import (
    ActionName,
    ErrorCode,
    GoalStatus,
    GripAction,
    GripGoal,
    MoveToGoal,
    RestGoal,
)
from pickplace.errors import ConfigError
from pickplace.model.reference_kind import ReferenceKind
from pickplace.sim.world import grasp_position
from pickplace.task.pattern import CLEARANCE_MARGIN, BrickTask, Pattern
from pickplace.task.statechart import Event, TaskChart, TaskState, leaf_state

_BRICK_PHASES = (TaskState.PICK, TaskState.PLACE)  # the two states inside PICKANDPLACE
_HANDLING = (*_BRICK_PHASES, TaskState.SETDOWN)  # a brick is being handled
_MOVING = (*_HANDLING, TaskState.REST)  # states whose work is a sequence of motions
POLL_SLICE = 0.5  # [s] wall time one step may wait for a running motion
MOVE_TIMEOUT = 10.0  # [s] simulated, per motion


class BrickStatus(enum.Enum):
    """How a brick ended (PENDING only while the task runs)."""

    PENDING = "pending"
    PLACED = "placed"
    FAILED = "failed"
    SKIPPED = "skipped"


@dataclass(frozen=True)
class MoveMotion:
    """Move the end effector (MoveTo action), with a label for logs ("descend to b1")."""

    goal: MoveToGoal
    label: str
    action: ClassVar[ActionName] = ActionName.MOVE_TO


@dataclass(frozen=True)
class GripMotion:
    """Close or open the gripper (Grip action)."""

    goal: GripGoal
    label: str
    action: ClassVar[ActionName] = ActionName.GRIP


@dataclass(frozen=True)
class RestMotion:
    """Return to the rest pose (Rest action)."""

    goal: RestGoal
    label: str
    action: ClassVar[ActionName] = ActionName.REST


Motion = MoveMotion | GripMotion | RestMotion  # one action goal of a phase


class OutcomeStatus(enum.Enum):
    """How a motion ended: a goal's terminal status, or REJECTED when it never ran."""

    SUCCEEDED = "succeeded"
    ABORTED = "aborted"
    CANCELED = "canceled"
    LOST = "lost"
    REJECTED = "rejected"
    ROBOT_GONE = "robot_gone"  # the robot vanished, or came back as a new instance: task over

    @classmethod
    def of(cls, status: GoalStatus) -> OutcomeStatus:
        """The outcome status of a goal's terminal status."""
        return cls(status.value)


@dataclass(frozen=True)
class Outcome:
    """What became of a motion."""

    status: OutcomeStatus
    code: ErrorCode
    message: str

    @property
    def succeeded(self) -> bool:
        """True only for SUCCEEDED."""
        return self.status is OutcomeStatus.SUCCEEDED


Token = TypeVar("Token")  # what a port hands out for a started motion


class MotionPort(Protocol[Token]):
    """What the runner needs from the motion server (a client, or a fake in tests)."""

    def start(self, motion: Motion) -> Token:
        """Send the goal; returns a token for poll/cancel."""

    def poll(self, token: Token, timeout: float) -> Outcome | None:
        """The outcome, or None if still running after `timeout` [s] wall."""

    def cancel(self, token: Token) -> Outcome:
        """Cancel and return the final outcome."""

    def now(self) -> float:
        """[s] simulated time of the robot."""


@dataclass
class BrickRecord:
    """Progress and outcome of one brick, for the report."""

    name: str
    status: BrickStatus = BrickStatus.PENDING
    attempts: int = 0  # 1 when selected, plus one per retry of its PICK or PLACE
    reason: str = ""


@dataclass(frozen=True)
class Transition:
    """One state change of the chart, at simulated time t."""

    t: float  # [s]
    source: TaskState
    target: TaskState


@dataclass(frozen=True)
class MotionSettings:
    """Tolerances and reference of the task's motions (docs/robot-description.md, "Tolerances")."""

    # [m] for the via points above bricks: they need no precision, and every cm saved there
    # shortens the task; kept below the pattern's clearance margin (3 cm) so that leaving a
    # via point early never brings a held brick down onto another one
    travel_tolerance: float = 0.02
    # [m] for the descents that grasp and place: a grasp must come within the reach
    # threshold (1 cm) of the brick's top face, and the placement error follows this one
    fine_tolerance: float = 0.004
    reference: ReferenceKind = ReferenceKind.STEP
    timeout: float = MOVE_TIMEOUT  # [s] simulated, per motion

    def __post_init__(self) -> None:
        if not 0 < self.travel_tolerance < CLEARANCE_MARGIN:
            raise ConfigError(
                f"travel tolerance must lie in (0, {CLEARANCE_MARGIN}) m, "
                f"got {self.travel_tolerance}"
            )
        if not (self.fine_tolerance > 0 and self.timeout > 0):
            raise ConfigError("fine tolerance and timeout must be > 0")


@dataclass
class _Phase:
    """The motions of the current state and which one runs."""

    motions: list[Motion]
    index: int = 0
    token: Any = None  # the port's token of the running motion


class TaskRunner:
    """Runs one pattern through the statechart; see the module docstring."""

    def __init__(
        self,
        pattern: Pattern,
        port: MotionPort[Any],
        settings: MotionSettings,
        max_retries: int = 2,
        poll_slice: float = POLL_SLICE,
        on_transition: Callable[[Transition, TaskRunner], None] | None = None,
    ) -> None:
        if max_retries < 0:
            raise ValueError("max_retries must be >= 0")
        self.pattern = pattern
        self.port = port
        self.settings = settings
        self.max_retries = max_retries
        self.poll_slice = poll_slice
        self.on_transition = on_transition
        self.chart = TaskChart()
        self.records = {b.name: BrickRecord(b.name) for b in pattern.bricks}
        self.transitions: list[Transition] = []
        self.handling: list[tuple[float, float, str]] = []  # (t0, t1, brick) being handled
        self.current: BrickTask | None = None
        self.holding = False
        self.canceled = False
        self.rest_failed = ""
        self.abandoned = ""  # why the task ended early without the robot ("robot lost", ...)
        # and its code: IN_USE when another planner has, or had, the robot (SERVER_LOST: gone)
        self.abandoned_code: ErrorCode | None = None
        self._cancel_requested = False
        self._retries_left = 0
        self._phase: _Phase | None = None
        self._handling_since = 0.0

    # -- public ----------------------------------------------------------------------------

    @property
    def state(self) -> TaskState:
        """The innermost active state: SELECT, PICK, PLACE, SETDOWN, REST or FINISHED."""
        return leaf_state(self.chart)

    @property
    def finished(self) -> bool:
        """True once the chart reached its final state, or the robot is gone."""
        return bool(self.abandoned) or self.state is TaskState.FINISHED

    def request_cancel(self) -> None:
        """Ask the task to stop: handled at the next step (safe to call from a handler)."""
        self._cancel_requested = True

    def abandon(self, reason: str, code: ErrorCode) -> None:
        """End the task without the robot (lost before the task began, say): every brick
        not placed ends failed or skipped with `reason`; `code` says why (IN_USE: another
        planner has the robot; SERVER_LOST: it is gone)."""
        self.abandoned_code = code
        self._abandon(self.state, reason)

    def stop_now(self, reason: str) -> None:
        """End the task at once, moving nothing more (a second Ctrl-C): canceled, with the
        brick in hand failed and every pending one skipped with `reason`."""
        self.canceled = True
        self._abandon(self.state, reason)

    def run(self) -> None:
        """Step until finished."""
        while not self.finished:
            self.step()

    def step(self) -> None:
        """One decision: start or poll a motion, or send the next event."""
        if self._cancel_requested and not self.canceled:
            self._cancel()
            return
        state = self.state
        if state is TaskState.SELECT:
            self._select()
        elif state in _MOVING:
            self._advance(state)

    # -- states ----------------------------------------------------------------------------

    def _send(self, event: Event) -> None:
        before = self.state
        self.chart.send(event.value)
        transition = Transition(self.port.now(), before, self.state)
        self.transitions.append(transition)
        if event is Event.NEXT_BRICK:
            self._handling_since = transition.t
        elif before in _HANDLING and self.state in (TaskState.SELECT, TaskState.REST):
            assert self.current is not None
            self.handling.append((self._handling_since, transition.t, self.current.name))
        self._phase = None
        self._retries_left = self.max_retries  # each phase gets its own retries
        if self.on_transition is not None:
            self.on_transition(transition, self)

    def _select(self) -> None:
        for brick in self.pattern.bricks:
            record = self.records[brick.name]
            if record.status is not BrickStatus.PENDING:
                continue
            blocked = [
                d
                for d in brick.depends_on
                if self.records[d].status in (BrickStatus.FAILED, BrickStatus.SKIPPED)
            ]
            if blocked:
                record.status = BrickStatus.SKIPPED
                dep = self.records[blocked[0]]
                record.reason = f"depends on {dep.name}, which was {dep.status.value}"
                continue
            self.current = brick
            record.attempts += 1
            self._send(Event.NEXT_BRICK)
            return
        self.current = None
        self._send(Event.NO_BRICKS)

    def _motions(self, state: TaskState) -> list[Motion]:
        """The motions of `state` from where the gripper is now."""
        if state is TaskState.REST:
            goal = RestGoal(timeout=self.settings.timeout, reference=self.settings.reference)
            return [RestMotion(goal, "rest")]
        brick = self.current
        assert brick is not None
        placing = state is TaskState.PLACE
        pose = brick.goal if placing else brick.start
        where = "goal of " if placing else ""
        grasp = grasp_position(pose, self.pattern.brick_size)
        above = (float(grasp[0]), float(grasp[1]), self.pattern.travel_height)
        grasp_point = tuple(float(v) for v in grasp)
        s = self.settings

        def move(point: Sequence[float], tolerance: float, label: str) -> MoveMotion:
            goal = MoveToGoal(
                tolerance=tolerance,
                timeout=s.timeout,
                reference=s.reference,
                position=tuple(float(v) for v in point),
                yaw=pose[3],
            )
            return MoveMotion(goal, f"{label} {where}{brick.name}")

        picking = state is TaskState.PICK  # PLACE and SETDOWN both put a brick down
        grip = GripAction.CLOSE if picking else GripAction.OPEN
        full: list[Motion] = [
            move(above, s.travel_tolerance, "above"),
            move(grasp_point, s.fine_tolerance, "descend to"),
            GripMotion(GripGoal(grip), f"grip {grip.value} on {brick.name}"),
            move(above, s.travel_tolerance, "lift from" if picking else "retreat from"),
        ]
        gripped = self.holding if picking else not self.holding
        return full[3:] if gripped else full

    def _advance(self, state: TaskState) -> None:
        if self._phase is None:
            self._phase = _Phase(self._motions(state))
        phase = self._phase
        motion = phase.motions[phase.index]
        if phase.token is None:
            phase.token = self.port.start(motion)
        outcome = self.port.poll(phase.token, self.poll_slice)
        if outcome is None:
            return
        phase.token = None
        if outcome.status is OutcomeStatus.ROBOT_GONE:
            self.abandoned_code = outcome.code
            self._abandon(state, outcome.message)
            return
        if outcome.status is OutcomeStatus.CANCELED and state in _BRICK_PHASES:
            # someone canceled our goal at the motion server: that is a cancel of the task
            if isinstance(motion, GripMotion):
                self.holding = True  # the gripper may have acted; see _cancel
            self._cancel_requested = True
            self._cancel()
            return
        if outcome.succeeded:
            if isinstance(motion, GripMotion):
                self.holding = motion.goal.action is GripAction.CLOSE
            phase.index += 1
            if phase.index == len(phase.motions):
                self._phase_done(state)
            return
        self._phase_failed(state, motion, outcome)

    def _phase_done(self, state: TaskState) -> None:
        if state is TaskState.PICK:
            self._send(Event.PICKED)
        elif state is TaskState.PLACE:
            assert self.current is not None
            self.records[self.current.name].status = BrickStatus.PLACED
            self._send(Event.RELEASED)
        elif state is TaskState.SETDOWN:
            self._send(Event.SET_DOWN_THEN_REST if self.canceled else Event.SET_DOWN)
        else:
            self._send(Event.RESTED)

    def _phase_failed(self, state: TaskState, motion: Motion, outcome: Outcome) -> None:
        why = f"{motion.label}: {outcome.status.value} ({outcome.code.value}) {outcome.message}"
        if self._retries_left > 0:
            self._retries_left -= 1
            if state in _BRICK_PHASES and self.current is not None:
                self.records[self.current.name].attempts += 1
            self._phase = _Phase(self._motions(state))  # restart the phase
            return
        if state is TaskState.REST:
            self.rest_failed = why
            self._send(Event.RESTED)
        elif state is TaskState.SETDOWN:
            # the brick could not be put back: stop the task rather than carry it around
            # (the report says why per brick; `canceled` stays for a cancel someone asked for)
            self._skip_rest(f"task stopped: could not set down ({why})")
            self._send(Event.SET_DOWN_THEN_REST)
        else:
            assert self.current is not None
            record = self.records[self.current.name]
            record.status, record.reason = BrickStatus.FAILED, why
            self._send(Event.GIVE_UP_HOLDING if self.holding else Event.GIVE_UP)

    def _abandon(self, state: TaskState, reason: str) -> None:
        """End the task without the robot: no motion can run any more, so the brick in hand
        fails and every pending one is skipped, all with `reason`."""
        self.abandoned = reason
        if state in _HANDLING and self.current is not None:
            record = self.records[self.current.name]
            if record.status is BrickStatus.PENDING:
                record.status, record.reason = BrickStatus.FAILED, reason
        if state is TaskState.REST:
            self.rest_failed = reason
        self._skip_rest(reason)

    def _skip_rest(self, reason: str) -> None:
        for record in self.records.values():
            if record.status is BrickStatus.PENDING:
                record.status, record.reason = BrickStatus.SKIPPED, reason

    def _cancel(self) -> None:
        self.canceled = True
        state = self.state
        if state is not TaskState.SELECT and state not in _BRICK_PHASES:
            self._skip_rest("task canceled")  # nothing may stay pending in the report
            return  # SETDOWN finishes and then rests; REST just finishes
        phase = self._phase
        if phase is not None and phase.token is not None:
            motion = phase.motions[phase.index]
            outcome = self.port.cancel(phase.token)
            if isinstance(motion, GripMotion):
                # the gripper may have acted before the cancel reached it (over a network the
                # CANCELED answer can cross the robot's grip): a set-down with an empty hand
                # is harmless, a brick left hanging is not
                released = outcome.succeeded and motion.goal.action is GripAction.OPEN
                self.holding = not released
        if state is not TaskState.SELECT and self.current is not None:
            record = self.records[self.current.name]
            if state is TaskState.PLACE and not self.holding:
                record.status = BrickStatus.PLACED  # released at its goal before the cancel
            else:
                record.status, record.reason = BrickStatus.FAILED, "task canceled"
        self._skip_rest("task canceled")
        self._send(Event.CANCEL_HOLDING if self.holding else Event.CANCEL)
