"""Run a pattern through the task and return a `Report`; optionally write it and the figures.

The planner side (statechart, client, recorder) is the same whether the robot runs in this
process or behind a Zenoh bus; the report is built only from what the client received.
`run_demo` prints nothing and writes nothing unless its options ask for it (the `pickplace
demo` command asks for both), and never installs a signal handler: whoever wants it to end
early sets its `StopRequest` (`pickplace.stop_request`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pickplace.model.loader import load_description
from pickplace.task.observer import RunObserver

if TYPE_CHECKING:  # matplotlib and the animation load only when figures are drawn
    from pickplace.recording.mcap_recording import McapRecording
    from pickplace.recording.outcome import RecordingOutcome
    from pickplace.view.animation import AnimationFrames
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
from pickplace.errors import ConfigError, OutputError
from pickplace.model.arm import Arm
from pickplace.model.brick import Brick
from pickplace.model.controller_kind import ControllerKind
from pickplace.model.description import RobotDescription
from pickplace.model.reference_kind import ReferenceKind
from pickplace.nodes.motion_client import MotionClient, unreached_message
from pickplace.nodes.system import DEFAULT_ROBOT_NAME, InProcessSystem
from pickplace.output import prepare_dir, write_json, write_png
from pickplace.run.report import REPORT_SCHEMA_VERSION, BrickResult, Report
from pickplace.run.state_recorder import Recorder
from pickplace.sim.plant import PlantOptions
from pickplace.stop_request import Phase, StopRequest
from pickplace.task.clearance import clearance_violations, joint_limit_violations
from pickplace.task.client_port import RECONNECT, ClientPort
from pickplace.task.pattern import Pattern
from pickplace.task.runner import BrickStatus, MotionSettings, TaskRunner, Transition
from pickplace.task.statechart import TaskState
from pickplace.version import __version__

WORLD_TIMEOUT = 5.0  # [s] wall: for the robot to answer a world request
SERVER_WAIT = 5.0  # [s] wall: for the robot to appear
FIGURES = ("joints.png", "torques.png", "scene.png", "statechart.png", "task.gif")

BusFactory = Callable[[], Bus]  # opens the bus to a robot elsewhere (a context manager)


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


def run_demo(
    pattern: Pattern,
    *,
    task: TaskOptions | None = None,
    robot: RobotOptions | None = None,
    outputs: OutputOptions | None = None,
    bus_factory: BusFactory | None = None,
) -> Report:
    """Run `pattern` in process (no `bus_factory`) or against the robot `bus_factory()` reaches.

    Returns the `Report`; writes report.json (and the figures) only when `outputs.out` is
    set. Raises `ConfigError` when the robot cannot be reached or refuses the bricks, or the
    recording cannot be created. A recording that fails later (a full disk, the final
    rename) does not stop the task: `progress` says so at once, the report at the end
    (`Report.recording`, exit code 1). `task.stop` cancels the task at its next step; a
    stop asked for once the task has ended takes effect once report.json is written,
    between two output files (`Stopped`). No signal handler is installed.
    """
    task = task or TaskOptions()
    stop = task.stop or StopRequest()
    task = dataclasses.replace(task, stop=stop)
    robot = robot or RobotOptions()
    outputs = outputs or OutputOptions()
    description = robot.description or load_description()
    out = prepare_dir(outputs.out) if outputs.out is not None else None
    phase = stop.phase
    try:
        return _run(pattern, task, robot, outputs, bus_factory, description, out)
    finally:
        stop.phase = phase  # the caller's again (e.g. a view that serves on until Ctrl-C)


def _run(
    pattern: Pattern,
    task: TaskOptions,
    robot: RobotOptions,
    outputs: OutputOptions,
    bus_factory: BusFactory | None,
    description: RobotDescription,
    out: Path | None,
) -> Report:
    """`run_demo` inside: the task with its recording and robot, then the outputs."""
    recording: McapRecording | None = None
    animation: AnimationFrames | None = None
    with ExitStack() as stack:
        observers: list[RunObserver] = []
        if out is not None and outputs.figures:
            from pickplace.view.animation import AnimationFrames

            animation = AnimationFrames(Arm(description))
            observers.append(animation)
        if outputs.record is not None:
            recording = _open_recording(stack, outputs.record, description, task.progress)
            observers.append(_recorder_of(recording))
        bus, keys = _robot_bus(stack, robot, description, bus_factory)
        report = run_task(bus, keys, pattern, description, task, observers)
    if recording is not None:  # closed now: its outcome is final
        report = dataclasses.replace(report, recording=recording.outcome())
    if out is None:
        return report
    try:
        # report.json first; a stop asked for since the task ended stops them before the
        # next file (none is left half-made)
        write_outputs(report, out, outputs.figures, animation, task.stop)
    except OutputError as exc:
        if report.recording is not None and report.recording.failed:  # both, in one line
            raise OutputError(f"{exc}; {report.recording.line()}") from None
        raise
    return report


def _open_recording(
    stack: ExitStack, path: Path, description: RobotDescription, say: Callable[[str], None]
) -> McapRecording:
    """The run's MCAP recording, closed by `stack` on every way out, last: the file is
    complete whatever happens to the run."""
    from pickplace.recording.mcap_recording import McapRecording

    def on_failure(outcome: RecordingOutcome) -> None:
        say(f"  {outcome.line()}; the task goes on unrecorded")

    recording = McapRecording(path, description, on_failure)
    stack.enter_context(recording)
    return recording


def _recorder_of(recording: McapRecording) -> RunObserver:
    """The observer that writes what the planner sees into `recording`."""
    from pickplace.recording.mcap_recording import DemoRecorder

    return DemoRecorder(recording)


def _robot_bus(
    stack: ExitStack,
    robot: RobotOptions,
    description: RobotDescription,
    bus_factory: BusFactory | None,
) -> tuple[Bus, Keys]:
    """The bus to the robot and its keys: a robot started in process, or the one
    `bus_factory()` reaches; closed by `stack`."""
    if bus_factory is not None:
        return stack.enter_context(bus_factory()), Keys(robot.name)
    system = stack.enter_context(
        InProcessSystem(
            description,
            robot.name,
            plant_options=robot.plant_options,
            speed=robot.speed,
            controller=robot.controller,
        )
    )
    return system.bus, system.keys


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


def build_report(
    pattern: Pattern,
    description: RobotDescription,
    reference: ReferenceKind,
    runner: TaskRunner,
    recorder: Recorder,
    final: tuple[Brick, ...] | None,  # where the robot says they ended; None: no world
    task_time: float,
    wall: float,
    interruptions: tuple[str, ...] = (),
) -> Report:
    """The report of a finished task from its runner and recording; `final` is where the
    bricks ended (the bus path and the direct port both build it here)."""
    arm = Arm(description)
    log = recorder.log(arm)
    # without any world from the robot, placed bricks have no measured error
    final_bricks = {b.name: b for b in final} if final is not None else {}
    bricks = []
    for task in pattern.bricks:
        record = runner.records[task.name]
        error = None
        if record.status is BrickStatus.PLACED and task.name in final_bricks:
            where = np.array(final_bricks[task.name].position)
            error = float(np.linalg.norm(where - np.array(task.goal[:3])))
        bricks.append(BrickResult(task.name, record.status, error, record.attempts, record.reason))
    violations = clearance_violations(
        log, recorder.held(), pattern.start_bricks(), runner.handling, arm
    )
    peak = np.abs(log.tau).max(axis=0) if len(log.t) else np.zeros(6)
    return Report(
        schema_version=REPORT_SCHEMA_VERSION,
        pickplace_version=__version__,
        pattern=pattern.name,
        reference=reference,
        task_time_s=float(task_time),
        wall_time_s=float(wall),
        bricks=tuple(bricks),
        peak_torque_nm=tuple(float(v) for v in peak),
        saturated_ticks=int(np.count_nonzero(log.saturated.any(axis=1))),
        joint_limit_violations=joint_limit_violations(log, description),
        clearance_violations=len(violations),
        canceled=runner.canceled,
        rest_error=runner.rest_failed,
        transitions=tuple(runner.transitions),
        interruptions=interruptions,
        reach_threshold_m=description.reach_threshold,
        log=log,
        final_bricks=tuple(final) if final is not None else (),
        goal_bricks=tuple(task.brick_at(task.goal, pattern.brick_size) for task in pattern.bricks),
        violations=tuple(violations),
        description=description,
    )


def write_outputs(
    report: Report,
    out: Path,
    figures: bool = True,
    animation: AnimationFrames | None = None,
    stop: StopRequest | None = None,
) -> list[Path]:
    """Write report.json and then the figures (if asked; task.gif with `animation`) into
    `out`; the paths written.

    report.json comes first, and at once: a run that ends while the figures are drawn (a
    stop asked for, a full disk refusing a figure) still leaves its report. With `stop`,
    its phase is SAFE_POINTS_ONLY meanwhile, and a stop asked for raises `Stopped` after
    the file being written, so none is left half-made.
    """
    stop = stop or StopRequest()
    phase, stop.phase = stop.phase, Phase.SAFE_POINTS_ONLY
    try:
        written = [write_json(out / "report.json", report.to_json())]
        stop.check()
        if figures:
            written += _write_figures(report, out, animation, stop)
    finally:
        stop.phase = phase
    return written


def _write_figures(
    report: Report, out: Path, animation: AnimationFrames | None, stop: StopRequest
) -> list[Path]:
    """The four PNGs, then task.gif (with `animation`); `stop` checked after each."""
    from pickplace.view.figures import joint_figure, scene_figure, torque_figure
    from pickplace.view.statechart_figure import statechart_figure

    log, name = report.log, report.pattern
    events = [
        (tr.t, tr.target.name) for tr in report.transitions if tr.target is not TaskState.SELECT
    ]
    q_end = log.q[-1] if len(log.t) else report.description.rest_q
    scene = scene_figure(
        Arm(report.description),
        q_end,
        report.final_bricks,
        report.goal_bricks,
        f"{name}: end of the task",
    )
    drawn = (
        ("joints.png", lambda: joint_figure(log, events, f"Joint angles: {name}")),
        ("torques.png", lambda: torque_figure(log, events, f"Torques: {name}")),
        ("scene.png", lambda: scene),
        ("statechart.png", statechart_figure),
    )
    written = []
    for file_name, figure in drawn:
        written.append(write_png(out / file_name, figure()))
        stop.check()
    if animation is not None:
        from pickplace.view.animation import write_animation

        arm = Arm(report.description)
        path = out / "task.gif"
        written.append(write_animation(animation.frames, animation.goals, arm, path, name))
        stop.check()
    return written
