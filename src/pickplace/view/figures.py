"""Figures of a run, drawn headless (a bare matplotlib Figure renders with Agg, no pyplot).

`joint_figure` and `torque_figure` are the seed's Figs. 5 and 6 (joints 1-3 against their
reference, and their torques); each returns the Figure so callers and tests can inspect it,
and `pickplace.output.write_png` writes it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pinocchio as pin
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from pickplace.model.arm import Arm, dh_placement
from pickplace.model.brick import Brick
from pickplace.sim.log import SimulationLog

FIGSIZE = (8.0, 6.0)  # [in]
DPI = 100  # so a figure is 800 x 600 pixels
MAIN_JOINTS = (0, 1, 2)  # the seed plots joints 1-3


def _marks(ax: Axes, events: Sequence[tuple[float, str]]) -> None:
    for t, label in events:
        ax.axvline(t, color="0.6", linewidth=0.8, linestyle=":")
        ax.annotate(
            label,
            (t, 1.0),
            xycoords=("data", "axes fraction"),
            fontsize=7,
            rotation=90,
            va="top",
            ha="right",
            color="0.4",
        )


def _joint_panels(title: str) -> tuple[Figure, list[tuple[Axes, int]]]:
    """A figure with one panel per main joint, sharing the time axis."""
    fig = Figure(figsize=FIGSIZE, dpi=DPI, layout="constrained")
    axes = fig.subplots(len(MAIN_JOINTS), 1, sharex=True)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title)
    return fig, list(zip(axes, MAIN_JOINTS, strict=True))


def joint_figure(
    log: SimulationLog, events: Sequence[tuple[float, str]] = (), title: str = ""
) -> Figure:
    """Joints 1-3 actual (blue) against reference (red), like the seed's Fig. 5."""
    fig, panels = _joint_panels(title or "Joint angles: actual and reference")
    for ax, j in panels:
        ax.plot(log.t, log.q[:, j], color="tab:blue", label=f"q{j + 1} actual")
        ax.plot(
            log.t, log.q_ref[:, j], color="tab:red", linestyle="--", label=f"q{j + 1} reference"
        )
        ax.set_ylabel(f"q{j + 1} [rad]")
        ax.legend(loc="best", fontsize=8)
        _marks(ax, events)
    return fig


def torque_figure(
    log: SimulationLog, events: Sequence[tuple[float, str]] = (), title: str = ""
) -> Figure:
    """Commanded torque of joints 1-3, like the seed's Fig. 6."""
    fig, panels = _joint_panels(title or "Joint torques (zero-order hold)")
    for ax, j in panels:
        ax.step(log.t, log.tau[:, j], where="post", color="tab:green", label=f"tau{j + 1}")
        ax.set_ylabel(f"tau{j + 1} [N m]")
        ax.legend(loc="best", fontsize=8)
        _marks(ax, events)
    return fig


def arm_points(arm: Arm, q: np.ndarray) -> np.ndarray:
    """[m] (K, 3) polyline of the arm at q: each DH link drawn as its d then its a segment."""
    pin.forwardKinematics(arm.model, arm.data, q)
    points = [np.zeros(3)]
    for i, joint in enumerate(arm.description.joints, start=1):
        frame = arm.data.oMi[i]
        points.append(frame.translation + frame.rotation[:, 2] * joint.d)
        points.append(frame.act(dh_placement(joint.d, joint.a, joint.alpha).translation))
    return np.array(points)


def cube_faces(brick: Brick) -> list[np.ndarray]:
    """[m] the six faces (4, 3) of a brick, each a loop of corners."""
    half = 0.5 * brick.size
    c, s = math.cos(brick.yaw), math.sin(brick.yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    corners = np.array(
        [[x, y, z] for z in (-half, half) for y in (-half, half) for x in (-half, half)]
    ) @ R.T + np.array(brick.position)
    faces = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
    return [corners[list(f)] for f in faces]


def scene_figure(
    arm: Arm, q: np.ndarray, bricks: Sequence[Brick], goals: Sequence[Brick], title: str = ""
) -> Figure:
    """3D view of the arm at q, the bricks where they are, and goal outlines (seed Fig. 4)."""
    fig = Figure(figsize=FIGSIZE, dpi=DPI, layout="constrained")
    ax = fig.add_subplot(projection="3d")
    points = arm_points(arm, q)
    ax.plot(
        points[:, 0],
        points[:, 1],
        points[:, 2],
        color="0.25",
        linewidth=4,
        solid_capstyle="round",
        label="arm",
    )
    ax.scatter(*points[-1], color="tab:red", s=20, label="end effector")
    for brick in bricks:
        ax.add_collection3d(
            Poly3DCollection(
                cube_faces(brick),
                facecolor="tab:orange",
                edgecolor="0.3",
                alpha=0.9,
                linewidth=0.5,
            )
        )
        ax.text(
            *(np.array(brick.position) + np.array([0.0, 0.0, 0.6 * brick.size])),
            brick.name,
            fontsize=7,
            ha="center",
        )
    for goal in goals:
        for face in cube_faces(goal):
            loop = np.vstack([face, face[:1]])
            ax.plot(
                loop[:, 0], loop[:, 1], loop[:, 2], color="tab:green", linewidth=0.6, linestyle="--"
            )
    ax.plot([], [], color="tab:green", linestyle="--", label="goal outline")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_xlim(-0.2, 0.6)  # [m] the base, its offset a1 and the reach at table height
    ax.set_ylim(-0.55, 0.55)
    ax.set_zlim(0.0, 0.7)
    ax.set_box_aspect((0.8, 1.1, 0.7))
    ax.view_init(elev=22, azim=-55)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title or "Scene at the end of the task")
    return fig
