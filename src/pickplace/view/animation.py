"""out/task.gif: a short animation of the whole task, drawn from what the run recorded.

`AnimationFrames` is a RunObserver that keeps one frame (time, joint angles, the bricks
where they are, the task state) every FRAME_PERIOD of simulated time; `write_animation`
draws them with matplotlib (the arm as the scene figure draws it, the end effector's trail,
the bricks coloured by status, the goals dashed) and writes a GIF with Pillow (which
matplotlib already depends on). Kept cheap, since the demo's wall time is benchmarked:
a few dozen frames of 360 x 300 pixels, the artists made once and only moved per frame.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pickplace.comm.messages import JointState
from pickplace.errors import ConfigError, OutputError
from pickplace.model.arm import Arm
from pickplace.model.brick import Brick
from pickplace.output import temporary_beside
from pickplace.task.brick_tracker import BrickTracker

FRAME_PERIOD = 0.5  # [s] simulated between frames kept
MAX_FRAMES = 30  # drawn at most (longer runs are sampled more sparsely): 25-60 ms each
FPS = 6  # frames per second of the GIF (a 25 s task plays in about 7 s)
SIZE = (3.6, 3.0)  # [in] at DPI: 360 x 300 pixels
DPI = 100
STATUS_COLOURS: Mapping[str, str] = {
    "pending": "tab:orange",
    "held": "tab:blue",
    "placed": "tab:green",
    "failed": "tab:red",
    "skipped": "0.6",
}


@dataclass(frozen=True)
class Frame:
    """The run at one moment."""

    t: float  # [s] simulated
    q: tuple[float, ...]  # [rad] (6,)
    bricks: tuple[Brick, ...]
    statuses: tuple[str, ...]  # of each brick, same order ("held" while in the gripper)
    state: str  # the task's state and brick, e.g. "pick b1"


class AnimationFrames:
    """A RunObserver keeping the frames of the animation (thread-safe)."""

    def __init__(self, arm: Arm) -> None:
        self._arm = Arm(arm.description)  # FK on the bus's thread
        self._lock = threading.Lock()
        self._bricks = BrickTracker(self._arm)
        self._status: dict[str, str] = {}
        self._state = ""
        self._next = 0.0
        self.frames: list[Frame] = []
        self.goals: tuple[Brick, ...] = ()

    def start(self, t: float, bricks: Sequence[Brick], goals: Sequence[Brick]) -> None:
        """The bricks and goals of the task."""
        with self._lock:
            self._bricks = BrickTracker(self._arm, bricks)
            self._status = {b.name: "pending" for b in bricks}
            self.goals = tuple(goals)
            self._next = t

    def _frame(self, t: float, q: Sequence[float]) -> Frame:
        bricks = self._bricks.snapshot()
        held = self._bricks.held
        statuses = tuple("held" if b.name == held else self._status[b.name] for b in bricks)
        return Frame(t, tuple(q), bricks, statuses, self._state)

    def joint_state(self, state: JointState) -> None:
        """Follow the bricks; keep a frame every FRAME_PERIOD."""
        with self._lock:
            self._bricks.update(state)
            if state.t >= self._next:
                self.frames.append(self._frame(state.t, state.q))
                self._next = state.t + FRAME_PERIOD

    def task_state(self, t: float, state: str, brick: str, statuses: Mapping[str, str]) -> None:
        """The state shown in the frames' titles, and the bricks' statuses."""
        with self._lock:
            self._state = f"{state.upper()} {brick}".strip()
            self._status.update(statuses)

    def finish(self, t: float, bricks: Sequence[Brick]) -> None:
        """A last frame with the bricks where the robot says they ended."""
        with self._lock:
            self._bricks.set_final(bricks)
            if self.frames:
                self.frames.append(self._frame(t, self.frames[-1].q))


def write_animation(
    frames: Sequence[Frame], goals: Sequence[Brick], arm: Arm, path: Path, title: str
) -> Path:
    """The frames as an animated GIF at `path` (written beside it, then renamed)."""
    from matplotlib.animation import PillowWriter
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from pickplace.view.figures import arm_points, cube_faces

    if not frames:
        raise ConfigError("no frames to animate: the run recorded no joint state")
    step = max(1, -(-len(frames) // MAX_FRAMES))  # ceil: at most MAX_FRAMES
    shown = list(frames[::step])
    if shown[-1] is not frames[-1]:
        shown.append(frames[-1])
    fig = Figure(figsize=SIZE, dpi=DPI, layout="constrained")
    # drawing order fixed (table, goals, bricks, arm): depth sorting would put the table on top
    ax = fig.add_subplot(projection="3d", computed_zorder=False)
    ax.set_xlim(-0.2, 0.6)  # [m] as the scene figure
    ax.set_ylim(-0.55, 0.55)
    ax.set_zlim(0.0, 0.55)
    ax.set_box_aspect((0.8, 1.1, 0.7), zoom=1.4)
    ax.view_init(elev=22, azim=-55)
    ax.set_axis_off()  # panes, grids and ticks would cost most of each frame's drawing
    table = np.array([[-0.2, -0.55, 0], [0.6, -0.55, 0], [0.6, 0.55, 0], [-0.2, 0.55, 0]])
    ax.add_collection3d(Poly3DCollection([table], facecolor="0.92", edgecolor="0.7", zorder=0))
    for goal in goals:
        for face in cube_faces(goal):
            loop = np.vstack([face, face[:1]])
            ax.plot(*loop.T, color="tab:green", linewidth=0.5, linestyle="--", zorder=1)
    (arm_line,) = ax.plot([], [], [], color="0.25", linewidth=3, solid_capstyle="round", zorder=3)
    (trail,) = ax.plot([], [], [], color="tab:red", linewidth=0.8, alpha=0.7, zorder=4)
    cubes = []
    for brick in shown[0].bricks:
        cube = Poly3DCollection(
            cube_faces(brick), edgecolor="0.3", linewidth=0.4, alpha=0.9, zorder=2
        )
        ax.add_collection3d(cube)
        cubes.append(cube)
    heading = ax.set_title("", fontsize=7)
    ee_path = np.array([arm_points(arm, np.array(f.q))[-1] for f in shown])
    try:
        fd, tmp = temporary_beside(path, ".gif")
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    os.close(fd)
    try:
        writer = PillowWriter(fps=FPS)
        # setup and finish by hand, not `saving()`: its finish also runs on an interrupt,
        # encodes the frames so far (or fails on none with an IndexError that hides it)
        writer.setup(fig, tmp, DPI)
        for k, frame in enumerate(shown):
            points = arm_points(arm, np.array(frame.q))
            arm_line.set_data_3d(points[:, 0], points[:, 1], points[:, 2])
            trail.set_data_3d(ee_path[: k + 1, 0], ee_path[: k + 1, 1], ee_path[: k + 1, 2])
            for cube, brick, status in zip(cubes, frame.bricks, frame.statuses, strict=True):
                cube.set_verts(cube_faces(brick))
                cube.set_facecolor(STATUS_COLOURS.get(status, "tab:orange"))
            heading.set_text(f"{title}   t = {frame.t:5.1f} s   {frame.state}")
            writer.grab_frame()
        writer.finish()
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror}") from None
    finally:
        Path(tmp).unlink(missing_ok=True)
    return path
