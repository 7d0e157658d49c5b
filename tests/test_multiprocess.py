"""Robot and clients in separate processes over Zenoh on 127.0.0.1.

`python -m pickplace robot` runs in a subprocess at 2x real time, listening on a port
chosen free at run time; clients are `pickplace move` subprocesses or a MotionClient in this
process. Every session listens on loopback only (a Zenoh peer given no listen endpoint would
listen on every interface), multicast scouting stays off, and every subprocess is killed at
teardown if it is still running. Readiness is waited for (the robot's start-up line, then its
liveliness token and a joint state), never slept for.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from nodes_helpers import loopback_endpoint, record_results, speed, zenoh_peer
from process_helpers import START_TIMEOUT, Process, spawner

from pickplace.comm.bus import Keys
from pickplace.comm.messages import (
    ActionName,
    ErrorCode,
    Feedback,
    GoalStatus,
    JointState,
    MoveToGoal,
    RestGoal,
)
from pickplace.model.loader import load_arm
from pickplace.model.reference_kind import ReferenceKind
from pickplace.nodes.motion_client import MotionClient

pytestmark = [
    pytest.mark.zenoh,  # every test here starts processes that talk over Zenoh
    pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals"),
]

SPEED = 2.0  # the robot subprocess runs at 2x real time
WAIT = 15.0  # [s] wall, any other wait
FAR = (-0.4, 0.0, 0.05)  # [m] joint 1 turns by pi: ~3.9 s simulated with a smooth reference
KEYS = Keys("crane")


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator[Callable[..., Process]]:
    """spawn(name, *cli_args) starts `python -m pickplace *cli_args`; killed at teardown."""
    with spawner(tmp_path) as start:
        yield start


def start_robot(spawn: Callable[..., Process]) -> tuple[Process, str]:
    """The robot subprocess on a free loopback port, once it says it runs; (it, endpoint)."""
    endpoint = loopback_endpoint()
    robot = spawn("robot", "robot", "--listen", endpoint, "--speed", f"{SPEED:g}")
    robot.wait_for_output("Ctrl-C stops")
    return robot, endpoint


class Observer:
    """A MotionClient in this process connected to the robot; records states and results."""

    def __init__(self, robot_endpoint: str) -> None:
        self.bus = zenoh_peer(loopback_endpoint(), (robot_endpoint,))
        self.results = record_results(self.bus, KEYS)
        self.feedback: list[Feedback] = []
        self.bus.subscribe(KEYS.action("move_to", "feedback"), Feedback, self.feedback.append)
        self.client = MotionClient(self.bus, KEYS)
        self.states: list[JointState] = []
        self.client.add_state_listener(self.states.append)
        self.arm = load_arm()

    def wait(self, predicate: Callable[[], bool], what: str, timeout: float = WAIT) -> None:
        assert self.bus.wait_until(predicate, timeout), f"timed out waiting for {what}"

    def wait_for_robot(self) -> None:
        """The robot's liveliness token and a joint state, within the start-up deadline."""
        assert self.client.wait_for_server(START_TIMEOUT), "the robot never became visible"

    def close(self) -> None:
        self.client.close()
        self.bus.close()

    def __enter__(self) -> Observer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def test_python_dash_m_cli_works() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "pickplace", "--version"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0
    assert done.stdout.startswith("pickplace ")


def test_move_in_one_process_robot_in_another_then_sigint_stops_the_robot(spawn) -> None:
    robot, endpoint = start_robot(spawn)
    with Observer(endpoint) as observer:
        observer.wait_for_robot()
        move = spawn(
            "move",
            *("move", "0.4", "0.1", "0.05"),
            *("--connect", endpoint, "--listen", loopback_endpoint(), "--wait", "20"),
        )
        assert move.popen.wait(timeout=60) == 0, move.errors()
        output = move.output()
        assert "accepted" in output
        assert "result: succeeded" in output
        # the observer saw the same single result on the topic
        results = observer.results[ActionName.MOVE_TO]
        observer.wait(lambda: len(results) >= 1, "the result on the topic")
        assert len(results) == 1
        assert results[0].status is GoalStatus.SUCCEEDED
        assert results[0].goal_id in output
        final = observer.arm.ee_position(np.array(observer.client.last_state.q))
        assert float(np.linalg.norm(final - [0.4, 0.1, 0.05])) < 0.01

    robot.popen.send_signal(signal.SIGINT)
    assert robot.popen.wait(timeout=20) == 0, robot.errors()
    assert "robot stopped" in robot.output()
    assert "Traceback" not in robot.errors()


def test_sigkill_of_the_robot_mid_goal_is_reported_lost_within_2_s(spawn) -> None:
    robot, endpoint = start_robot(spawn)
    with Observer(endpoint) as observer:
        observer.wait_for_robot()
        observer.client.acquire_lease()
        goal = MoveToGoal(0.01, 60.0, ReferenceKind.SMOOTH, position=FAR)
        handle = observer.client.send(ActionName.MOVE_TO, goal)
        assert handle.accepted, handle.reason
        observer.wait(lambda: len(handle.feedback) >= 5, "feedback of the running goal")
        assert handle.result is None

        killed = time.monotonic()
        robot.popen.send_signal(signal.SIGKILL)
        result = observer.client.wait(handle, 5.0)
        detected = time.monotonic() - killed  # an upper bound: wait returns once it is set
        print(f"LOST detected {detected * 1000:.1f} ms after SIGKILL")
        assert result is not None
        assert result.status is GoalStatus.LOST
        assert result.code is ErrorCode.SERVER_LOST
        assert "vanished" in result.message  # the liveliness token went, not the 2 s silence
        assert detected < 2.0
        assert robot.popen.wait(timeout=10) == -signal.SIGKILL


