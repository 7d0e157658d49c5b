"""A recording that fails once the run has started is a fault, not bad input: the final
rename (a folder put where the file was) or a full disk (a file size limit in the child
process; the demo's case is in tests/test_recording_crash.py). The task goes on,
report.json says which file holds the recording and whether it is finished, the last line
on stderr names that file, exit 1; `pickplace robot` keeps serving and exits 1 when
stopped.

Real files and real processes; every wait is on a condition with a deadline.
"""

from __future__ import annotations

import contextlib
import json
import resource
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from importlib import resources
from pathlib import Path

import jsonschema
import pytest
from nodes_helpers import loopback_endpoint
from process_helpers import Process, run_cli, spawner
from recording_helpers import TICK, record_joint_states

from pickplace.cli.main import main
from pickplace.model.loader import load_arm
from pickplace.recording.mcap_file import PARTIAL
from pickplace.recording.mcap_reading import Ending
from pickplace.recording.outcome import RecordingOutcome
from pickplace.recording.replay import load_recording

DEADLINE = 120.0  # [s] wall, for a process to reach a state or to end


def _schema() -> dict:
    return json.loads((resources.files("pickplace.run") / "data/report.schema.json").read_text())


def _report(out: Path) -> dict:
    """report.json in `out`, checked against its schema."""
    report = json.loads((out / "report.json").read_text())
    jsonschema.Draft202012Validator(_schema()).validate(report)
    return report


def test_a_recording_that_goes_well_is_in_the_report_as_finished(tmp_path: Path, capsys) -> None:
    path, out = tmp_path / "run.mcap", tmp_path / "out"
    assert main(["demo", "--no-figures", "--record", str(path), "--out", str(out)]) == 0
    assert capsys.readouterr().err == ""
    recording = _report(out)["recording"]
    replay = load_recording(path, load_arm())
    assert replay.ending is Ending.FINISHED
    assert recording == {
        "path": str(path),
        "file": str(path),
        "finished": True,
        "recorded_until_s": pytest.approx(replay.log.t[-1], abs=TICK + 1e-9),
        "error": "",
        "failed_at_s": None,
    }
    # without --record: null
    assert main(["demo", "--no-figures", "--out", str(tmp_path / "plain")]) == 0
    assert _report(tmp_path / "plain")["recording"] is None


# -- the final rename fails: the finished file stays beside, and says so ----------------------


def test_a_failed_rename_leaves_the_finished_file_beside_and_says_so(tmp_path: Path) -> None:
    path = tmp_path / "swap.mcap"
    path.write_bytes(b"earlier")
    recording = record_joint_states(path, 120)
    partial = recording.writing
    assert partial is not None and partial != path
    path.unlink()  # meanwhile someone puts a folder where the file was
    (path / "x").mkdir(parents=True)
    recording.close()  # no exception: the run is over, its report must still be written
    outcome = recording.outcome()
    assert outcome.failed and outcome.finished
    assert outcome.file == str(partial) and outcome.path == str(path)
    assert outcome.error.startswith(f"cannot rename {partial} onto {path}: ")
    replay = load_recording(partial, load_arm())
    assert replay.ending is Ending.FINISHED and len(replay.log.t) == 120
    assert outcome.recorded_until_s == pytest.approx(replay.log.t[-1], abs=1e-9)
    line = outcome.line()
    assert "\n" not in line and f"{partial} is finished" in line
    assert "partial:" not in line and "not touched" not in line


# -- a full disk under `pickplace robot`: it keeps serving -------------------------------------


def _no_bigger_than(size: int):
    def limit() -> None:  # in the child: writes past `size` fail (EFBIG) as on a full disk
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))

    return limit


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator:
    with spawner(tmp_path) as start:
        yield start


def _wait_for_error(process: Process, text: str) -> None:
    """Wait until `text` is on the process's stderr (fail if it exits first)."""
    deadline = time.monotonic() + DEADLINE
    while text not in process.errors():
        assert process.popen.poll() is None, (process.output(), process.errors())
        assert time.monotonic() < deadline, f"no {text!r} on stderr within {DEADLINE} s"
        with contextlib.suppress(subprocess.TimeoutExpired):  # a bounded wait between looks
            process.popen.wait(timeout=0.05)


