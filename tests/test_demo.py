"""`pickplace demo` end to end: in process, with the robot in another process over Zenoh,
the report against its schema, the figures, the clearance check and the exit codes.

The Zenoh test starts `pickplace robot` as a subprocess listening on 127.0.0.1 at a port
chosen free at run time; the planner's session listens on loopback too (a Zenoh peer given
no listen endpoint would listen on every interface) and multicast scouting stays off.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import json
import math
import os
import queue
import signal
import stat
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from nodes_helpers import free_port, loopback_endpoint

from pickplace.cli.main import main
from pickplace.comm.zenoh_bus import ZenohBus, ZenohOptions
from pickplace.errors import ConfigError, ExitCode
from pickplace.model.arm import Arm
from pickplace.model.brick import Brick
from pickplace.model.loader import load_arm, load_description
from pickplace.model.reference_kind import ReferenceKind
from pickplace.output import write_json
from pickplace.recording.outcome import RecordingOutcome
from pickplace.run.demo import run_demo
from pickplace.run.options import OutputOptions, RobotOptions, TaskOptions
from pickplace.run.report import BrickResult, Report
from pickplace.sim.log import SimulationLog
from pickplace.task.clearance import clearance_violations, joint_limit_violations
from pickplace.task.pattern import load_pattern
from pickplace.task.runner import BrickStatus
from pickplace.task.statechart import TaskState

REACH = load_description().reach_threshold  # [m] the placement bound of the demo
# simulated seconds per wall second of the robot subprocess: real time, since over Zenoh the
# robot ticks on while the planner's next goal travels, and at N times real time that
# latency costs N times as much of the task's simulated time (compared with in process)
ROBOT_SPEED = 1
ROBOT_START_TIMEOUT = 60.0  # [s] wall for the subprocess to import, open Zenoh and say so
ROBOT_STOP_TIMEOUT = 10.0  # [s] wall for it to stop cleanly after SIGTERM
FIGURE_SIZES = {  # [px] (width, height)
    "joints.png": (800, 600),
    "torques.png": (800, 600),
    "scene.png": (800, 600),
    "statechart.png": (1000, 600),
}
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def arm() -> Arm:
    return load_arm()


@pytest.fixture(scope="module")
def demo_report(arm: Arm, tmp_path_factory) -> Callable[[str], Report]:
    """demo_report(name) -> the Report of the pattern run in process without figures (cached)."""
    reports: dict[str, Report] = {}

    def run(name: str) -> Report:
        if name not in reports:
            out = tmp_path_factory.mktemp(f"demo-{name}")
            outputs = OutputOptions(out=out, figures=False)
            reports[name] = run_demo(load_pattern(name, arm), outputs=outputs)
            assert sorted(p.name for p in out.iterdir()) == ["report.json"]
            assert json.loads((out / "report.json").read_text()) == reports[name].to_json()
        return reports[name]

    return run


@pytest.fixture(scope="module")
def demo(demo_report) -> Callable[[str], dict]:
    """demo(name) -> the report.json document of `demo_report(name)`."""
    return lambda name: demo_report(name).to_json()


@pytest.fixture(scope="module")
def schema() -> dict:
    text = (resources.files("pickplace.run") / "data" / "report.schema.json").read_text("utf-8")
    document = json.loads(text)
    jsonschema.Draft202012Validator.check_schema(document)
    return document


def _finite_number(checker, instance) -> bool:
    # JSON has no NaN or infinity (RFC 8259): a JSON number is finite. Stock jsonschema takes
    # float("nan") for a "number" and lets it past "minimum" (every comparison is False).
    base = jsonschema.Draft202012Validator.TYPE_CHECKER
    return base.is_type(instance, "number") and math.isfinite(instance)


JsonValidator = jsonschema.validators.extend(
    jsonschema.Draft202012Validator,
    type_checker=jsonschema.Draft202012Validator.TYPE_CHECKER.redefine("number", _finite_number),
)


def strict_json(text: str) -> object:
    """Parse JSON refusing NaN and Infinity, which Python's json module accepts by default."""

    def refuse(constant: str) -> object:
        raise ValueError(f"{constant} is not JSON")

    return json.loads(text, parse_constant=refuse)


