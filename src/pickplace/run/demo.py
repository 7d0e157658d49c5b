"""Run a pattern through the task and return a `Report`; optionally write it and the figures.

The planner side (statechart, client, recorder) is the same whether the robot runs in this
process or behind a Zenoh bus; the report is built only from what the client received.
`run_demo` prints nothing, writes nothing and installs no signal handler unless its options
ask for it (the `pickplace demo` command asks for all three).
"""

from __future__ import annotations

import dataclasses
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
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
from pickplace.run.termination import HeldSignals, Terminated, terminate_as_interrupt
from pickplace.sim.plant import PlantOptions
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
class DemoOptions:
    """How to run the task; the defaults run the seed arm in process, silently."""

    robot: Arm | RobotDescription | None = None  # None: the seed arm; kept as a description
    reference: ReferenceKind = ReferenceKind.STEP
    max_retries: int = 2  # per phase, before the brick fails
    robot_name: str = DEFAULT_ROBOT_NAME
    speed: float | None = None  # in process: simulate at most this times real time
    out: Path | None = None  # write report.json (and the figures) here; None writes nothing
    figures: bool = True  # with `out`: also the four PNGs
    handle_sigint: bool = False  # Ctrl-C cancels the task (set down, rest) instead of raising
    reconnect: float = RECONNECT  # [s] wall: how long to wait for a robot that vanished
    progress: Callable[[str], None] = field(default=_quiet, compare=False)  # one line an event
    # in process only: the robot's plant and controller (None: ideal plant; the description's)
    plant_options: PlantOptions | None = None
    controller: ControllerKind | None = None
    record: Path | None = (
        None  # write the run into this MCAP file (pickplace.recording.mcap_recording)
    )
    # told about the bricks, every recorded joint state and every transition (e.g. a view)
    observers: Sequence[RunObserver] = field(default=(), compare=False)
    # set from any thread (the live view's Cancel button): the task cancels as on Ctrl-C
    cancel: threading.Event | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if self.robot is not None:  # frozen means frozen: keep the immutable description only
            object.__setattr__(self, "robot", _description(self.robot))
        if not isinstance(self.reference, ReferenceKind):
            kinds = ", ".join(k.value for k in ReferenceKind)
            raise ConfigError(
                f"reference must be a ReferenceKind ({kinds}), got {self.reference!r}"
            )
        if isinstance(self.max_retries, bool) or not isinstance(self.max_retries, int):
            raise ConfigError(f"retries must be an integer, got {self.max_retries!r}")
        if self.max_retries < 0:
            raise ConfigError(f"retries must be >= 0, got {self.max_retries}")
        if self.speed is not None and not self.speed > 0:
            raise ConfigError(f"speed must be > 0, got {self.speed}")
        if not (self.reconnect >= 0 and math.isfinite(self.reconnect)):
            raise ConfigError(f"reconnect must be a finite number >= 0, got {self.reconnect}")


def _description(robot: Arm | RobotDescription) -> RobotDescription:
    return robot.description if isinstance(robot, Arm) else robot


def run_demo(
    pattern: Pattern,
    options: DemoOptions | None = None,
    bus_factory: BusFactory | None = None,
) -> Report:
    """Run `pattern` in process (no `bus_factory`) or against the robot `bus_factory()` reaches.

    Returns the `Report`; writes report.json (and the figures) only when `options.out` is set.
    Raises `ConfigError` when the robot cannot be reached or refuses the bricks, or the
    recording cannot be created. A recording that fails later (a full disk, the final
    rename) does not stop the task: `progress` says so at once, the report at the end
    (`Report.recording`, exit code 1). With `handle_sigint`, Ctrl-C, SIGTERM and SIGHUP
    from the task's end are held, and take effect once report.json is written, between
    two output files.
    """
    options = options or DemoOptions()
    description = _description(options.robot) if options.robot else load_description()
    out = prepare_dir(options.out) if options.out is not None else None
    ending = HeldSignals() if options.handle_sigint else None
    try:
        report = _run(pattern, options, bus_factory, description, out, ending)
    except BaseException:
        if ending is not None:
            ending.restore()  # the error that ends it is the one to report
        raise
    if ending is not None:
        ending.release()
    return report