@pytest.mark.zenoh
@pytest.mark.slow
@pytest.mark.skipif(sys.platform == "win32", reason="POSIX resource limits and signals")
def test_a_full_disk_under_the_robot_keeps_it_serving_and_ends_with_exit_1(
    spawn, tmp_path: Path
) -> None:
    """The recording fails (a file size limit in the robot's process); the robot says so
    at once and keeps serving: a demo then runs its whole task against it. Stopped, it
    names the partial file, which replays up to where it said, and exits 1."""
    endpoint = loopback_endpoint()
    path = tmp_path / "robot.mcap"
    limit = 150_000  # [bytes] two or three chunks of the robot's ticks
    robot = spawn(
        "robot",
        *("robot", "--listen", endpoint, "--speed", "10", "--record", str(path)),
        preexec_fn=_no_bigger_than(limit),
    )
    _wait_for_error(robot, "the robot keeps serving, unrecorded")
    (first,) = robot.errors().strip().splitlines()
    assert f"cannot write {path}: File too large" in first and f"{path} is partial" in first
    demo = spawn(
        "demo", "demo", "--connect", endpoint, "--no-figures", "--out", str(tmp_path / "out")
    )
    assert demo.popen.wait(timeout=DEADLINE) == 0, (demo.output(), demo.errors())
    assert [b["status"] for b in _report(tmp_path / "out")["bricks"]] == ["placed"] * 4
    robot.popen.send_signal(signal.SIGINT)
    assert robot.popen.wait(timeout=DEADLINE) == 1
    lines = robot.errors().strip().splitlines()
    assert len(lines) == 2 and "Traceback" not in robot.errors(), lines
    last = lines[1]
    assert last.startswith("pickplace robot: recording failed at t = ")
    assert f"{path} is partial" in last
    assert robot.output().strip().splitlines()[-1] == "robot stopped"
    assert 0 < path.stat().st_size <= limit
    replay = load_recording(path, load_arm())
    assert replay.ending is Ending.CUT
    assert f"to t = {replay.log.t[-1]:.2f} s" in last  # the time it names is what replays


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX resource limits and signals")
def test_a_disk_full_from_the_first_byte_leaves_no_file_and_the_old_one_as_it_was(
    tmp_path: Path,
) -> None:
    """Not even the header can be written: one line naming the file, exit 1 (a full disk
    is a fault, not bad input) before any motion, no empty file left behind, and an
    existing recording at the path untouched."""
    old = tmp_path / "old.mcap"
    record_joint_states(old, 5).close()
    before = old.read_bytes()
    for path in (tmp_path / "new.mcap", old):
        out = tmp_path / f"out-{path.stem}"
        demo = run_cli("demo", "--record", str(path), "--no-figures", "--out", str(out),
                       preexec_fn=_no_bigger_than(0))  # fmt: skip
        assert demo.returncode == 1, demo.stderr
        (line,) = demo.stderr.strip().splitlines()
        assert line.startswith("pickplace: error: cannot write ") and "File too large" in line
        assert not out.exists()
    assert sorted(p.name for p in tmp_path.glob("*.mcap")) == ["old.mcap"]
    assert old.read_bytes() == before


@pytest.mark.slow
@pytest.mark.skipif(sys.platform == "win32", reason="POSIX resource limits and signals")
def test_figures_that_fail_after_the_recording_did_are_said_with_it_in_one_line(
    tmp_path: Path,
) -> None:
    """A file size limit stops the recording a second into the task and then the first
    figure: the one error line names both, the exit code is 1 (a fault, not input), and
    report.json, written before the figures, says what became of the recording."""
    path, out = tmp_path / "r.mcap", tmp_path / "out"
    demo = run_cli("demo", "--record", str(path), "--out", str(out),
                   preexec_fn=_no_bigger_than(30_000))  # fmt: skip
    assert demo.returncode == 1, demo.stderr
    (line,) = demo.stderr.strip().splitlines()
    assert line.startswith(f"pickplace: error: cannot write {out / 'joints.png'}: "), line
    assert "; recording failed at t = " in line and f"{path} is partial" in line, line
    report = _report(out)
    assert [b["status"] for b in report["bricks"]] == ["placed"] * 4
    assert report["recording"]["finished"] is False and report["recording"]["file"] == str(path)


