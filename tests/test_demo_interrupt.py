"""Stop signals to a real `pickplace demo` process (robot in process, paced at real time, or
a real `pickplace robot` process over Zenoh on 127.0.0.1): Ctrl-C, SIGTERM and SIGHUP once
cancel the task (set down, rest), twice stop at once; report.json is written either way and
the command ends as interrupted (exit 130).
"""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import pytest
from nodes_helpers import loopback_endpoint
from test_faults import finish, spawn, start_robot

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
__all__ = ["spawn"]  # the fixture, used by name


@pytest.mark.parametrize("presses", [1, 2])
def test_ctrl_c_once_or_twice_still_writes_the_report(spawn, tmp_path: Path, presses: int) -> None:
    """In process, paced at real time: Ctrl-C once cancels (set down, rest), twice stops at
    once; either way report.json is written and says canceled, and the command ends as
    interrupted: exit 130, one line on stderr."""
    out = tmp_path / "out"
    demo = spawn("demo", "demo", "--speed", "1", "--no-figures", "--out", str(out))
    demo.wait_for_output("brick 1 of 4")
    demo.popen.send_signal(signal.SIGINT)
    if presses == 2:
        demo.wait_for_output("interrupted: canceling")
        demo.popen.send_signal(signal.SIGINT)
    code, report = finish(demo)
    assert code == 130
    assert demo.errors().splitlines()[-1] == "pickplace: interrupted"
    assert report["canceled"] is True
    assert all(b["status"] in ("failed", "skipped") for b in report["bricks"])
    reasons = {b["reason"] for b in report["bricks"]}
    assert reasons <= {"task canceled", "interrupted"}, reasons
    if presses == 2:
        assert "interrupted again: stopping now" in demo.output()


def assert_set_down_and_rested(report: dict) -> None:
    """The report of a task canceled with a brick in hand: that brick set down (SETDOWN
    visited), then the arm rested (REST reached FINISHED, without error), and every brick
    not placed ends `task canceled`."""
    steps = [(t["from"], t["to"]) for t in report["transitions"]]
    assert ("place", "setdown") in steps, steps  # the brick in hand was set down ...
    assert steps[-1] == ("rest", "finished"), steps  # ... and then the arm rested
    assert report["rest_error"] == ""
    assert report["canceled"] is True
    assert {b["reason"] for b in report["bricks"] if b["status"] != "placed"} == {"task canceled"}


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_kill_or_hangup_cancels_as_ctrl_c_does_and_writes_report_and_recording(
    spawn, tmp_path: Path, signum: int
) -> None:
    """`kill` (SIGTERM) or a closed terminal (SIGHUP) with a brick in hand ends the demo as
    Ctrl-C does: the brick set down, the arm rested, report.json and the --record file
    complete, nothing temporary left, exit 130 with `pickplace: interrupted`."""
    out = tmp_path / "out"
    recording = tmp_path / "run.mcap"
    demo = spawn(
        "demo",
        *("demo", "--speed", "1", "--no-figures", "--out", str(out), "--record", str(recording)),
    )
    _stop_with_a_brick_in_hand(demo, signum)
    data = recording.read_bytes()
    assert data[:8] == data[-8:] == b"\x89MCAP0\r\n"  # the file's magic at both ends: closed
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp file
    # it says what it got: this was the only signal, not a second Ctrl-C
    assert f"{signal.Signals(signum).name} received: canceling" in demo.output()
    assert "again" not in demo.output() and "stopping now" not in demo.output()


def _stop_with_a_brick_in_hand(demo, signum: int) -> None:
    """Send `signum` once the first brick is in hand; the demo must end as Ctrl-C ends it:
    the brick set down, the arm rested, exit 130 with `pickplace: interrupted`."""
    demo.wait_for_output("PICK -> PLACE")
    demo.popen.send_signal(signum)
    code, report = finish(demo)
    assert code == 130, demo.errors()
    assert demo.errors().splitlines()[-1] == "pickplace: interrupted"
    assert_set_down_and_rested(report)


@pytest.mark.zenoh
@pytest.mark.slow
@pytest.mark.parametrize(
    "signum", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP], ids=["SIGINT", "SIGTERM", "SIGHUP"]
)
def test_a_stop_signal_to_a_connected_demo_leaves_the_robot_holding_nothing(
    spawn, tmp_path: Path, signum: int
) -> None:
    """`demo --connect` to a real `pickplace robot` process: a stop signal with a brick in
    hand ends the demo as Ctrl-C does (set down, rest, exit 130, report.json), and the
    robot, still running, then holds no brick."""
    endpoint = loopback_endpoint()
    robot = start_robot(spawn, endpoint)
    out = tmp_path / "out"
    demo = spawn("demo", "demo", "--connect", endpoint, "--no-figures", "--out", str(out))
    _stop_with_a_brick_in_hand(demo, signum)
    status = spawn("status", "status", "--connect", endpoint)
    assert status.popen.wait(timeout=60.0) == 0, status.errors()
    assert "holding brick: none" in status.output(), status.output()
    assert robot.popen.poll() is None  # the robot was not stopped by the demo's signal


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize(
    "moment", ["task ended", pytest.param("task.gif begun", marks=pytest.mark.slow), "twice"]
)
def test_a_signal_while_the_figures_are_drawn_leaves_the_report_and_no_temp_file(
    spawn, tmp_path: Path, signum: int, moment: str
) -> None:
    """The task has finished and the figures take seconds to draw: a signal then (or as
    task.gif's temporary file appears, or two 1 ms apart) ends the command (exit 130, one
    line) with report.json already written, whole, and no temporary file of a
    half-written figure left in the folder."""
    out = tmp_path / "out"
    demo = spawn("demo", "demo", "--out", str(out))
    demo.wait_for_output("-> FINISHED")
    if moment == "task.gif begun":
        deadline = time.monotonic() + 60.0
        while not list(out.glob(".task.gif.*")):
            assert demo.popen.poll() is None and time.monotonic() < deadline, "no task.gif"
            time.sleep(0.001)
    demo.popen.send_signal(signum)
    if moment == "twice":
        time.sleep(0.001)
        demo.popen.send_signal(signum)
    code, report = finish(demo)
    assert code == 130, demo.errors()
    assert demo.errors().strip() == "pickplace: interrupted"
    assert [b["status"] for b in report["bricks"]] == ["placed"] * 4
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]
