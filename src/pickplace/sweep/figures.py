"""sweep.png: brick success against each varied parameter, and the error and time spreads.

Drawn headless from summary.json's bins and runs.csv's rows (a bare Figure renders with Agg).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure

DPI = 100
PANEL = (4.0, 3.0)  # [in] one panel


def sweep_figure(summary: dict[str, Any], rows: Sequence[dict[str, Any]]) -> Figure:
    """One panel per varied parameter (success per bin, 95 % Wilson bars), then the
    placement-error and task-time histograms."""
    names = list(summary["sensitivity"])
    panels = len(names) + 2
    columns = min(3, panels)
    lines = math.ceil(panels / columns)
    fig = Figure(figsize=(PANEL[0] * columns, PANEL[1] * lines), dpi=DPI, layout="constrained")
    axes = fig.subplots(lines, columns, squeeze=False).ravel()
    threshold = summary["reach_threshold_m"]
    for ax, name in zip(axes, names, strict=False):
        bins = [b for b in summary["sensitivity"][name]["bins"] if b["brick_success"]["trials"]]
        centres = np.array([0.5 * (b["low"] + b["high"]) for b in bins])
        rates = np.array([b["brick_success"]["rate"] for b in bins])
        low = np.array([b["brick_success"]["wilson95"][0] for b in bins])
        high = np.array([b["brick_success"]["wilson95"][1] for b in bins])
        ax.errorbar(
            centres,
            100 * rates,
            yerr=100 * np.vstack([rates - low, high - rates]),
            marker="o",
            capsize=3,
        )
        rho = summary["sensitivity"][name]["spearman_rho"]
        shown = "-" if rho is None else f"{rho:+.2f}"
        ax.set_title(f"{name} (Spearman rho {shown})", fontsize=9)
        ax.set_xlabel(name)
        ax.set_ylabel("bricks placed within threshold [%]")
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
    errors = [v for r in rows for k, v in r.items() if k.endswith("_error_m") and v is not None]
    ax = axes[len(names)]
    if errors:
        ax.hist(1000 * np.array(errors), bins=40, color="tab:blue")
    ax.axvline(1000 * threshold, color="tab:red", linestyle="--", label="reach threshold")
    ax.set_xlabel("placement error [mm]")
    ax.set_ylabel("bricks")
    ax.legend(fontsize=8)
    ax = axes[len(names) + 1]
    ax.hist([r["task_time_s"] for r in rows], bins=40, color="tab:green")
    ax.set_xlabel("task time [s] (simulated)")
    ax.set_ylabel("runs")
    for ax in axes[panels:]:
        ax.set_visible(False)
    rate = summary["brick_success"]
    fig.suptitle(
        f"{summary['pattern']}, {summary['controller']} controller, {summary['runs']} runs: "
        f"{100 * rate['rate']:.2f} % of bricks within {1000 * threshold:g} mm "
        f"(95 % CI {100 * rate['wilson95'][0]:.2f}-{100 * rate['wilson95'][1]:.2f} %)",
        fontsize=10,
    )
    return fig