def _run(
    pattern: Pattern,
    options: DemoOptions,
    bus_factory: BusFactory | None,
    description: RobotDescription,
    out: Path | None,
    ending: HeldSignals | None,
) -> Report:
    """`run_demo` inside; `ending` holds the signals from the task's end to its outputs."""
    recording: McapRecording | None = None
    with ExitStack() as stack:
        observers = list(options.observers)
        animation = None
        if out is not None and options.figures:
            from pickplace.view.animation import AnimationFrames

            animation = AnimationFrames(Arm(description))
            observers.append(animation)
        if options.record is not None:
            from pickplace.recording.mcap_recording import DemoRecorder, McapRecording

            def on_failure(outcome: RecordingOutcome) -> None:
                options.progress(f"  {outcome.line()}; the task goes on unrecorded")

            # closed by the stack on every way out, last: the file is complete whatever
            # happens to the run
            recording = McapRecording(options.record, description, on_failure)
            observers.append(DemoRecorder(stack.enter_context(recording)))
        bus: Bus
        if bus_factory is None:
            system = stack.enter_context(
                InProcessSystem(
                    description,
                    options.robot_name,
                    plant_options=options.plant_options,
                    speed=options.speed,
                    controller=options.controller,
                )
            )
            bus, keys = system.bus, system.keys
        else:
            bus, keys = stack.enter_context(bus_factory()), Keys(options.robot_name)
        report = run_task(bus, keys, pattern, description, options, observers, ending)
    if recording is not None:  # closed now: its outcome is final
        report = dataclasses.replace(report, recording=recording.outcome())
    if out is None:
        return report
    try:
        # report.json first; a signal held since the task ended, or one that comes while
        # the figures are drawn, stops them before the next file (none is left half-made)
        write_outputs(report, out, options.figures, animation, ending)
    except OutputError as exc:
        if report.recording is not None and report.recording.failed:  # both, in one line
            raise OutputError(f"{exc}; {report.recording.line()}") from None
        raise
    return report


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