def validate(report: object, schema: dict) -> None:
    JsonValidator(schema).validate(report)


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk; asserts the signature and chunk order."""
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, f"{path.name} is not a PNG"
    length, kind = struct.unpack(">I4s", data[8:16])
    assert (length, kind) == (13, b"IHDR"), f"{path.name}: first chunk is {kind!r}"
    width, height = struct.unpack(">II", data[16:24])
    assert data[-12:] == b"\x00\x00\x00\x00IEND\xaeB`\x82", f"{path.name} is truncated"
    return width, height


def without_wall_time(report: dict) -> dict:
    return {k: v for k, v in report.items() if k != "wall_time_s"}


# -- in process -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["row", "tower", "pyramid"])
def test_each_shipped_pattern_completes_in_process(name: str, demo, demo_report, arm: Arm) -> None:
    report = demo(name)
    pattern = load_pattern(name, arm)
    assert report["pattern"] == name
    assert [b["name"] for b in report["bricks"]] == [b.name for b in pattern.bricks]
    for brick in report["bricks"]:
        assert brick["status"] == "placed", brick
        assert 0.0 <= brick["placement_error_m"] < REACH, brick
        assert brick["reason"] == ""
    assert report["joint_limit_violations"] == 0
    assert report["clearance_violations"] == 0
    assert report["canceled"] is False and report["rest_error"] == ""
    assert report["interruptions"] == []  # undisturbed
    hops = [(t["from"], t["to"]) for t in report["transitions"]]
    assert hops[-2:] == [("select", "rest"), ("rest", "finished")]
    assert hops.count(("place", "select")) == len(pattern.bricks)
    times = [t["t"] for t in report["transitions"]]
    assert times == sorted(times)
    assert report["task_time_s"] == pytest.approx(times[-1] - times[0], abs=0.1)
    assert demo_report(name).exit_code is ExitCode.OK


def test_the_task_time_is_the_span_of_the_received_joint_states(demo_report) -> None:
    report = demo_report("row")
    dt = report.description.dt
    span = report.log.t[-1] - report.log.t[0]
    # the recorder starts just before the first SELECT and stops after REST: within two ticks
    assert abs(report.task_time_s - span) <= 2 * dt + 1e-9
    # and the log has one sample per tick, none lost in process
    np.testing.assert_allclose(np.diff(report.log.t), dt, rtol=0, atol=1e-9)


def test_run_demo_returns_a_frozen_report_and_writes_nothing_by_default(
    arm: Arm, tmp_path: Path, monkeypatch, capsys
) -> None:
    monkeypatch.chdir(tmp_path)
    before = signal.getsignal(signal.SIGINT)
    report = run_demo(load_pattern("tower", arm))
    # the tower's three bricks in its order, the run neither canceled nor interrupted
    assert report.pattern == "tower"
    assert [b.name for b in report.bricks] == ["base", "middle", "top"]
    assert not report.canceled and report.interruptions == ()
    assert list(tmp_path.iterdir()) == []  # nothing written
    assert capsys.readouterr() == ("", "")  # nothing printed
    assert signal.getsignal(signal.SIGINT) is before  # no handler left behind
    with pytest.raises(dataclasses.FrozenInstanceError):
        report.canceled = True  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        report.log.q[0, 0] = 1.0
    assert all(isinstance(b, BrickResult) and b.status is BrickStatus.PLACED for b in report.bricks)


def test_cli_demo_exits_0_and_repeats_the_report(tmp_path: Path, demo, capsys) -> None:
    out = tmp_path / "out"
    assert main(["demo", "--pattern", "row", "--no-figures", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["report.json"]
    report = strict_json((out / "report.json").read_text(encoding="utf-8"))
    # deterministic: the same inputs give the same report (wall time aside)
    assert without_wall_time(report) == without_wall_time(demo("row"))
    stdout = capsys.readouterr().out
    assert "task 'row'" in stdout and "report.json" in stdout


# -- the same pattern with the robot in another process over Zenoh --------------------------


@dataclass
class RobotProcess:
    """A `pickplace robot` subprocess and the lines it printed so far."""

    process: subprocess.Popen
    endpoint: str
    lines: queue.Queue = field(default_factory=queue.Queue)
    printed: list[str] = field(default_factory=list)

    def wait_for_line(self, prefix: str, timeout: float) -> str:
        """The first stdout line starting with `prefix`, within `timeout` [s] wall."""
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError(f"no line {prefix!r} within {timeout:g} s: {self.printed}")
            try:
                line = self.lines.get(timeout=remaining)
            except queue.Empty:
                continue
            if line is None:
                raise AssertionError(f"the robot exited before printing {prefix!r}")
            self.printed.append(line)
            if line.startswith(prefix):
                return line

    def drain(self) -> None:
        with contextlib.suppress(queue.Empty):
            while (line := self.lines.get_nowait()) is not None:
                self.printed.append(line)


@contextlib.contextmanager
def robot_process(speed: float, stderr_path: Path) -> Iterator[RobotProcess]:
    """`pickplace robot --listen tcp/127.0.0.1:<free port>`; stopped (or killed) on exit."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    command = [
        sys.executable,
        "-m",
        "pickplace",
        "robot",
        "--listen",
        endpoint,
        "--speed",
        str(speed),
    ]
    with stderr_path.open("w", encoding="utf-8") as stderr:
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=stderr, text=True)
    robot = RobotProcess(process, endpoint)

    def read() -> None:
        assert process.stdout is not None
        for line in process.stdout:
            robot.lines.put(line.rstrip("\n"))
        robot.lines.put(None)

    reader = threading.Thread(target=read, name="robot-stdout", daemon=True)
    reader.start()
    try:
        robot.wait_for_line("robot 'crane' on", ROBOT_START_TIMEOUT)
        yield robot
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(timeout=ROBOT_STOP_TIMEOUT)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=ROBOT_STOP_TIMEOUT)
        reader.join(timeout=ROBOT_STOP_TIMEOUT)
        if process.stdout is not None:
            process.stdout.close()
        robot.drain()


