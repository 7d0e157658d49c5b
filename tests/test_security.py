"""Mutual TLS and access control against a real robot process on 127.0.0.1.

One robot subprocess (`pickplace robot --tls`, 5x real time) serves the whole module. Each
attack is made the way a hostile peer would make it, by a raw zenoh-python session or the
CLI with the wrong certificates; afterwards a raw observer session checks that the arm did
not move: the controller's reference q_ref is exactly what it was, and q is within 1e-3 rad.
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zenoh
from nodes_helpers import free_port
from process_helpers import START_TIMEOUT, run_cli, spawner
from security_helpers import (
    WAIT,
    KeySets,
    StateWatch,
    make_key_sets,
    raw_config,
    wait_for_peers,
)

from pickplace.comm.bus import Keys
from pickplace.comm.codec import decode, encode
from pickplace.comm.messages import (
    GoalRequest,
    JointCommand,
    JointState,
    MoveToGoal,
    ReferenceMode,
    TaskCancelRequest,
)
from pickplace.model.loader import load_arm, load_description
from pickplace.model.reference_kind import ReferenceKind

pytestmark = pytest.mark.zenoh

KEYS = Keys("crane")
NO_LINK_WINDOW = 2.0  # [s] wall a refused peer is given to (not) get a link
STATES_AFTER = 50  # joint states (1 s simulated) watched after an attack
MOVE_TOLERANCE = (
    0.01  # [rad] "did not move": q within this (it may still settle); attacks aim 1 rad away
)


@dataclass
class Robot:
    endpoint: str
    keys: KeySets


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Robot]:
    root = tmp_path_factory.mktemp("tls")
    keys = make_key_sets(root / "keys")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    with spawner(root) as spawn:
        process = spawn(
            "robot",
            # 5x real time: a pyramid demo (~45 s simulated) runs ~9 s, time to cancel it
            *("robot", "--listen", endpoint, "--tls", str(keys.good), "--speed", "5"),
        )
        process.wait_for_output("Ctrl-C stops")
        yield Robot(endpoint, keys)
        assert "Traceback" not in process.errors()


@pytest.fixture
def watch(robot: Robot) -> Iterator[StateWatch]:
    """A raw observer session (observer certificate) on the robot's joint states."""
    config = raw_config(robot.endpoint, robot.keys.good / "ca.crt", (robot.keys.good, "observer"))
    session = zenoh.open(config)
    state_watch = StateWatch(session)
    session.declare_subscriber(KEYS.joint_state, state_watch.on_sample)
    try:
        assert state_watch.wait_for(1, START_TIMEOUT), "the observer got no joint state"
        yield state_watch
    finally:
        session.close()


def _latest(watch: StateWatch) -> JointState:
    with watch.changed:
        data = watch.payloads[-1]
    return decode(data, JointState)


def _assert_held_still(watch: StateWatch, before: JointState) -> None:
    """STATES_AFTER more states arrive, and the arm neither moved nor got a new reference."""
    assert watch.wait_for(len(watch.payloads) + STATES_AFTER), "the robot stopped publishing"
    after = _latest(watch)
    assert after.t > before.t
    assert after.q_ref == before.q_ref
    assert float(np.max(np.abs(np.subtract(after.q, before.q)))) < MOVE_TOLERANCE


def _hostile_command() -> bytes:
    """A well-formed MOVE that would swing joint 1 by 1 rad."""
    q = np.array(load_description().rest_q, dtype=float)
    q[0] += 1.0
    return encode(JointCommand(ReferenceMode.MOVE, ReferenceKind.STEP, tuple(q.tolist())))


def _goal() -> bytes:
    goal = MoveToGoal(0.01, 10.0, ReferenceKind.STEP, position=(0.3, -0.25, 0.2))
    return encode(GoalRequest(uuid.uuid4().hex, uuid.uuid4().hex, goal))


def _forged_state() -> bytes:
    """A joint state from the far future, as if 1e9 s had passed."""
    zeros = (0.0,) * 6
    return encode(JointState(1e9, zeros, zeros, zeros, zeros, (False,) * 6))


def _attack(session: zenoh.Session) -> list[zenoh.Reply]:
    """Put a joint command and a forged state, send a goal; the replies that came back."""
    session.put(KEYS.joint_command, _hostile_command())
    session.put(KEYS.joint_state, _forged_state())
    return [
        reply
        for reply in session.get(KEYS.action("move_to", "send_goal"), payload=_goal(), timeout=2)
        if reply.ok is not None
    ]


