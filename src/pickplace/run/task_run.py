"""One task against a robot on a bus, in the steps a reader follows: take the robot, run the
task, fetch the world it ended in, build the report (`run_task`).

The planner side (statechart, client, recorder) is the same whether the robot runs in this
process or behind a Zenoh bus; the report is built only from what the client received.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from contextlib import ExitStack

from pickplace.comm.bus import Bus, BusError, Keys, RequestRefusedError
from pickplace.comm.credential import ClientCredential
from pickplace.comm.messages import (
    ErrorCode,
    JointState,
    MessageError,
    TaskCancelRequest,
    TaskCancelResponse,
    WorldRequest,
    WorldState,
)
from pickplace.errors import ConfigError
from pickplace.model.description import RobotDescription
from pickplace.nodes.motion_client import MotionClient, unreached_message
from pickplace.run.options import TaskOptions
from pickplace.run.report import Report, build_report
from pickplace.run.state_recorder import Recorder
from pickplace.stop_request import Phase, StopRequest
from pickplace.task.client_port import ClientPort
from pickplace.task.observer import RunObserver
from pickplace.task.pattern import Pattern
from pickplace.task.runner import BrickStatus, MotionSettings, TaskRunner, Transition
from pickplace.task.statechart import TaskState

WORLD_TIMEOUT = 5.0  # [s] wall: for the robot to answer a world request
SERVER_WAIT = 5.0  # [s] wall: for the robot to appear


def _ask_world(bus: Bus, keys: Keys, request: WorldRequest) -> WorldState:
    """The robot's world after `request`: ConfigError if it refuses the request,
    BusError (a fault, not bad input) if it does not answer or answers nonsense."""
    try:
        return bus.request(keys.world, request, WorldState, WORLD_TIMEOUT)
    except RequestRefusedError as exc:
        raise ConfigError(f"the robot refused the bricks: {exc}") from None
    except MessageError as exc:  # nonsense from the robot is its fault, as no answer is
        raise BusError(f"bad world reply from the robot: {exc}") from None


def _world(bus: Bus, keys: Keys, request: WorldRequest) -> WorldState:
    """`_ask_world`, with no answer a ConfigError too."""
    try:
        return _ask_world(bus, keys, request)
    except BusError as exc:
        raise ConfigError(f"the robot did not answer the world request: {exc}") from None


def run_task(
    bus: Bus,
    keys: Keys,
    pattern: Pattern,
    description: RobotDescription,
    task: TaskOptions,
    observers: Sequence[RunObserver] = (),
) -> Report:
    """Run `pattern` against the robot on `bus` and build the report (nothing is written).

    Its steps: take the robot, run the task, fetch the world it ended in, build the report.
    `task.observers`, then `observers`, see the bricks, every joint state of the log and
    every transition. From the task loop's end on, `task.stop` is in phase
    SAFE_POINTS_ONLY: nothing may be raised into what follows (the caller puts it back).
    """
    run = _TaskRun(bus, keys, pattern, task, [*task.observers, *observers])
    with MotionClient(bus, keys, credential=ClientCredential.new("demo")) as client:
        runner = run.take_robot(client)
        run.run(runner)
        final = run.final_world(runner)
    return build_report(
        pattern,
        description,
        task.reference,
        runner,
        run.recorder,
        final.bricks if final is not None else None,
        run.t_end - run.t_start,
        time.perf_counter() - run.wall_start,
        tuple(run.interruptions),
    )


class _TaskRun:
    """One task against the robot on a bus, in the steps `run_task` takes."""

    def __init__(
        self,
        bus: Bus,
        keys: Keys,
        pattern: Pattern,
        task: TaskOptions,
        observers: Sequence[RunObserver],
    ) -> None:
        self.bus, self.keys, self.pattern, self.task = bus, keys, pattern, task
        self.stop = task.stop or StopRequest()
        self.observers = observers
        self.say = task.progress
        self.recorder = Recorder()
        self.wall_start = time.perf_counter()
        self.interruptions: list[str] = []  # the port's lines: the robot lost and back
        # the world as of the last placement: what the report measures if the robot is lost
        self.last_world: WorldState | None = None
        self.order = {b.name: i + 1 for i, b in enumerate(pattern.bricks)}
        self.t_start = self.t_end = 0.0

    def take_robot(self, client: MotionClient) -> TaskRunner:
        """Wait for the robot, take it (one planner at a time: RobotInUseError names the
        holder) and place the bricks; start observing; the runner, already ended if the
        robot stayed away or a stop signal came meanwhile."""
        bus, keys, pattern = self.bus, self.keys, self.pattern
        if not client.wait_for_server(SERVER_WAIT):
            raise ConfigError(unreached_message(keys.robot, SERVER_WAIT, bus))
        port = ClientPort(client, self.task.reconnect, self._on_port_event)
        setup = WorldRequest(pattern.start_bricks(), client.client_id, client.credential.secret)
        # a robot lost meanwhile is waited for, and if it stays away the task ends before
        # it began
        interrupted = ""
        try:
            lost = port.take_robot(lambda: _ask_world(bus, keys, setup))
        except KeyboardInterrupt as exc:  # a stop signal while taking it
            self.stop.phase = Phase.SAFE_POINTS_ONLY  # first: the report is to be written
            lost, interrupted = "", str(exc) or "interrupted"
            self.say(f"  {interrupted} while taking the robot: stopping")
        self._start_observing(client)
        runner = TaskRunner(
            pattern,
            port,
            MotionSettings(reference=self.task.reference),
            max_retries=self.task.max_retries,
            on_transition=self._on_transition,
        )
        self.say(f"pattern {pattern.name!r}: {len(pattern.bricks)} bricks, robot {keys.robot!r}")
        if interrupted:
            runner.stop_now("interrupted")
        elif lost:
            runner.abandon(lost, ErrorCode.SERVER_LOST)
        return runner

    def _on_port_event(self, line: str) -> None:
        self.interruptions.append(line)
        self.say(f"  {line}")

    def _start_observing(self, client: MotionClient) -> None:
        """Tell the observers the task starts; from now on they, and the recorder, see
        every joint state."""
        pattern = self.pattern
        goals = [task.brick_at(task.goal, pattern.brick_size) for task in pattern.bricks]
        t_now = client.last_state.t if client.last_state is not None else 0.0
        for observer in self.observers:
            observer.start(t_now, pattern.start_bricks(), goals)

        def on_state(state: JointState) -> None:
            if self.recorder.keep(state):  # observers see exactly the states of the log
                for observer in self.observers:
                    observer.joint_state(state)

        client.add_state_listener(on_state)
        self.recorder.recording = True

    def _on_transition(self, transition: Transition, runner: TaskRunner) -> None:
        """Say each transition, and tell the observers; after a placement, keep the world."""
        if transition.source is TaskState.PLACE and transition.target is TaskState.SELECT:
            try:
                self.last_world = _world(self.bus, self.keys, WorldRequest())
            except ConfigError as exc:
                self.say(f"  no world from the robot after the placement: {exc}")
        brick = runner.current
        where = ""
        if brick is not None and transition.target not in (TaskState.REST, TaskState.FINISHED):
            where = f" brick {self.order[brick.name]} of {len(self.order)} ({brick.name})"
        self.say(
            f"  t = {transition.t:6.2f} s  {transition.source.name:>8} -> "
            f"{transition.target.name:<8}{where}"
        )
        if self.observers:
            handled = brick.name if where and brick is not None else ""
            statuses = {name: r.status.value for name, r in runner.records.items()}
            for observer in self.observers:
                observer.task_state(transition.t, transition.target.value, handled, statuses)

    def run(self, runner: TaskRunner) -> None:
        """Step the runner to its end; a cancel over the bus or through `stop` sets down
        and rests, a stop (or a KeyboardInterrupt: a second signal) ends it at once."""
        stop = self.stop
        self.t_start = runner.port.now()
        with ExitStack() as running:
            running.callback(setattr, self.recorder, "recording", False)
            serving = self.bus.serve(
                self.keys.task_cancel,
                TaskCancelRequest,
                lambda request: self._cancel_request(runner, request),
            )
            running.callback(serving.close)
            canceling = False
            try:
                stop.phase = Phase.CANCELABLE
                while not runner.finished:
                    canceling = self._honour_stop(runner, canceling)
                    runner.step()
                stop.phase = Phase.SAFE_POINTS_ONLY
            except KeyboardInterrupt as exc:
                # plain stores first, so nothing more is raised into the report's making
                stop.phase = Phase.SAFE_POINTS_ONLY
                what = str(exc) or "interrupted"
                self.say(f"  {what}{' again' if canceling else ''}: stopping now")
                # the robot aborts our running goal and holds when our client goes
                runner.stop_now("interrupted")
        self.t_end = runner.port.now()

    def _honour_stop(self, runner: TaskRunner, canceling: bool) -> bool:
        """At a step: a stop asked for ends the task at once; a cancel, once, sets down
        and rests. Whether a cancel is under way."""
        stop = self.stop
        if stop.stop_event.is_set():
            self.say(f"  {stop.why or 'stop requested'}: stopping now")
            runner.stop_now("interrupted")
        elif stop.cancel_event.is_set() and not canceling:
            self.say(
                f"  {stop.why or 'cancel requested'}: canceling, setting any held brick "
                "down, resting"
            )
            runner.request_cancel()
        return canceling or stop.cancel_event.is_set()

    def _cancel_request(self, runner: TaskRunner, request: TaskCancelRequest) -> TaskCancelResponse:
        """`pickplace cancel`'s request over the bus: cancel as a Ctrl-C does."""
        running = not (runner.finished or runner.canceled)
        if running:
            why = f": {request.reason}" if request.reason else ""
            self.say(f"  cancel requested over the bus{why}; setting down, resting")
            runner.request_cancel()
        return TaskCancelResponse(running, runner.state.value)

    def final_world(self, runner: TaskRunner) -> WorldState | None:
        """Where the bricks ended: the robot's world now, or (the robot gone) as of the
        last placement; None before any placement."""
        final = self.last_world
        if runner.abandoned:
            self.say(f"  task ended early: {runner.abandoned}")
            if runner.abandoned_code is ErrorCode.IN_USE:  # the robot is another's now
                _note_held_brick(self.bus, self.keys, runner)
        else:
            try:
                final = _world(self.bus, self.keys, WorldRequest())
            except ConfigError as exc:  # the robot went at the very end
                self.say(f"  no final world from the robot: {exc}")
        t_end = self.t_end
        for observer in self.observers:
            observer.finish(t_end, final.bricks if final is not None else ())
        return final


def _note_held_brick(bus: Bus, keys: Keys, runner: TaskRunner) -> None:
    """The robot is still there (another planner has it): if it still holds one of our
    bricks, say so in that brick's reason, since nobody will set it down for us."""
    try:
        held = _world(bus, keys, WorldRequest()).held
    except ConfigError:
        return
    record = runner.records.get(held)
    if record is not None and record.status is not BrickStatus.PLACED:
        record.reason += "; the robot still holds it"