@pytest.mark.zenoh
def test_a_demo_refused_after_making_its_out_folders_removes_every_one(
    tmp_path: Path, capsys
) -> None:
    """No robot answers (found only after --out was made, nested here): one line, exit 2,
    and neither folder the demo made is left."""
    out = tmp_path / "new" / "out"
    args = ["demo", "--no-figures", "--out", str(out)]
    code = main([*args, "--connect", loopback_endpoint(), "--listen", loopback_endpoint()])
    assert code == ExitCode.BAD_INPUT
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("pickplace: error: no robot 'crane' answered within 5 s"), line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.zenoh
@pytest.mark.slow
def test_row_over_zenoh_matches_in_process(tmp_path: Path, demo, arm: Arm, schema) -> None:
    local = demo("row")
    out = tmp_path / "zenoh"
    outputs = OutputOptions(out=out, figures=False)
    with robot_process(ROBOT_SPEED, tmp_path / "robot.stderr") as robot:
        planner = ZenohOptions(listen=(f"tcp/127.0.0.1:{free_port()}",), connect=(robot.endpoint,))
        remote = run_demo(
            load_pattern("row", arm), outputs=outputs, bus_factory=lambda: ZenohBus(planner)
        ).to_json()
    # the robot stopped cleanly on SIGTERM (its Zenoh session closed), not by the kill
    assert robot.process.returncode == 0, (tmp_path / "robot.stderr").read_text()
    assert robot.printed[-1] == "robot stopped"

    validate(strict_json((out / "report.json").read_text(encoding="utf-8")), schema)
    assert [b["status"] for b in remote["bricks"]] == [b["status"] for b in local["bricks"]]
    for there, here in zip(remote["bricks"], local["bricks"], strict=True):
        assert abs(there["placement_error_m"] - here["placement_error_m"]) <= 1e-3, (there, here)
    assert remote["task_time_s"] == pytest.approx(local["task_time_s"], rel=0.05)
    assert remote["joint_limit_violations"] == 0
    assert remote["clearance_violations"] == 0
    # the robot ran at ROBOT_SPEED times real time: the task's wall time shows it
    assert remote["wall_time_s"] >= 0.8 * remote["task_time_s"] / ROBOT_SPEED


# -- report schema and figures --------------------------------------------------------------


@pytest.fixture(scope="module")
def with_figures(arm: Arm, tmp_path_factory) -> tuple[Path, dict]:
    """Row run in process with figures: its output folder and report."""
    out = tmp_path_factory.mktemp("figures")
    report = run_demo(load_pattern("row", arm), outputs=OutputOptions(out=out, figures=True))
    return out, report.to_json()


