"""The figures of a replayed recording: joints, torques and the scene at its end."""

from __future__ import annotations

from pathlib import Path

from pickplace.model.arm import Arm
from pickplace.output import write_png
from pickplace.recording.replay import Replay
from pickplace.view.figures import joint_figure, scene_figure, torque_figure

# what `write_replay_figures` writes in its folder
REPLAY_FIGURES = ("joints.png", "torques.png", "scene.png")


def write_replay_figures(replay: Replay, arm: Arm, out: Path, title: str) -> list[Path]:
    """joints.png, torques.png and scene.png of the replay in `out`; the paths written."""
    joints, torques, scene = REPLAY_FIGURES
    events = replay.events()
    return [
        write_png(out / joints, joint_figure(replay.log, events, f"Joint angles: {title}")),
        write_png(out / torques, torque_figure(replay.log, events, f"Torques: {title}")),
        write_png(
            out / scene,
            scene_figure(
                arm, replay.log.q[-1], replay.bricks, replay.goals, f"{title}: end of the recording"
            ),
        ),
    ]