def test_the_operator_moves_the_arm_over_tls(robot: Robot, watch: StateWatch) -> None:
    done = run_cli(
        *("move", "0.35", "0.05", "0.2", "--connect", robot.endpoint),
        *("--tls", str(robot.keys.good), "--wait", str(START_TIMEOUT)),
    )
    assert done.returncode == 0, done.stderr
    assert "result: succeeded" in done.stdout
    # the observer's own stream shows the arm there

    ee = load_arm().ee_position(np.array(_latest(watch).q))
    assert float(np.linalg.norm(ee - [0.35, 0.05, 0.2])) < 0.02


def test_the_observer_receives_joint_states(watch: StateWatch) -> None:
    start = len(watch.payloads)
    assert watch.wait_for(start + 20)
    states = [decode(p, JointState) for p in watch.payloads[start : start + 20]]
    times = [s.t for s in states]
    assert times == sorted(times)
    assert times[-1] > times[0]


@pytest.mark.parametrize(
    "wrong",
    ["no certificate", "another authority", "expired certificate", "plain tcp"],
)
def test_a_peer_the_robot_does_not_trust_gets_no_link_and_moves_nothing(
    robot: Robot, watch: StateWatch, wrong: str
) -> None:
    before = _latest(watch)
    port = robot.endpoint.rsplit(":", 1)[1]
    good, keys = robot.keys.good, robot.keys
    config = {
        # trusts the robot but has no certificate of its own
        "no certificate": raw_config(robot.endpoint, good / "ca.crt"),
        "another authority": raw_config(
            robot.endpoint, keys.other / "ca.crt", (keys.other, "operator")
        ),
        # trusts the robot's authority, holds its certificate, but that expired
        "expired certificate": raw_config(
            robot.endpoint, keys.expired / "ca.crt", (keys.expired, "operator")
        ),
        "plain tcp": raw_config(f"tcp/127.0.0.1:{port}"),
    }[wrong]
    session = zenoh.open(config)  # Zenoh opens the session whatever the handshake did
    try:
        assert not wait_for_peers(session, NO_LINK_WINDOW)
        assert _attack(session) == []
    finally:
        session.close()
    _assert_held_still(watch, before)


@pytest.mark.parametrize("wrong", ["another authority", "expired certificate"])
def test_a_client_with_a_wrong_certificate_exits_2_saying_the_handshake_failed(
    robot: Robot, watch: StateWatch, wrong: str
) -> None:
    before = _latest(watch)
    folder = robot.keys.other if wrong == "another authority" else robot.keys.expired
    done = run_cli(
        *("move", "0.3", "-0.25", "0.2", "--connect", robot.endpoint),
        *("--tls", str(folder), "--wait", "3"),
        timeout=30.0,
    )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    if wrong == "another authority":  # our trust store refuses the robot's certificate first
        assert f"has a certificate {folder / 'ca.crt'} does not trust" in lines[0]
    else:  # the robot refuses our expired one
        assert f"the robot at {robot.endpoint} does not trust {folder / 'operator.crt'}" in lines[0]
    assert "Traceback" not in done.stderr
    _assert_held_still(watch, before)


def test_a_client_that_does_not_trust_the_robot_exits_2(
    robot: Robot, watch: StateWatch, tmp_path: Path
) -> None:
    # the client's own pair is one the robot trusts; its trust store is another authority
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    (mixed / "ca.crt").write_bytes((robot.keys.other / "ca.crt").read_bytes())
    for suffix in ("crt", "key"):
        target = mixed / f"operator.{suffix}"
        target.write_bytes((robot.keys.good / f"operator.{suffix}").read_bytes())
        target.chmod(0o600)
    done = run_cli(
        *("move", "0.3", "-0.25", "0.2", "--connect", robot.endpoint),
        *("--tls", str(mixed), "--wait", "3"),
        timeout=30.0,
    )
    assert done.returncode == 2
    assert f"has a certificate {mixed / 'ca.crt'} does not trust" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_a_tls_client_aimed_at_a_plain_tcp_robot_says_so_and_exits_2(
    robot: Robot, tmp_path: Path
) -> None:
    port = free_port()
    with spawner(tmp_path) as spawn:
        plain = spawn("plain", "robot", "--listen", f"tcp/127.0.0.1:{port}", "--name", "plain")
        plain.wait_for_output("Ctrl-C stops")
        done = run_cli(
            *("status", "--name", "plain", "--connect", f"tls/127.0.0.1:{port}"),
            *("--tls", str(robot.keys.good), "--wait", "2"),
            timeout=30.0,
        )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert f"tls/127.0.0.1:{port} does not answer a TLS handshake" in lines[0]
    assert "running without --tls" in lines[0]


def test_a_plain_client_aimed_at_a_tls_robot_is_told_to_use_tls(robot: Robot) -> None:
    plain = robot.endpoint.replace("tls/", "tcp/", 1)
    done = run_cli("status", "--connect", plain, "--wait", "1", timeout=30.0)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert f"{plain} speaks TLS: connect with tls/HOST:PORT and --tls DIR" in lines[0]