def test_the_schema_and_the_report_dataclass_agree(schema) -> None:
    top = [f.name for f in dataclasses.fields(Report) if f.metadata.get("in_json", True)]
    assert set(top) == set(schema["properties"]) == set(schema["required"])
    bricks = schema["properties"]["bricks"]["items"]
    fields = {f.name for f in dataclasses.fields(BrickResult)}
    assert fields == set(bricks["properties"]) == set(bricks["required"])
    ended = {s.value for s in BrickStatus} - {BrickStatus.PENDING.value}
    assert set(bricks["properties"]["status"]["enum"]) == ended
    assert set(schema["properties"]["reference"]["enum"]) == {k.value for k in ReferenceKind}
    recording = schema["properties"]["recording"]
    fields = {f.name for f in dataclasses.fields(RecordingOutcome)}
    assert fields == set(recording["properties"]) == set(recording["required"])
    hop = schema["properties"]["transitions"]["items"]["properties"]
    # the runner records leaf states only: never the superstate or its final PLACED
    leaves = {s.value for s in TaskState} - {TaskState.PICKANDPLACE.value, TaskState.PLACED.value}
    assert set(hop["to"]["enum"]) == leaves
    assert set(hop["from"]["enum"]) == leaves - {TaskState.FINISHED.value}


@pytest.mark.slow  # the run with figures behind with_figures takes over 10 s
def test_report_json_validates_against_the_schema(with_figures, schema) -> None:
    out, report = with_figures
    document = strict_json((out / "report.json").read_text(encoding="utf-8"))
    validate(document, schema)
    assert document == report
    assert document["schema_version"] == schema["properties"]["schema_version"]["const"]
    assert set(document) == set(schema["required"])


@pytest.mark.parametrize(
    "spoil",
    [
        pytest.param(lambda r: r.pop("task_time_s"), id="missing-top-field"),
        pytest.param(lambda r: r["bricks"][0].pop("placement_error_m"), id="missing-brick-field"),
        pytest.param(lambda r: r.__setitem__("task_time_s", math.nan), id="nan-task-time"),
        pytest.param(
            lambda r: r["bricks"][1].__setitem__("placement_error_m", math.nan), id="nan-error"
        ),
        pytest.param(lambda r: r["transitions"][0].__setitem__("t", math.inf), id="inf-time"),
        pytest.param(lambda r: r["bricks"][2].__setitem__("status", "pending"), id="pending"),
        pytest.param(lambda r: r.__setitem__("extra", 1), id="unknown-field"),
        pytest.param(lambda r: r["peak_torque_nm"].pop(), id="five-torques"),
    ],
)
@pytest.mark.slow
def test_a_spoiled_report_fails_validation(with_figures, schema, spoil) -> None:
    _, report = with_figures
    bad = copy.deepcopy(report)
    spoil(bad)
    with pytest.raises(jsonschema.ValidationError):
        validate(bad, schema)


@pytest.mark.slow
def test_a_nan_cannot_reach_report_json(tmp_path: Path, with_figures) -> None:
    _, report = with_figures
    bad = copy.deepcopy(report)
    bad["task_time_s"] = math.nan
    with pytest.raises(ValueError):
        write_json(tmp_path / "report.json", bad)
    assert not (tmp_path / "report.json").exists()
    assert list(tmp_path.iterdir()) == []  # no temporary file left behind either
    with pytest.raises(ValueError, match="NaN"):
        strict_json(json.dumps(bad))


@pytest.mark.slow
def test_the_figures_are_pngs_of_the_stated_size(with_figures) -> None:
    out, _ = with_figures
    # and task.gif, checked in test_animation.py
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["report.json", "task.gif", *FIGURE_SIZES]
    )
    for name, size in FIGURE_SIZES.items():
        assert png_size(out / name) == size, name


# -- clearance on a synthetic log -----------------------------------------------------------


def synthetic_log(arm: Arm, ee: np.ndarray, q: np.ndarray | None = None) -> SimulationLog:
    n = len(ee)
    q = np.tile(arm.description.rest_q, (n, 1)) if q is None else q
    return SimulationLog(
        t=np.arange(n) * 0.02,
        q=q,
        qd=np.zeros((n, 6)),
        q_ref=q.copy(),
        tau=np.zeros((n, 6)),
        saturated=np.zeros((n, 6), dtype=bool),
        ee=np.asarray(ee, dtype=float),
        target_index=np.full(n, -1, dtype=np.int64),
        targets=np.zeros((0, 6)),
        reached_t=np.zeros(0),
    )


