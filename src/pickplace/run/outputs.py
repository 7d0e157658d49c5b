"""What a run writes in its folder: report.json first, then the figures and task.gif.

A stop asked for once the task has ended takes effect between two files, so none is left
half-made and the report is always there.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from pickplace.model.arm import Arm
from pickplace.output import write_json, write_png
from pickplace.run.report import Report
from pickplace.stop_request import Phase, StopRequest
from pickplace.task.statechart import TaskState

if TYPE_CHECKING:  # the animation (and matplotlib) load only when task.gif is written
    from pickplace.view.animation import AnimationFrames


FIGURES = ("joints.png", "torques.png", "scene.png", "statechart.png", "task.gif")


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