def test_a_tls_endpoint_without_tls_is_bad_input() -> None:
    done = run_cli("move", "0.3", "0", "0.2", "--connect", "tls/127.0.0.1:7447")
    assert done.returncode == 2
    assert done.stderr.strip() == (
        "pickplace: error: tls/127.0.0.1:7447 needs --tls DIR (a key set made by pickplace "
        "keys init)"
    )


def test_the_observer_identity_may_not_command(robot: Robot, watch: StateWatch) -> None:
    before = _latest(watch)
    good = robot.keys.good
    session = zenoh.open(raw_config(robot.endpoint, good / "ca.crt", (good, "observer")))
    try:
        assert wait_for_peers(session, WAIT)  # trusted: it has a link ...
        assert _attack(session) == []  # ... but no goal answered, no command taken
    finally:
        session.close()
    done = run_cli(
        *("move", "0.3", "-0.25", "0.2", "--connect", robot.endpoint),
        *("--tls", str(good), "--identity", "observer", "--wait", str(START_TIMEOUT)),
    )
    assert done.returncode == 2
    assert "refused the goal from identity 'observer'" in done.stderr
    _assert_held_still(watch, before)


def test_the_operator_identity_may_not_bypass_the_actions(robot: Robot, watch: StateWatch) -> None:
    before = _latest(watch)
    good = robot.keys.good
    session = zenoh.open(raw_config(robot.endpoint, good / "ca.crt", (good, "operator")))
    try:
        assert wait_for_peers(session, WAIT)
        session.put(KEYS.joint_command, _hostile_command())
        session.put(KEYS.joint_state, _forged_state())
        session.put(KEYS.grip_command, json.dumps({"seq": 99, "action": "close"}).encode())
    finally:
        session.close()
    _assert_held_still(watch, before)


@pytest.mark.slow
def test_a_demo_over_tls_is_canceled_by_the_operator_not_the_observer(
    robot: Robot, tmp_path: Path
) -> None:
    good = str(robot.keys.good)
    planner = f"tls/127.0.0.1:{free_port()}"
    with spawner(tmp_path) as spawn:
        demo = spawn(
            "demo",
            *("demo", "--pattern", "pyramid", "--no-figures", "--out", str(tmp_path / "out")),
            *("--connect", robot.endpoint, "--listen", planner, "--tls", good),
        )
        demo.wait_for_output("SELECT -> PICK")
        refused = run_cli(
            *("cancel", "--connect", planner, "--tls", good, "--identity", "observer"),
            *("--wait", "2"),
        )
        assert refused.returncode == 2  # refused up front, naming the identity it needs
        assert "pickplace cancel needs --identity operator" in refused.stderr
        # and the planner's access control refuses the observer's cancel request itself
        session = zenoh.open(
            raw_config(planner, robot.keys.good / "ca.crt", (robot.keys.good, "observer"))
        )
        try:
            request = encode(TaskCancelRequest("observer"))
            assert [
                r for r in session.get(KEYS.task_cancel, payload=request, timeout=2) if r.ok
            ] == []
        finally:
            session.close()
        assert demo.popen.poll() is None  # the task runs on
        done = run_cli("cancel", "--connect", planner, "--tls", good, "--wait", "5")
        assert done.returncode == 0, done.stderr
        assert "canceled" in done.stdout
        assert demo.popen.wait(timeout=WAIT + START_TIMEOUT) == 1
        report = json.loads((tmp_path / "out" / "report.json").read_text())
        assert report["canceled"] is True


def test_the_observer_runs_status(robot: Robot) -> None:
    done = run_cli(
        *("status", "--connect", robot.endpoint, "--tls", str(robot.keys.good)),
        *("--identity", "observer", "--wait", str(START_TIMEOUT)),
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0] == f"robot 'crane' at {robot.endpoint}"
    q_line = next(line for line in lines if "q [rad] = " in line)
    assert len(q_line.split("=", 1)[1].split(",")) == 6
    assert "  lease: free" in lines


@pytest.mark.slow
@pytest.mark.parametrize("command", ["demo", "status"])
def test_demo_and_status_with_a_wrong_certificate_exit_2_naming_the_handshake(
    robot: Robot, tmp_path: Path, command: str
) -> None:
    extra = ["--no-figures", "--out", str(tmp_path / "out")] if command == "demo" else []
    done = run_cli(
        command,
        *("--connect", robot.endpoint, "--tls", str(robot.keys.other), *extra),
        timeout=60.0,
    )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert f"has a certificate {robot.keys.other / 'ca.crt'} does not trust" in lines[0]
    assert not (tmp_path / "out" / "report.json").exists()