def test_clearance_reports_exactly_the_bad_samples(arm: Arm) -> None:
    bricks = [
        Brick("b1", 0.05, 0.0, (0.30, -0.25, 0.025)),
        Brick("b2", 0.05, 0.3, (0.40, -0.25, 0.025)),
        Brick("b3", 0.05, 0.0, (0.32, -0.13, 0.025)),
    ]
    samples = [  # (ee [m], held brick)
        ((0.35, 0.00, 0.200), ""),  # 0 in free space
        ((0.35, 0.00, -0.004), ""),  # 1 below the table by 4 mm
        ((0.40, -0.25, 0.030), ""),  # 2 through resting b2, 20 mm deep
        ((0.30, -0.25, 0.030), ""),  # 3 inside b1, which is being handled
        ((0.30, -0.25, 0.030), "b1"),  # 4 inside b1's old place while holding it
        ((0.38, 0.10, 0.050), ""),  # 5 released here: b1 drops onto the table below
        ((0.38, 0.10, 0.020), ""),  # 6 through b1 where it now rests, 20 mm deep
        ((0.30, -0.25, 0.020), ""),  # 7 where b1 was: empty now
        ((0.32, -0.13, 0.0495), ""),  # 8 0.5 mm into b3: within the 1 mm margin
    ]
    log = synthetic_log(arm, np.array([s[0] for s in samples]))
    held = [s[1] for s in samples]
    handling = [(0.05, 0.07, "b1")]  # covers sample 3 (t = 0.06 s) only
    violations = clearance_violations(log, held, bricks, handling, arm)
    found = [(round(v.t / 0.02), v.what) for v in violations]
    assert found == [(1, "below the table"), (2, "inside brick b2"), (6, "inside brick b1")]
    depths = [v.depth for v in violations]
    np.testing.assert_allclose(depths, [0.004, 0.020, 0.020], rtol=0, atol=1e-12)
    # without the handling window, sample 3 counts too
    unhandled = clearance_violations(log, held, bricks, [], arm)
    assert [round(v.t / 0.02) for v in unhandled] == [1, 2, 3, 6]


def test_joint_limit_violations_count_samples(arm: Arm) -> None:
    description = arm.description
    first, second = np.flatnonzero(description.limited)[:2]  # joints 2 and 3 of the seed
    q = np.tile(description.rest_q, (5, 1))
    q[1, first] = description.upper[first] + 1e-3
    q[3, first] = description.lower[first] - 1e-3
    q[3, second] = description.upper[second] + 1e-3  # a sample counts once, however many
    q[4, 0] = 100.0  # an unlimited joint is never out
    log = synthetic_log(arm, np.zeros((5, 3)), q)
    assert joint_limit_violations(log, description) == 2


# -- exit codes -----------------------------------------------------------------------------


def report_of(base: Report, *bricks: tuple[str, float | None]) -> Report:
    results = tuple(
        BrickResult(f"b{i}", BrickStatus(status), error, 1, "")
        for i, (status, error) in enumerate(bricks)
    )
    return dataclasses.replace(base, bricks=results)


@pytest.mark.parametrize(
    ("bricks", "expected"),
    [
        ((("placed", 0.001), ("placed", 0.9 * REACH)), ExitCode.OK),
        ((("placed", 0.001), ("failed", None)), ExitCode.FAILED),
        ((("placed", 0.001), ("skipped", None)), ExitCode.FAILED),
        ((("placed", 0.001), ("placed", REACH)), ExitCode.FAILED),
        ((("placed", 2 * REACH),), ExitCode.FAILED),
    ],
)
def test_exit_code(bricks, expected: ExitCode, demo_report) -> None:
    assert report_of(demo_report("row"), *bricks).exit_code is expected


def test_a_cancel_request_over_the_bus_sets_down_and_rests(tmp_path: Path) -> None:
    # A second node on the same (local) bus asks the planner to cancel once the robot's clock
    # passes 10 s, while the task is busy with the second brick. The demo must finish
    # cleanly: nothing held, nothing pending, the arm back at rest, exit code 1.
    from pickplace.comm.bus import BusError
    from pickplace.comm.messages import (
        TaskCancelRequest,
        TaskCancelResponse,
        WorldRequest,
        WorldState,
    )
    from pickplace.nodes.system import InProcessSystem
    from pickplace.run.task_run import run_task

    arm = load_arm()
    options = TaskOptions()
    answers: list[TaskCancelResponse] = []
    with InProcessSystem(arm.description) as system:
        robot = system.side.robot

        def cancel_once() -> None:
            if not answers and robot.loop.t > 10.0:
                try:
                    answer = system.bus.request(
                        system.keys.task_cancel, TaskCancelRequest("test"), TaskCancelResponse, 1.0
                    )
                except BusError:
                    return  # the planner is not serving yet
                answers.append(answer)

        system.bus.add_spinner(cancel_once)
        result = run_task(
            system.bus, system.keys, load_pattern("row", arm), arm.description, options
        )
        report = result.to_json()
        world = system.bus.request(system.keys.world, WorldRequest(), WorldState, 1.0)
        plant = robot.loop.plant
        rest_error = np.linalg.norm(
            plant.arm.ee_position(plant.q) - plant.arm.ee_position(arm.description.rest_q)
        )
    assert len(answers) == 1 and answers[0].accepted
    assert report["canceled"] is True
    statuses = [b["status"] for b in report["bricks"]]
    assert statuses[0] == "placed" and "pending" not in statuses
    assert statuses.count("skipped") >= 2  # b3 and b4 never started
    assert world.held == ""  # the brick in hand was set down
    assert rest_error < REACH  # [m] REST reached: the ee within the reach threshold
    assert report["transitions"][-1]["to"] == "finished"
    assert result.exit_code is ExitCode.FAILED