@contextmanager
def _sigint_cancels(runner: TaskRunner, say: Callable[[str], None]) -> Iterator[None]:
    """While inside, Ctrl-C asks the runner to cancel (a second Ctrl-C raises as usual);
    SIGTERM and SIGHUP (a `kill`, a closed terminal) stop at once, as a second Ctrl-C does,
    so the report and the recording are still written."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set from the main thread
        return

    def on_interrupt(signum: int, frame: object) -> None:
        # a flag, not an exception: Ctrl-C must not cut a robot tick or a reply in half
        say(
            "  interrupted: canceling, setting any held brick down, resting "
            "(Ctrl-C again to quit at once)"
        )
        signal.signal(signal.SIGINT, signal.default_int_handler)
        runner.request_cancel()

    previous = signal.signal(signal.SIGINT, on_interrupt)
    try:
        with terminate_as_interrupt():  # handled where the task loop stops at once
            yield
    finally:
        signal.signal(signal.SIGINT, previous)


def run_task(
    bus: Bus,
    keys: Keys,
    pattern: Pattern,
    description: RobotDescription,
    options: DemoOptions,
    observers: Sequence[RunObserver] = (),
    ending: HeldSignals | None = None,
) -> Report:
    """Run `pattern` against the robot on `bus` and build the report (nothing is written).

    `observers` (besides `options.observers`) see the bricks, every joint state of the log
    and every transition; `ending`, if given, holds the signals once the task loop ends.
    """
    recorder = Recorder()
    wall_start = time.perf_counter()
    say = options.progress
    with MotionClient(bus, keys, credential=ClientCredential.new("demo")) as client:
        if not client.wait_for_server(SERVER_WAIT):
            raise ConfigError(unreached_message(keys.robot, SERVER_WAIT, bus))
        interruptions: list[str] = []

        def on_port_event(line: str) -> None:
            interruptions.append(line)
            say(f"  {line}")

        port = ClientPort(client, options.reconnect, on_port_event)
        setup = WorldRequest(pattern.start_bricks(), client.client_id, client.credential.secret)
        # one planner at a time (RobotInUseError names the holder); a robot lost meanwhile
        # is waited for, and if it stays away the task ends before it began
        try:
            lost = port.take_robot(lambda: _ask_world(bus, keys, setup))
            interrupted = ""
        except KeyboardInterrupt as exc:  # Ctrl-C, SIGTERM or SIGHUP while taking it
            lost = ""
            interrupted = f"{exc} received" if isinstance(exc, Terminated) else "interrupted"
            say(f"  {interrupted} while taking the robot: stopping")
        goals = [task.brick_at(task.goal, pattern.brick_size) for task in pattern.bricks]
        t_now = client.last_state.t if client.last_state is not None else 0.0
        for observer in observers:
            observer.start(t_now, pattern.start_bricks(), goals)

        def on_state(state: JointState) -> None:
            if recorder.keep(state):  # observers see exactly the states of the log
                for observer in observers:
                    observer.joint_state(state)

        client.add_state_listener(on_state)
        recorder.recording = True
        count = len(pattern.bricks)
        order = {b.name: i + 1 for i, b in enumerate(pattern.bricks)}

        # the world as of the last placement: what the report measures if the robot is lost
        last_world: list[WorldState] = []

        def progress(transition: Transition, runner: TaskRunner) -> None:
            if transition.source is TaskState.PLACE and transition.target is TaskState.SELECT:
                try:
                    last_world[:] = [_world(bus, keys, WorldRequest())]
                except ConfigError as exc:
                    say(f"  no world from the robot after the placement: {exc}")
            brick = runner.current
            where = ""
            if brick is not None and transition.target not in (TaskState.REST, TaskState.FINISHED):
                where = f" brick {order[brick.name]} of {count} ({brick.name})"
            say(
                f"  t = {transition.t:6.2f} s  {transition.source.name:>8} -> "
                f"{transition.target.name:<8}{where}"
            )
            if observers:
                handled = brick.name if where and brick is not None else ""
                statuses = {name: r.status.value for name, r in runner.records.items()}
                for observer in observers:
                    observer.task_state(transition.t, transition.target.value, handled, statuses)

        runner = TaskRunner(
            pattern,
            port,
            MotionSettings(reference=options.reference),
            max_retries=options.max_retries,
            on_transition=progress,
        )
        say(f"pattern {pattern.name!r}: {count} bricks, robot {keys.robot!r}")
        if interrupted:
            runner.stop_now("interrupted")
        elif lost:
            runner.abandon(lost, ErrorCode.SERVER_LOST)

        def on_cancel_request(request: TaskCancelRequest) -> TaskCancelResponse:
            running = not (runner.finished or runner.canceled)
            if running:
                why = f": {request.reason}" if request.reason else ""
                say(f"  cancel requested over the bus{why}; setting down, resting")
                runner.request_cancel()
            return TaskCancelResponse(running, runner.state.value)

        t_start = runner.port.now()
        with ExitStack() as running:
            running.callback(setattr, recorder, "recording", False)
            running.callback(
                bus.serve(keys.task_cancel, TaskCancelRequest, on_cancel_request).close
            )
            if ending is not None:
                # held from the loop's end: the task's handlers put these back when it ends
                ending.hold()
            if options.handle_sigint:
                running.enter_context(_sigint_cancels(runner, say))
            try:
                while not runner.finished:
                    if options.cancel is not None and options.cancel.is_set():
                        runner.request_cancel()  # a flag: handled at this step
                    runner.step()
            except KeyboardInterrupt as exc:
                # the second Ctrl-C, SIGTERM or SIGHUP: stop at once, but still report what
                # was done (the robot aborts our running goal and holds when our client goes)
                what = f"{exc} received" if isinstance(exc, Terminated) else "interrupted again"
                say(f"  {what}: stopping now")
                runner.stop_now("interrupted")
        t_end = runner.port.now()
        # without the robot at the end, the bricks are reported where they were after the
        # last placement (the robot's own world then); None before any placement
        final: WorldState | None = last_world[0] if last_world else None
        if runner.abandoned:
            say(f"  task ended early: {runner.abandoned}")
            if runner.abandoned_code is ErrorCode.IN_USE:  # the robot is another's now
                _note_held_brick(bus, keys, runner)
        else:
            try:
                final = _world(bus, keys, WorldRequest())
            except ConfigError as exc:  # the robot went at the very end
                say(f"  no final world from the robot: {exc}")
        for observer in observers:
            observer.finish(t_end, final.bricks if final is not None else ())
    wall = time.perf_counter() - wall_start
    return build_report(
        pattern,
        description,
        options.reference,
        runner,
        recorder,
        final.bricks if final is not None else None,
        t_end - t_start,
        wall,
        tuple(interruptions),
    )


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
    ending: HeldSignals | None = None,
) -> list[Path]:
    """Write report.json and then the figures (if asked; task.gif with `animation`) into
    `out`; the paths written.

    report.json comes first, and at once: a run that ends while the figures are drawn (a
    signal, a full disk refusing a figure) still leaves its report. With `ending`, a signal
    held is raised after each file, so none is left half-made.
    """

    def stop_if_asked() -> None:
        if ending is not None:
            ending.check()

    written = [write_json(out / "report.json", report.to_json())]
    stop_if_asked()
    if figures:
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
        for file_name, figure in drawn:
            written.append(write_png(out / file_name, figure()))
            stop_if_asked()
        if animation is not None:
            from pickplace.view.animation import write_animation

            arm = Arm(report.description)
            path = out / "task.gif"
            written.append(
                write_animation(animation.frames, animation.goals, arm, path, report.pattern)
            )
    return written
