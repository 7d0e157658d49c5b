"""The seed's Figs. 5 and 6: the plotted data are the log's arrays, axes carry units, and
the written files are 800 x 600 PNGs."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from pickplace.model.loader import load_description
from pickplace.output import write_png
from pickplace.sim.closed_loop import ClosedLoop, simulate
from pickplace.sim.log import SimulationLog
from pickplace.view.figures import joint_figure, torque_figure

DESC = load_description()
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def log() -> SimulationLog:
    rest = np.array(DESC.rest_q)
    loop = ClosedLoop(DESC, rest)
    # a step of every joint, then a second target after reaching: curves with structure
    step = np.array([1.5, -0.5, 0.6, 0.3, 0.2, 0.1])
    return simulate(loop, [rest + step, rest], hold=0.5, timeout=3.0)


def _png_size(path: Path) -> tuple[int, int]:
    """(width, height) from the IHDR chunk, checking the signature and the chunk's CRC."""
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    length, kind = struct.unpack(">I4s", data[8:16])
    assert kind == b"IHDR" and length == 13
    body = data[16 : 16 + length]
    (crc,) = struct.unpack(">I", data[16 + length : 20 + length])
    assert crc == zlib.crc32(kind + body)
    width, height, bit_depth, colour, _, _, _ = struct.unpack(">IIBBBBB", body)
    assert bit_depth == 8 and colour in (2, 6)  # 8-bit RGB or RGBA
    # complete: ends with an empty IEND chunk
    assert data[-12:-8] == struct.pack(">I", 0) and data[-8:-4] == b"IEND"
    return width, height


def test_joint_figure_plots_joints_1_to_3_against_their_reference(log: SimulationLog) -> None:
    fig = joint_figure(log)
    assert fig.get_suptitle() == "Joint angles: actual and reference"  # the seed's Fig. 5
    assert len(fig.axes) == 3
    for j, ax in enumerate(fig.axes):
        actual, reference = ax.lines[0], ax.lines[1]
        np.testing.assert_array_equal(actual.get_xdata(), log.t)
        np.testing.assert_array_equal(actual.get_ydata(), log.q[:, j])
        np.testing.assert_array_equal(reference.get_xdata(), log.t)
        np.testing.assert_array_equal(reference.get_ydata(), log.q_ref[:, j])
        assert ax.get_ylabel() == f"q{j + 1} [rad]"
        assert "actual" in actual.get_label() and "reference" in reference.get_label()
    assert fig.axes[-1].get_xlabel() == "time [s]"
    assert fig.axes[0].get_shared_x_axes().joined(fig.axes[0], fig.axes[2])


def test_torque_figure_plots_the_commanded_torques(log: SimulationLog) -> None:
    fig = torque_figure(log)
    assert len(fig.axes) == 3
    for j, ax in enumerate(fig.axes):
        line = ax.lines[0]
        np.testing.assert_array_equal(line.get_xdata(), log.t)
        np.testing.assert_array_equal(line.get_ydata(), log.tau[:, j])
        assert line.get_drawstyle() == "steps-post"  # zero-order hold: constant over a tick
        assert ax.get_ylabel() == f"tau{j + 1} [N m]"
    assert fig.axes[-1].get_xlabel() == "time [s]"


def test_events_are_marked_with_vertical_lines(log: SimulationLog) -> None:
    events = [(0.5, "pick"), (2.0, "place")]
    fig = joint_figure(log, events=events, title="a title")
    for ax in fig.axes:
        marks = ax.lines[2:]
        assert [m.get_xdata()[0] for m in marks] == [0.5, 2.0]
        assert {t.get_text() for t in ax.texts} == {"pick", "place"}
    assert fig.get_suptitle() == "a title"


@pytest.mark.parametrize("make", [joint_figure, torque_figure])
def test_written_figures_are_800_by_600_pngs(log: SimulationLog, make, tmp_path: Path) -> None:
    path = write_png(tmp_path / "figure.png", make(log))
    assert path == tmp_path / "figure.png"
    assert _png_size(path) == (800, 600)
    assert [p.name for p in tmp_path.iterdir()] == ["figure.png"]  # no temporary left behind
    assert path.stat().st_size > 10_000  # three plots, not a blank canvas