@pytest.mark.zenoh
def test_cli_cancel_needs_an_endpoint_and_reports_no_planner(capsys) -> None:
    assert main(["cancel"]) == 2
    assert "needs --connect" in capsys.readouterr().err
    port = free_port()
    listen = f"tcp/127.0.0.1:{port}"
    assert main(["cancel", "--listen", listen, "--wait", "0.3"]) == 1
    err = capsys.readouterr().err
    assert "no planner of robot 'crane' answered" in err and len(err.strip().splitlines()) == 1


def test_an_output_folder_that_cannot_be_made_is_refused_before_any_motion(capsys) -> None:
    code = main(["demo", "--out", "/proc/pickplace-no-such-folder", "--no-figures"])
    captured = capsys.readouterr()
    assert code == 2
    assert "pattern 'row'" not in captured.out  # refused before the task started
    assert captured.err.count("\n") == 1 and "output folder" in captured.err


def test_speed_paces_the_in_process_robot() -> None:
    # at most `speed` simulated seconds per wall second: a lower bound on wall time
    from pickplace.comm.messages import ActionName, MoveToGoal
    from pickplace.nodes.motion_client import MotionClient
    from pickplace.nodes.system import InProcessSystem

    speed = 8.0
    arm = load_arm()
    with (
        InProcessSystem(arm.description, speed=speed) as system,
        MotionClient(system.bus, system.keys) as client,
    ):
        assert client.wait_for_server(5.0)
        client.acquire_lease()
        t0, wall0 = client.last_state.t, time.monotonic()
        handle = client.send(
            ActionName.MOVE_TO,
            MoveToGoal(tolerance=REACH, timeout=5.0, position=(0.4, 0.1, 0.1)),
        )
        result = client.wait(handle, 10.0)
        simulated = client.last_state.t - t0
        wall = time.monotonic() - wall0
    assert result is not None and result.status.value == "succeeded"
    assert simulated > 1.0  # a real move, long enough to measure the pace
    assert wall >= 0.95 * simulated / speed, (simulated, wall)


def test_the_options_take_a_description_and_refuse_what_is_not_an_option(arm: Arm) -> None:
    assert RobotOptions(description=arm.description).description is arm.description
    with pytest.raises(ConfigError, match=r"arm\.description"):  # an Arm's model data is mutable
        RobotOptions(description=arm)  # type: ignore[arg-type]
    for bad in ({"reference": "smooth"}, {"max_retries": -1}, {"max_retries": 1.5}):
        with pytest.raises(ConfigError):
            TaskOptions(**bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        RobotOptions(speed=0)


@pytest.mark.slow
@pytest.mark.skipif(sys.platform == "win32", reason="POSIX file modes")
def test_every_output_file_is_created_as_the_umask_says(tmp_path: Path) -> None:
    """Written through a temporary file and renamed, every output still gets the mode any
    new file would (0666 less the umask, here 027: 0640), not the temporary file's 0600."""
    from process_helpers import run_cli

    out, recording = tmp_path / "out", tmp_path / "run.mcap"
    done = run_cli("demo", "--out", str(out), "--record", str(recording),
                   preexec_fn=lambda: os.umask(0o027))  # fmt: skip
    assert done.returncode == 0, done.stderr
    files = [*sorted(out.iterdir()), recording]
    assert {p.name for p in files} >= {"report.json", "joints.png", "task.gif", "run.mcap"}
    modes = {p.name: oct(stat.S_IMODE(p.stat().st_mode)) for p in files}
    assert set(modes.values()) == {oct(0o640)}, modes
