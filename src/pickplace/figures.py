"""Figures of a run, drawn headless (a bare matplotlib Figure renders with Agg, no pyplot).

`joint_figure` and `torque_figure` are the seed's Figs. 5 and 6 (joints 1-3 against their
reference, and their torques); each returns the Figure so callers and tests can inspect it,
and `pickplace.output.write_png` writes it.
"""

from __future__ import annotations

from collections.abc import Sequence

from matplotlib.axes import Axes
from matplotlib.figure import Figure

from pickplace.simulation import SimulationLog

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


def joint_figure(
    log: SimulationLog, events: Sequence[tuple[float, str]] = (), title: str = ""
) -> Figure:
    """Joints 1-3 actual (blue) against reference (red), like the seed's Fig. 5."""
    fig = Figure(figsize=FIGSIZE, dpi=DPI, layout="constrained")
    axes = fig.subplots(len(MAIN_JOINTS), 1, sharex=True)
    for ax, j in zip(axes, MAIN_JOINTS, strict=True):
        ax.plot(log.t, log.q[:, j], color="tab:blue", label=f"q{j + 1} actual")
        ax.plot(
            log.t, log.q_ref[:, j], color="tab:red", linestyle="--", label=f"q{j + 1} reference"
        )
        ax.set_ylabel(f"q{j + 1} [rad]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        _marks(ax, events)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title or "Joint angles: actual and reference")
    return fig


def torque_figure(
    log: SimulationLog, events: Sequence[tuple[float, str]] = (), title: str = ""
) -> Figure:
    """Commanded torque of joints 1-3, like the seed's Fig. 6."""
    fig = Figure(figsize=FIGSIZE, dpi=DPI, layout="constrained")
    axes = fig.subplots(len(MAIN_JOINTS), 1, sharex=True)
    for ax, j in zip(axes, MAIN_JOINTS, strict=True):
        ax.step(log.t, log.tau[:, j], where="post", color="tab:green", label=f"tau{j + 1}")
        ax.set_ylabel(f"tau{j + 1} [N m]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        _marks(ax, events)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title or "Joint torques (zero-order hold)")
    return fig
