"""`pickplace step`: files written, metrics equal to a direct simulation, the printed table,
and bad input as exit code 2 with one line on stderr and nothing written."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from process_helpers import START_TIMEOUT, spawner

from pickplace.cli.main import main
from pickplace.errors import ExitCode
from pickplace.model.loader import load_description
from pickplace.model.reference_kind import ReferenceKind
from pickplace.sim.closed_loop import ClosedLoop, simulate
from pickplace.sim.metrics import step_metrics
from pickplace.sim.plant import PlantOptions

DESC = load_description()
START = "-1.0,0.8,-1.6,-1.0,-0.8,-1.0"
TARGET = "1.0,1.3,-0.9,1.0,0.8,1.0"


def _vector(text: str) -> np.ndarray:
    return np.array([float(v) for v in text.split(",")])


def test_step_writes_figures_and_metrics(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "run"
    code = main(["step", "--from", START, "--to", TARGET, "--out", str(out)])
    captured = capsys.readouterr()
    assert code == ExitCode.OK, captured.err
    assert captured.err == ""
    assert sorted(p.name for p in out.iterdir()) == ["joints.png", "step.json", "torques.png"]
    for name in ("joints.png", "torques.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    document = json.loads((out / "step.json").read_text())
    assert document["reference"] == "step"
    assert document["from"] == _vector(START).tolist()
    assert document["to"] == _vector(TARGET).tolist()
    assert document["duration_s"] == 5.0

    # the same simulation run directly: deterministic, so equal to the last bit (JSON keeps
    # floats exactly by shortest repr)
    loop = ClosedLoop(DESC, _vector(START), plant_options=PlantOptions())
    log = simulate(
        loop, [_vector(TARGET)], reference=ReferenceKind.STEP, hold=math.inf, timeout=5.0
    )
    expected = step_metrics(log, tuple(j.name for j in DESC.joints)).to_json()
    assert document["reached_time_s"] == expected["reached_time_s"]
    assert document["joints"] == expected["joints"]
    assert all(j["rise_time"] is not None for j in document["joints"])

    # the table: a header and one row per joint, with the metrics as printed numbers
    lines = captured.out.splitlines()
    rows = [
        line.split()
        for line in lines
        if line.split() and line.split()[0] in {j.name for j in DESC.joints}
    ]
    assert [r[0] for r in rows] == ["j1", "j2", "j3", "j4", "j5", "j6"]
    for row, joint in zip(rows, expected["joints"], strict=True):
        assert float(row[1]) == pytest.approx(joint["start"], abs=5e-5)  # printed to 4 places
        assert float(row[2]) == pytest.approx(joint["target"], abs=5e-5)
        assert float(row[3]) == pytest.approx(joint["rise_time"], abs=5e-4)  # 3 places
    assert lines[0].split()[0] == "joint"
    assert any(line.startswith("reached") for line in lines)


def test_smooth_reference_option(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "smooth"
    code = main(
        ["step", "--to", TARGET, "--reference", "smooth", "--duration", "4", "--out", str(out)]
    )
    assert code == ExitCode.OK, capsys.readouterr().err
    document = json.loads((out / "step.json").read_text())
    assert document["reference"] == "smooth"
    assert document["from"] == list(DESC.rest_q)  # --from defaults to the rest pose
    assert document["duration_s"] == 4.0


@pytest.mark.parametrize(
    "args, problem",
    [
        (["--to", "1.0,1.3,-0.9"], "--to needs 6"),
        (["--to", "1.0,nan,-0.9,1.0,0.8,1.0"], "finite"),
        (["--to", "1.0,1.3,-0.9,1.0,zero,1.0"], "not a number"),
        (["--to", "1.0,1.7,-0.9,1.0,0.8,1.0"], "j2 = 1.7 rad is outside its limits"),
        # just outside, said at full precision (rounded it looked inside)
        (
            ["--to", "0,1.4,-2.0944,0,0,0"],
            "j3 = -2.0944 rad is outside its limits [-2.0943951023931957",
        ),
        # an unlimited joint too: at most a turn either way
        (["--to", "0,1.4,-1.4,0,1e300,0"], "--to: angles must lie within +-2 pi rad"),
        (["--from", "0,0.2,-1,0,0,0", "--to", TARGET], "--from: j2"),
        (["--to", "1.0,1.3,-0.1,1.0,0.8,1.0"], "j3"),
    ],
)
def test_bad_joint_vectors_exit_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture, args: list[str], problem: str
) -> None:
    out = tmp_path / "out"
    code = main(["step", *args, "--out", str(out)])
    captured = capsys.readouterr()
    assert code == ExitCode.BAD_INPUT
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("pickplace: error: ") and problem in lines[0]
    assert list(tmp_path.iterdir()) == []  # nothing written, not even the folder


def test_out_pointing_at_a_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    taken = tmp_path / "taken"
    taken.write_text("keep me\n")
    code = main(["step", "--to", TARGET, "--out", str(taken)])
    captured = capsys.readouterr()
    assert code == ExitCode.BAD_INPUT
    lines = captured.err.splitlines()
    assert len(lines) == 1 and str(taken) in lines[0] and "not a folder" in lines[0]
    assert [p.name for p in tmp_path.iterdir()] == ["taken"]
    assert taken.read_text() == "keep me\n"


DIVERGES = ["--to", "0,1,-1,0,0,0", "--motor-lag", "1"]  # 1 s motor lag: the loop blows up


@pytest.mark.parametrize("where", ["new", "new/and/nested", "existing"])
def test_a_diverging_step_leaves_no_folder_of_its_own(
    tmp_path: Path, capsys: pytest.CaptureFixture, where: str
) -> None:
    """The step diverges (a fault: one line, exit 1): the folders it made for --out are gone
    again, a folder that was there is left as it was."""
    out = tmp_path / where
    if where == "existing":
        out.mkdir()
        (out / "joints.png").write_bytes(b"an older figure")
    code = main(["step", *DIVERGES, "--out", str(out)])
    captured = capsys.readouterr()
    assert code == ExitCode.FAILED
    (line,) = captured.err.splitlines()
    assert line.startswith("pickplace: error: simulation diverged at t = ")
    if where == "existing":
        assert [p.name for p in out.iterdir()] == ["joints.png"]
        assert (out / "joints.png").read_bytes() == b"an older figure"
    else:
        assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_ctrl_c_during_the_step_leaves_no_folder_of_its_own(tmp_path: Path) -> None:
    """A real `pickplace step` of 600 s simulated (seconds of wall time) gets SIGINT once its
    --out folder is there, mid-simulation: exit 130, one line, the folder gone again."""
    out = tmp_path / "work" / "out"
    (tmp_path / "logs").mkdir()
    with spawner(tmp_path / "logs") as spawn:
        step = spawn("step", "step", "--to", TARGET, "--duration", "600", "--out", str(out))
        deadline = time.monotonic() + START_TIMEOUT
        while not out.is_dir():
            assert step.popen.poll() is None, (step.output(), step.errors())
            assert time.monotonic() < deadline, f"no {out} within {START_TIMEOUT} s"
            with contextlib.suppress(subprocess.TimeoutExpired):  # a bounded wait between looks
                step.popen.wait(timeout=0.01)
        step.popen.send_signal(signal.SIGINT)
        assert step.popen.wait(timeout=START_TIMEOUT) == ExitCode.INTERRUPTED
        assert step.errors().splitlines() == ["pickplace: interrupted"]
        assert step.output() == ""
    assert list(tmp_path.iterdir()) == [tmp_path / "logs"]


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_main_in_process_stops_on_sigterm_and_leaves_the_handlers_as_they_were(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`main()` called in a program of one's own stops on SIGTERM as the command does (exit
    130, no folder of its own left), and then gives the program its own handlers back: it
    once left SIGINT ignored, which every process started afterwards inherited."""
    stops = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    before = {s: signal.getsignal(s) for s in stops}
    out = tmp_path / "out"
    timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGTERM))
    timer.start()
    try:
        code = main(["step", "--to", TARGET, "--duration", "600", "--out", str(out)])
    finally:
        timer.cancel()
    assert code == ExitCode.INTERRUPTED
    assert capsys.readouterr().err == "pickplace: interrupted\n"
    assert not out.exists()
    assert {s: signal.getsignal(s) for s in stops} == before
