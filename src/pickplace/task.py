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
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from pickplace.errors import ConfigError
from pickplace.messages import (
    ActionName,
    ErrorCode,
    Goal,
    GoalStatus,
    GripAction,
    GripGoal,
    MoveToGoal,
    RestGoal,
)
from pickplace.pattern import CLEARANCE_MARGIN, BrickTask, Pattern
from pickplace.reference import ReferenceKind
from pickplace.statechart import Event, TaskChart, leaf_state
from pickplace.world import grasp_position

POLL_SLICE = 0.5  # [s] wall time one step may wait for a running motion
MOVE_TIMEOUT = 10.0  # [s] simulated, per motion


class BrickStatus(enum.Enum):
    """How a brick ended (PENDING only while the task runs)."""

    PENDING = "pending"
    PLACED = "placed"
    FAILED = "failed"
    SKIPPED = "skipped"


@dataclass(frozen=True)
class Motion:
    """One action goal of a phase, with a label for logs ("descend to b1")."""

    action: ActionName
    goal: Goal
    label: str


@dataclass(frozen=True)
class Outcome:
    """What became of a motion; `succeeded` only for SUCCEEDED."""

    succeeded: bool
    status: str  # a GoalStatus value, or "rejected"
    code: ErrorCode
    message: str


class MotionPort(Protocol):
    """What the runner needs from the motion server (a client, or a fake in tests)."""

    def start(self, motion: Motion) -> object:
        """Send the goal; returns a token for poll/cancel."""

    def poll(self, token: object, timeout: float) -> Outcome | None:
        """The outcome, or None if still running after `timeout` [s] wall."""

    def cancel(self, token: object) -> Outcome:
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
    source: str
    target: str


@dataclass(frozen=True)
class MotionSettings:
    """Tolerances and reference of the task's motions."""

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
    token: object | None = None


