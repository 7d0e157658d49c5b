"""Run a pattern through the task and return a `Report`; optionally write it and the figures.

`run_demo` puts a run together: the robot (in process, or the one a bus reaches), the
observers (the recording, the animation), the task (`pickplace.run.task_run`) and the
outputs (`pickplace.run.outputs`). It prints nothing and writes nothing unless its options
ask for it (the `pickplace demo` command asks for both), and never installs a signal
handler: whoever wants it to end early sets its `StopRequest` (`pickplace.stop_request`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING

from pickplace.comm.bus import Bus, Keys
from pickplace.errors import OutputError
from pickplace.model.arm import Arm
from pickplace.model.description import RobotDescription
from pickplace.model.loader import load_description
from pickplace.nodes.system import InProcessSystem
from pickplace.output import prepare_dir
from pickplace.run.options import OutputOptions, RobotOptions, TaskOptions
from pickplace.run.outputs import write_outputs
from pickplace.run.report import Report
from pickplace.run.task_run import run_task
from pickplace.stop_request import StopRequest
from pickplace.task.observer import RunObserver
from pickplace.task.pattern import Pattern

if TYPE_CHECKING:  # the recorder and the animation load only when asked for
    from pickplace.recording.mcap_recording import McapRecording
    from pickplace.recording.outcome import RecordingOutcome
    from pickplace.view.animation import AnimationFrames


BusFactory = Callable[[], Bus]  # opens the bus to a robot elsewhere (a context manager)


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
