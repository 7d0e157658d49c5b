"""Fault injection against real processes over Zenoh on 127.0.0.1: losing the robot is an
outcome (report written, exit 1, the reason per brick), a robot back as the same instance
lets the task finish, a restarted one ends it as `robot restarted`.

`python -m pickplace robot` and `python -m pickplace demo --connect ...` run as subprocesses
on free loopback ports; faults are real signals (SIGKILL, SIGSTOP/SIGCONT). Every wait is on
a condition with a deadline (the demo's progress lines, its exit), never a bare sleep for
synchronisation; the SIGSTOP pause itself is the fault being injected, measured by the
clock. Every process is killed at teardown.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from importlib import resources
from pathlib import Path

import jsonschema
import pytest
from nodes_helpers import loopback_endpoint, record_results, zenoh_peer
from process_helpers import Process, spawner

from pickplace.comm.bus import Keys
from pickplace.comm.messages import ErrorCode, JointState, WorldRequest, WorldState
from pickplace.errors import RobotInUseError
from pickplace.nodes.lease import LEASE_TERM
from pickplace.nodes.motion_client import MotionClient

pytestmark = [
    pytest.mark.zenoh,
    pytest.mark.slow,
    pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals"),
]

ROBOT_SPEED = 5.0  # the `row` task (25 s simulated) takes ~5 s wall: time to inject a fault
DEMO_TIMEOUT = 180.0  # [s] wall, for a demo to end whatever happens
ZENOH_LEASE = 10.0  # [s] Zenoh's default: a peer silent this long has its session closed


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator[Callable[..., Process]]:
    """spawn(name, *cli_args) starts `python -m pickplace *cli_args`; killed at teardown."""
    with spawner(tmp_path) as start:
        yield start


def start_robot(spawn: Callable[..., Process], endpoint: str, name: str = "robot") -> Process:
    robot = spawn(name, "robot", "--listen", endpoint, "--speed", f"{ROBOT_SPEED:g}")
    robot.wait_for_output("Ctrl-C stops")
    return robot


def start_demo(
    spawn: Callable[..., Process], endpoint: str, out: Path, reconnect: float
) -> Process:
    return spawn(
        "demo",
        *("demo", "--connect", endpoint, "--no-figures", "--out", str(out)),
        *("--reconnect", f"{reconnect:g}"),
    )


def finish(demo: Process) -> tuple[int, dict]:
    """Wait for the demo to exit; its exit code and report.json, checked against its schema."""
    code = demo.popen.wait(timeout=DEMO_TIMEOUT)
    assert "Traceback" not in demo.errors(), demo.errors()
    report_path = Path(demo.stdout.parent) / "out" / "report.json"
    assert report_path.exists(), f"no report.json: {demo.output()} {demo.errors()}"
    report = json.loads(report_path.read_text())
    schema_text = (resources.files("pickplace.run") / "data" / "report.schema.json").read_text()
    jsonschema.Draft202012Validator(json.loads(schema_text)).validate(report)
    return code, report


def test_robot_killed_mid_demo_is_reported_lost_per_brick(spawn, tmp_path: Path) -> None:
    endpoint = loopback_endpoint()
    robot = start_robot(spawn, endpoint)
    demo = start_demo(spawn, endpoint, tmp_path / "out", reconnect=1.0)
    demo.wait_for_output("brick 2 of 4")  # b1 is placed, b2 is being handled
    robot.popen.send_signal(signal.SIGKILL)
    killed = time.monotonic()
    code, report = finish(demo)
    waited = time.monotonic() - killed
    assert code == 1
    statuses = {b["name"]: (b["status"], b["reason"]) for b in report["bricks"]}
    assert statuses["b1"][0] == "placed"
    # measured in the world the robot reported after placing it, before it was killed
    assert 0 <= report["bricks"][0]["placement_error_m"] < 0.01
    assert statuses["b2"][0] == "failed" and statuses["b2"][1].startswith("robot lost")
    for name in ("b3", "b4"):
        assert statuses[name] == ("skipped", statuses[name][1])
        assert statuses[name][1].startswith("robot lost")
    # it waited for the robot (bounded back-off over the 1 s window plus the 2 s silence
    # that may come first), instead of burning its retries in milliseconds
    assert 1.0 <= waited < 30.0
    assert "task ended early: robot lost" in demo.output()


@pytest.mark.parametrize("fault", ["killed", "stopped"])
def test_a_robot_lost_while_the_demo_takes_it_is_a_fault_not_bad_input(
    spawn, tmp_path: Path, fault: str
) -> None:
    """The robot goes the moment it grants the demo its lease, before the bricks are set
    up. Killed: the demo waits out `--reconnect`, every brick is skipped `robot lost`,
    report.json is written, exit 1 (not 2: nothing the user gave was wrong). Stopped past
    the world request's 5 s deadline (the demo says the robot is gone) and continued within
    the 10 s window: the demo takes it again and the whole task runs."""
    endpoint = loopback_endpoint()
    robot = start_robot(spawn, endpoint)
    keys = Keys("crane")
    taken = threading.Event()

    def on_token(key: str, alive: bool) -> None:  # the demo's lease-holder token is up
        if alive and not taken.is_set():
            taken.set()
            robot.popen.send_signal(signal.SIGKILL if fault == "killed" else signal.SIGSTOP)

    with zenoh_peer(loopback_endpoint(), (endpoint,)) as bus:
        watch = bus.watch_tokens(keys.lease_holders, on_token)
        demo = start_demo(spawn, endpoint, tmp_path / "out", reconnect=10.0)
        assert taken.wait(60.0), "the demo never took the lease"
        watch.close()
    if fault == "killed":
        code, report = finish(demo)
        assert code == 1, demo.errors()
        assert [(b["status"], b["reason"]) for b in report["bricks"]] == [
            ("skipped", "robot lost")
        ] * 4
        assert any("while being taken" in line for line in report["interruptions"])
        assert "task ended early: robot lost" in demo.output()
        return
    demo.wait_for_output("robot gone while being taken")  # its world request timed out
    robot.popen.send_signal(signal.SIGCONT)
    code, report = finish(demo)
    assert code == 0, (demo.output(), demo.errors())
    assert [b["status"] for b in report["bricks"]] == ["placed"] * 4
    assert any("while being taken" in line for line in report["interruptions"])
    assert "robot back: taken, the task begins" in report["interruptions"]


def test_robot_restarted_within_the_window_is_robot_restarted(spawn, tmp_path: Path) -> None:
    endpoint = loopback_endpoint()
    robot = start_robot(spawn, endpoint)
    demo = start_demo(spawn, endpoint, tmp_path / "out", reconnect=30.0)
    demo.wait_for_output("brick 2 of 4")
    robot.popen.send_signal(signal.SIGKILL)
    robot.popen.wait(timeout=10.0)
    start_robot(spawn, endpoint, name="robot2")  # same endpoint: a new instance, empty world
    code, report = finish(demo)
    assert code == 1
    reasons = {b["name"]: b["reason"] for b in report["bricks"] if b["status"] != "placed"}
    assert "b2" in reasons and "b4" in reasons
    assert all(reason.startswith("robot restarted") for reason in reasons.values()), reasons
    assert "as a new instance: restarted" in demo.output()
    # the task's time is the first robot's, not the restarted one's clock from zero
    assert report["task_time_s"] > 5.0


def test_robot_stopped_and_continued_within_the_window_finishes(spawn, tmp_path: Path) -> None:
    endpoint = loopback_endpoint()
    robot = start_robot(spawn, endpoint)
    demo = start_demo(spawn, endpoint, tmp_path / "out", reconnect=20.0)
    demo.wait_for_output("brick 2 of 4")
    robot.popen.send_signal(signal.SIGSTOP)
    # the fault: the robot frozen past the client's 2 s silence timeout (its goal ends LOST)
    # but within Zenoh's 10 s lease (the session survives); the demo keeps running. It is
    # continued once the demo says it is gone: a fixed pause leaves a busy demo, woken late,
    # too short a window to see the silence
    demo.wait_for_output("robot gone: waiting up to 20 s", timeout=ZENOH_LEASE - 2.0)
    assert demo.popen.poll() is None, demo.errors()
    robot.popen.send_signal(signal.SIGCONT)
    code, report = finish(demo)
    assert code == 0, (demo.output(), report["bricks"])
    assert all(b["status"] == "placed" for b in report["bricks"])
    # it did lose the robot, and took it up again
    output = demo.output()
    assert "robot gone: waiting up to 20 s" in output
    assert "as the same instance: resuming" in output
    # and the report says so too
    assert any("as the same instance: resuming" in line for line in report["interruptions"])


def test_planner_stopped_past_the_liveness_timeout_robot_aborts_planner_recovers(
    spawn, tmp_path: Path
) -> None:
    """SIGSTOP of the planner past its Zenoh lease (set to 1 s in its config, so that a goal
    is still running when it expires): the robot drops the planner's liveliness token or its
    lease's 3 s term passes, whichever comes first; the motion server aborts the running goal
    (CLIENT_LOST or LEASE_ENDED) and holds the arm; after SIGCONT the
    planner reconnects, finds its goal aborted, retries the phase and ends with a report."""
    endpoint = loopback_endpoint()
    # half real time: the PLACE's first move (~1.5 s simulated) lasts ~3 s, so the 1 s
    # lease expires while it runs even on a loaded machine
    spawn_robot = spawn("robot", "robot", "--listen", endpoint, "--speed", "0.5")
    spawn_robot.wait_for_output("Ctrl-C stops")
    config = tmp_path / "planner.json5"
    config.write_text('{ mode: "peer", transport: { link: { tx: { lease: 1000 } } } }\n')
    # one brick (row's first): the half-speed run stays short, the stop still hits a move
    pattern = tmp_path / "one.toml"
    pattern.write_text(
        'name = "one"\nbrick_size = 0.05\n[[brick]]\nname = "b1"\n'
        "from = [0.30, -0.25, 0.025, 0.0]\nto = [0.38, 0.06, 0.025, 0.0]\n"
    )
    with zenoh_peer(loopback_endpoint(), (endpoint,)) as observer:
        results = record_results(observer, Keys("crane"))
        states: list[JointState] = []
        observer.subscribe(Keys("crane").joint_state, JointState, states.append)
        demo = spawn(
            "demo",
            *("demo", "--connect", endpoint, "--listen", loopback_endpoint()),
            *("--zenoh-config", str(config), "--no-figures", "--out", str(tmp_path / "out")),
            *("--pattern", str(pattern)),
            *("--reconnect", "20"),
        )
        demo.wait_for_output("PICK -> PLACE    brick 1 of 1")  # a long move starts now
        demo.popen.send_signal(signal.SIGSTOP)

        def aborted() -> bool:  # its token vanished, or its lease's term passed first
            ended = (ErrorCode.CLIENT_LOST, ErrorCode.LEASE_ENDED)
            return any(r.code in ended for rs in results.values() for r in rs)

        assert observer.wait_until(aborted, 30.0), "the robot never aborted the lost goal"

        def holding() -> bool:  # braked to a stop and staying there
            recent = states[-10:]
            return len(recent) == 10 and all(max(map(abs, x.qd)) < 1e-3 for x in recent)

        assert observer.wait_until(holding, 30.0), "the robot did not brake and hold"
        demo.popen.send_signal(signal.SIGCONT)
        code, report = finish(demo)
    # nobody took the robot meanwhile: it recovered, its one brick placed
    assert code == 0, (demo.output(), demo.errors(), report)
    assert [b["status"] for b in report["bricks"]] == ["placed"], report["bricks"]
    assert report["interruptions"], report  # and the report says it was interrupted


@pytest.mark.parametrize("meanwhile", ["nobody", "another holds it", "another had it"])
def test_a_planner_stopped_past_its_lease_term(spawn, tmp_path: Path, meanwhile: str) -> None:
    """SIGSTOP of the demo past the lease's 3 s term, within Zenoh's 10 s session lease: the
    robot ends its lease and aborts its goal (LEASE_ENDED). After SIGCONT the demo takes the
    lease again and finishes if nobody had the robot meanwhile; if another planner holds it,
    or held it and gave it back (the bricks may have moved), every unplaced brick ends with
    the reason, and the one the robot still carries says so; exit 1. `interruptions` says
    what happened either way. Stopped while carrying b2, on its way to place it."""
    endpoint = loopback_endpoint()
    start_robot(spawn, endpoint)
    demo = start_demo(spawn, endpoint, tmp_path / "out", reconnect=5.0)
    demo.wait_for_output("PICK -> PLACE    brick 2 of 4 (b2)")
    demo.popen.send_signal(signal.SIGSTOP)
    keys = Keys("crane")
    with zenoh_peer(loopback_endpoint(), (endpoint,)) as bus, MotionClient(bus, keys) as other:
        assert other.wait_for_server(30.0)
        deadline = time.monotonic() + LEASE_TERM + 30.0
        if meanwhile == "nobody":  # wait until the robot shows no lease holder
            while bus.live_tokens(keys.lease_holders, 5.0):
                assert time.monotonic() < deadline, "the stopped planner kept its lease"
                time.sleep(0.2)
        else:
            while True:  # the stopped demo's lease ends one term after its last renewal
                try:
                    other.acquire_lease()
                    break
                except RobotInUseError:
                    assert time.monotonic() < deadline, "the stopped planner kept its lease"
                    time.sleep(0.2)
            if meanwhile == "another had it":
                other.release_lease()
        # the robot aborted the stopped planner's goal and holds on to what it carries
        world = bus.request(keys.world, WorldRequest(), WorldState, 10.0)
        assert world.held == "b2", world
        demo.popen.send_signal(signal.SIGCONT)
        code, report = finish(demo)
    unplaced = [b for b in report["bricks"] if b["status"] != "placed"]
    assert report["canceled"] is False  # nobody canceled it
    if meanwhile == "nobody":
        assert code == 0, (demo.output(), report["bricks"])
        assert not unplaced
        resumed = "the lease ended while this planner was away; nobody took it: resuming"
        assert resumed in report["interruptions"]
        assert all(b["attempts"] == 1 for b in report["bricks"])  # no retry spent on it
        return
    assert code == 1
    assert unplaced
    # another holds it: told by the refusal of its next goal, or, if the aborted goal is
    # what it finds first on waking, when it asks for the lease again
    whys = (
        (
            f"lease lost: robot in use by {other.client_id}",
            f"lease lost while away: robot in use by {other.client_id}",
        )
        if meanwhile == "another holds it"
        else ("lease lost while away: another planner had the robot meanwhile",)
    )
    (why,) = {w for w in whys for b in unplaced if b["reason"].startswith(w)}
    for brick in unplaced:
        assert brick["reason"].startswith(why), brick
    (b2,) = (b for b in report["bricks"] if b["name"] == "b2")
    assert b2["status"] == "failed" and b2["reason"].endswith("; the robot still holds it"), b2
    assert all("holds" not in b["reason"] for b in unplaced if b["name"] != "b2")
    assert why in report["interruptions"]
    assert f"task ended early: {why}" in demo.output()


def test_a_robot_restarted_while_the_planner_was_stopped_is_not_taken_for_the_same(
    spawn, tmp_path: Path
) -> None:
    """The demo is stopped; meanwhile its robot is killed and another starts on the same
    endpoint. After SIGCONT the demo may first read states the dead robot sent before it
    died; the lease it asks for again names the new robot run, so the task ends `robot
    restarted` and no brick it was handling is reported placed."""
    endpoint = loopback_endpoint()
    robot = start_robot(spawn, endpoint)
    demo = start_demo(spawn, endpoint, tmp_path / "out", reconnect=10.0)
    demo.wait_for_output("brick 2 of 4")
    demo.popen.send_signal(signal.SIGSTOP)
    robot.popen.send_signal(signal.SIGKILL)
    robot.popen.wait(timeout=10.0)
    start_robot(spawn, endpoint, name="robot2")
    demo.popen.send_signal(signal.SIGCONT)
    code, report = finish(demo)
    assert code == 1
    statuses = {b["name"]: b for b in report["bricks"]}
    assert statuses["b1"]["status"] == "placed"
    for name in ("b2", "b3", "b4"):
        assert statuses[name]["status"] != "placed", statuses[name]
        assert statuses[name]["reason"].startswith("robot restarted"), statuses[name]
    assert any("new instance: restarted" in line for line in report["interruptions"])