class TaskRunner:
    """Runs one pattern through the statechart; see the module docstring."""

    def __init__(
        self,
        pattern: Pattern,
        port: MotionPort,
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
        self._cancel_requested = False
        self._retries_left = 0
        self._phase: _Phase | None = None
        self._handling_since = 0.0

    # -- public ----------------------------------------------------------------------------

    @property
    def state(self) -> str:
        """Id of the innermost active state: select, pick, place, setdown, rest, finished."""
        return leaf_state(self.chart)

    @property
    def finished(self) -> bool:
        """True once the chart reached its final state."""
        return self.state == "finished"

    def request_cancel(self) -> None:
        """Ask the task to stop: handled at the next step (safe to call from a handler)."""
        self._cancel_requested = True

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
        if state == "select":
            self._select()
        elif state in ("pick", "place", "setdown", "rest"):
            self._advance(state)

    # -- states ----------------------------------------------------------------------------

    def _send(self, event: Event) -> None:
        before = self.state
        self.chart.send(event.value)
        transition = Transition(self.port.now(), before, self.state)
        self.transitions.append(transition)
        if event is Event.NEXT_BRICK:
            self._handling_since = transition.t
        elif before in ("pick", "place", "setdown") and self.state in ("select", "rest"):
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

    def _motions(self, state: str) -> list[Motion]:
        """The motions of `state` from where the gripper is now."""
        if state == "rest":
            goal = RestGoal(timeout=self.settings.timeout, reference=self.settings.reference)
            return [Motion(ActionName.REST, goal, "rest")]
        brick = self.current
        assert brick is not None
        pose = brick.goal if state == "place" else brick.start
        where = "goal of " if state == "place" else ""
        grasp = grasp_position(pose, self.pattern.brick_size)
        above = (float(grasp[0]), float(grasp[1]), self.pattern.travel_height)
        s = self.settings

        def move(point, tolerance, label) -> Motion:
            goal = MoveToGoal(
                tolerance=tolerance,
                timeout=s.timeout,
                reference=s.reference,
                position=tuple(float(v) for v in point),
                yaw=pose[3],
            )
            return Motion(ActionName.MOVE_TO, goal, f"{label} {where}{brick.name}")

        grip = GripAction.CLOSE if state == "pick" else GripAction.OPEN
        full = [
            move(above, s.travel_tolerance, "above"),
            move(grasp, s.fine_tolerance, "descend to"),
            Motion(ActionName.GRIP, GripGoal(grip), f"grip {grip.value} on {brick.name}"),
            move(above, s.travel_tolerance, "lift from" if state == "pick" else "retreat from"),
        ]
        gripped = self.holding if state == "pick" else not self.holding
        return full[3:] if gripped else full

    def _advance(self, state: str) -> None:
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
        if outcome.status == GoalStatus.CANCELED.value and state in ("pick", "place"):
            # someone canceled our goal at the motion server: that is a cancel of the task
            if motion.action is ActionName.GRIP:
                self.holding = True  # the gripper may have acted; see _cancel
            self._cancel_requested = True
            self._cancel()
            return
        if outcome.succeeded:
            if motion.action is ActionName.GRIP:
                self.holding = motion.goal.action is GripAction.CLOSE
            phase.index += 1
            if phase.index == len(phase.motions):
                self._phase_done(state)
            return
        self._phase_failed(state, motion, outcome)

    def _phase_done(self, state: str) -> None:
        if state == "pick":
            self._send(Event.PICKED)
        elif state == "place":
            assert self.current is not None
            self.records[self.current.name].status = BrickStatus.PLACED
            self._send(Event.RELEASED)
        elif state == "setdown":
            self._send(Event.SET_DOWN_THEN_REST if self.canceled else Event.SET_DOWN)
        else:
            self._send(Event.RESTED)

    def _phase_failed(self, state: str, motion: Motion, outcome: Outcome) -> None:
        why = f"{motion.label}: {outcome.status} ({outcome.code.value}) {outcome.message}"
        if self._retries_left > 0:
            self._retries_left -= 1
            if state in ("pick", "place") and self.current is not None:
                self.records[self.current.name].attempts += 1
            self._phase = _Phase(self._motions(state))  # restart the phase
            return
        if state == "rest":
            self.rest_failed = why
            self._send(Event.RESTED)
        elif state == "setdown":
            # the brick could not be put back: stop the task rather than carry it around
            self.canceled = True
            self._skip_rest(f"task stopped: could not set down ({why})")
            self._send(Event.SET_DOWN_THEN_REST)
        else:
            assert self.current is not None
            record = self.records[self.current.name]
            record.status, record.reason = BrickStatus.FAILED, why
            self._send(Event.GIVE_UP_HOLDING if self.holding else Event.GIVE_UP)

    def _skip_rest(self, reason: str) -> None:
        for record in self.records.values():
            if record.status is BrickStatus.PENDING:
                record.status, record.reason = BrickStatus.SKIPPED, reason

    def _cancel(self) -> None:
        self.canceled = True
        state = self.state
        if state not in ("select", "pick", "place"):
            self._skip_rest("task canceled")  # nothing may stay pending in the report
            return  # SETDOWN finishes and then rests; REST just finishes
        phase = self._phase
        if phase is not None and phase.token is not None:
            motion = phase.motions[phase.index]
            outcome = self.port.cancel(phase.token)
            if motion.action is ActionName.GRIP:
                # the gripper may have acted before the cancel reached it (over a network the
                # CANCELED answer can cross the robot's grip): a set-down with an empty hand
                # is harmless, a brick left hanging is not
                released = outcome.succeeded and motion.goal.action is GripAction.OPEN
                self.holding = not released
        if state != "select" and self.current is not None:
            record = self.records[self.current.name]
            if state == "place" and not self.holding:
                record.status = BrickStatus.PLACED  # released at its goal before the cancel
            else:
                record.status, record.reason = BrickStatus.FAILED, "task canceled"
        self._skip_rest("task canceled")
        self._send(Event.CANCEL_HOLDING if self.holding else Event.CANCEL)