# -- the final rename fails under a real demo ------------------------------------------------


@pytest.mark.slow
@pytest.mark.skipif(sys.platform == "win32", reason="POSIX file semantics")
def test_a_demo_whose_final_rename_fails_writes_its_report_and_exits_1(
    spawn, tmp_path: Path
) -> None:
    """`--record swap.mcap` onto an existing file; while the task runs the file is replaced
    by a folder, so the finished recording cannot be renamed onto it: the report is still
    written and names the finished partial file, stderr says it is finished, exit 1."""
    path = tmp_path / "swap.mcap"
    record_joint_states(path, 50).close()  # an earlier, finished recording
    out = tmp_path / "out"
    demo = spawn("demo", "demo", "--record", str(path), "--speed", "5", "--no-figures",
                 "--out", str(out))  # fmt: skip
    demo.wait_for_output("brick 1 of 4", timeout=DEADLINE)
    (partial,) = tmp_path.glob(f"swap{PARTIAL}*.mcap")
    path.unlink()
    (path / "x").mkdir(parents=True)
    assert demo.popen.wait(timeout=DEADLINE) == 1, demo.errors()
    assert "Traceback" not in demo.errors()
    report = _report(out)
    assert [b["status"] for b in report["bricks"]] == ["placed"] * 4
    recording = report["recording"]
    assert recording["finished"] is True and recording["file"] == str(partial)
    assert recording["error"].startswith(f"cannot rename {partial} onto {path}: ")
    (line,) = demo.errors().strip().splitlines()
    assert f"{partial} is finished" in line and "partial:" not in line
    assert f"{partial}," not in demo.output() and str(partial) in demo.output().splitlines()[-1]
    done = run_cli("replay", str(partial), "--out", str(tmp_path / "replayed"))
    assert done.returncode == 0 and done.stderr == "", done.stderr
    replay = load_recording(partial, load_arm())
    assert recording["recorded_until_s"] == pytest.approx(replay.log.t[-1], abs=TICK + 1e-9)
    assert replay.transitions[-1][1] == "finished"  # the whole task is in it


def test_a_new_recording_whose_file_is_replaced_mid_run_is_reported_lost(
    spawn, tmp_path: Path
) -> None:
    """`--record run.mcap`, a new file; while the task runs it is removed and a folder takes
    its name. What it recorded is in no file now: the report must not claim a finished
    file there (it did: exit 0, `finished: true`); it says the recording is lost, exit 1."""
    path = tmp_path / "run.mcap"
    out = tmp_path / "out"
    demo = spawn("demo", "demo", "--record", str(path), "--speed", "5", "--no-figures",
                 "--out", str(out))  # fmt: skip
    demo.wait_for_output("brick 1 of 4", timeout=DEADLINE)
    path.unlink()
    path.mkdir()
    assert demo.popen.wait(timeout=DEADLINE) == 1, demo.errors()
    assert "Traceback" not in demo.errors()
    report = _report(out)
    assert [b["status"] for b in report["bricks"]] == ["placed"] * 4
    recording = report["recording"]
    assert recording["file"] == "" and recording["finished"] is False
    assert (
        recording["error"]
        == f"{path} was removed or replaced during the run: the recording is lost"
    )
    (line,) = demo.errors().strip().splitlines()
    assert "the recording is lost" in line and "no file holds it" in line
    assert path.is_dir() and not any(path.iterdir())  # the folder someone made is left alone


# -- bad input before the run: exit 2, nothing written ----------------------------------------


# -- the outcome's own words -------------------------------------------------------------


def test_an_outcome_says_where_the_data_is_in_one_line() -> None:
    partial = RecordingOutcome("run.mcap", "run.partial-0123abcd.mcap", False, 4.02, "e", 5.0)
    assert "run.partial-0123abcd.mcap is partial" in partial.line()
    assert "run.mcap was not touched" in partial.line()
    empty = RecordingOutcome("run.mcap", "run.mcap", False, None, "e", 0.02)
    assert "holds no complete chunk (nothing to replay)" in empty.line()
    fine = RecordingOutcome("run.mcap", "run.mcap", True, 25.0, "")
    assert not fine.failed
    assert set(fine.to_json()) == set(_schema()["properties"]["recording"]["properties"])