@pytest.mark.slow
def test_sigkill_of_the_client_mid_goal_aborts_it_and_the_robot_holds(spawn) -> None:
    robot, endpoint = start_robot(spawn)
    with Observer(endpoint) as observer:
        observer.wait_for_robot()
        move = spawn(
            "move",
            *("move", *map(str, FAR), "--reference", "smooth", "--timeout", "120"),
            *("--connect", endpoint, "--listen", loopback_endpoint(), "--wait", "20"),
        )
        feedback = observer.feedback
        observer.wait(lambda: bool(feedback), "the client's goal to run", START_TIMEOUT)
        goal_id, t_start = feedback[0].goal_id, feedback[0].t
        # let it get going: 1.5 s simulated into the ~3.9 s move, joint 1 near its top speed
        observer.wait(lambda: feedback[-1].t >= t_start + 1.5, "the move to speed up")
        assert speed(observer.client.last_state) > 0.5

        killed = time.monotonic()
        move.popen.send_signal(signal.SIGKILL)
        results = observer.results[ActionName.MOVE_TO]
        observer.wait(lambda: any(r.goal_id == goal_id for r in results), "the abort")
        detected = time.monotonic() - killed
        n_abort = len(observer.states)  # states up to the abort's arrival here
        print(f"CLIENT_LOST published {detected * 1000:.1f} ms after SIGKILL")
        result = next(r for r in results if r.goal_id == goal_id)
        assert result.status is GoalStatus.ABORTED
        assert result.code is ErrorCode.CLIENT_LOST
        assert detected < 2.0
        assert move.popen.wait(timeout=10) == -signal.SIGKILL

        # the robot holds: speeds decay to ~0 within 2 s simulated, and the ee stays put
        states = observer.states
        t_abort = states[n_abort - 1].t

        def rest_index() -> int | None:
            return next(
                (i for i in range(n_abort - 1, len(states)) if speed(states[i]) < 1e-3), None
            )

        observer.wait(lambda: rest_index() is not None, "the arm to stop", WAIT)
        rest = states[rest_index()]
        assert rest.t - t_abort <= 2.0
        observer.wait(lambda: states[-1].t >= rest.t + 2.0, "2 s of holding")
        p_rest = observer.arm.ee_position(np.array(rest.q))
        drift = max(
            float(np.linalg.norm(observer.arm.ee_position(np.array(s.q)) - p_rest))
            for s in list(states)
            if rest.t <= s.t <= rest.t + 2.0
        )
        assert drift < 0.01
        # and it still serves: the goal slot is free again
        observer.client.acquire_lease()  # the vanished planner's lease went with it
        follow = observer.client.send(ActionName.REST, RestGoal())
        assert follow.accepted, follow.reason

    robot.popen.send_signal(signal.SIGTERM)
    assert robot.popen.wait(timeout=20) == 0, robot.errors()
    assert "robot stopped" in robot.output()


SIGNAL_GAP = 0.005  # [s] wall between two of the signals that follow the first


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_more_signals_during_the_robots_shutdown_do_not_cut_it_short(
    spawn, tmp_path: Path, signum: int
) -> None:
    """Ctrl-C pressed again (or SIGTERM sent again) while the robot shuts down: the shutdown
    runs to its end as if the first had come alone. Exit 0, the code of a robot stopped once
    whose recording finished; the recording closed and named on the last line. The signal
    is sent every 5 ms from the first until the process ends, so one lands in every phase
    of the shutdown, the interpreter's own exit too (where one once killed it: exit -2)."""
    from pickplace.recording.mcap_reading import Ending
    from pickplace.recording.replay import load_recording

    path = tmp_path / "robot.mcap"
    endpoint = loopback_endpoint()
    robot = spawn("robot", "robot", "--listen", endpoint, "--speed", "5", "--record", str(path))
    robot.wait_for_output("Ctrl-C stops")
    deadline = time.monotonic() + WAIT
    while robot.popen.poll() is None:
        assert time.monotonic() < deadline, f"the robot did not stop within {WAIT} s"
        robot.popen.send_signal(signum)
        with contextlib.suppress(subprocess.TimeoutExpired):
            robot.popen.wait(timeout=SIGNAL_GAP)
    assert robot.popen.returncode == 0, (robot.output(), robot.errors())
    assert robot.errors() == ""
    assert robot.output().strip().splitlines()[-1] == f"robot stopped; recorded {path}"
    data = path.read_bytes()
    assert data[:8] == data[-8:] == b"\x89MCAP0\r\n"  # the file's magic at both ends: closed
    assert load_recording(path, load_arm()).ending is Ending.FINISHED
