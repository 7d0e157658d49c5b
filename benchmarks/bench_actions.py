"""Action round trips and joint-state throughput, over Zenoh on loopback and in process.

Run it with `.venv/bin/python benchmarks/bench_actions.py` (about 30-40 s); the exit status
is 1 when the target below fails. It measures:

1. Round trips of the motion server's MoveTo action, p50 / p99 / max in milliseconds:
   - goal -> accepted: `MotionClient.send` until the GoalResponse is back;
   - cancel -> answered: `MotionClient.cancel` on a running goal;
   - goal -> result of a zero-length move (a MoveTo to where the ee already is, which
     succeeds on the next joint state);
   - get_result -> answered for a goal id the server never saw, taken in turns with
     zero-length goals: the request floor (the same path through Zenoh, the robot's network
     boundary and the server's lock, without admission or planning): what any request
     costs on this machine at its present load, beside which the goal's figures can be read.
   Over Zenoh the robot side runs in its own process (`pickplace robot --listen
   tcp/127.0.0.1:PORT --speed 10`, PORT free at run time); in process it is a `LocalBus`
   (`InProcessSystem`), where the robot ticks whenever the client waits.
2. Joint-state messages per second seen by a Zenoh subscriber (50 Hz x 10 = 500/s
   expected) and the robot's achieved simulated-to-wall time ratio.
3. The same round trips over mutual TLS (`--tls`, a key set made by `create_key_set` in a
   temporary folder, the client as `operator`, the robot's access control on), in the same
   run, and the TLS-to-plain ratio of each figure.
4. The targets: goal acceptance p99 <= 2 ms over Zenoh on loopback (rclcpp's own
   benchmark reports about 0.6 ms for acceptance alone), and over TLS a goal acceptance p99
   within 1.5x of plain TCP's; PASS or FAIL each.

Fixed repeat counts and no randomness (goal ids are UUIDs but play no part in the timing);
the numbers themselves depend on the machine and its load. Zero-length goals and the
cancel targets use the tool-down orientation that matches the arm's current wrist, so the
arm stays put: a settling move at the start turns the wrist tool-down once.
"""

from __future__ import annotations

import contextlib
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path

import numpy as np
from common import free_port, timed

from pickplace.comm.bus import Bus, Keys
from pickplace.comm.certificates import create_key_set
from pickplace.comm.messages import (
    ActionName,
    CancelCode,
    GoalStatus,
    JointState,
    MoveToGoal,
    as_vector,
)
from pickplace.comm.security import Identity, TlsOptions
from pickplace.comm.zenoh_bus import ZenohBus, ZenohOptions
from pickplace.model.arm import Arm
from pickplace.model.loader import load_arm
from pickplace.nodes.motion_client import MotionClient
from pickplace.nodes.system import DEFAULT_ROBOT_NAME, InProcessSystem

SPEED = 10.0  # robot process: simulated seconds per wall second
WARMUP = 30  # round trips of each kind run first and thrown away
SAMPLES = 1000  # round trips of each kind measured (p99 = the 10th slowest)
RATE_SECONDS = 3.0  # [s] wall time the joint-state subscriber counts messages
READY_TIMEOUT = 30.0  # [s] wall deadline for the robot process to appear
RESULT_TIMEOUT = 5.0  # [s] wall deadline for one goal's result
GOAL_TIMEOUT = 5.0  # [s] simulated timeout of every goal (none should reach it)
CANCEL_OFFSET = 0.05  # [m] the goals to cancel aim this far above / below the start
TARGET_P99_MS = 2.0  # goal acceptance p99 over Zenoh on loopback
TARGET_TLS_RATIO = 1.5  # goal acceptance p99 over TLS / over plain TCP
RCLCPP_ACCEPT_MS = 0.6  # rclcpp's own benchmark, acceptance alone (for reference)
TURNS = "goal -> accepted, in turns"  # with the floor below
FLOOR = "get_result -> answered"  # unknown goal id: the request floor


@dataclass(frozen=True)
class Stats:
    """Order statistics of one metric, in milliseconds (nearest-rank percentiles)."""

    n: int
    p50: float
    p99: float
    max: float
    mean: float

    @classmethod
    def of(cls, seconds: list[float]) -> Stats:
        ms = sorted(s * 1e3 for s in seconds)

        def rank(p: float) -> float:
            return ms[max(0, math.ceil(p / 100.0 * len(ms)) - 1)]

        return cls(len(ms), rank(50), rank(99), ms[-1], sum(ms) / len(ms))


class Pose:
    """Tool-down MoveTo goals near where the arm is now (client-side FK of the last state)."""

    def __init__(self, client: MotionClient, arm: Arm) -> None:
        self.client = client
        self.arm = arm
        self.tolerance = arm.description.reach_threshold

    def now(self) -> tuple[np.ndarray, float]:
        """[m] ee position and [rad] tool yaw (as if tool-down) at the last joint state."""
        state = self.client.last_state
        assert state is not None
        T = self.arm.fk(np.array(state.q))
        return T[:3, 3].copy(), math.atan2(T[1, 0], T[0, 0])

    def goal(self, position: np.ndarray, yaw: float) -> MoveToGoal:
        return MoveToGoal(
            tolerance=self.tolerance,
            timeout=GOAL_TIMEOUT,
            position=as_vector(position, 3),
            yaw=yaw,
        )

    def here(self) -> MoveToGoal:
        """A zero-length move: to where the ee is, with the wrist as it is."""
        return self.goal(*self.now())


def settle(bus: Bus, client: MotionClient, timeout: float) -> None:
    """Wait until the arm has (nearly) stopped; on a LocalBus this ticks the robot."""

    def still() -> bool:
        state = client.last_state
        return state is not None and max(abs(v) for v in state.qd) < 1e-3

    if not bus.wait_until(still, timeout):
        raise RuntimeError(f"the arm did not come to rest within {timeout:g} s")


def prepare(bus: Bus, client: MotionClient, pose: Pose) -> None:
    """Turn the wrist tool-down once (success is by position, so it succeeds at once)."""
    position, _ = pose.now()
    handle = client.send(ActionName.MOVE_TO, pose.goal(position, 0.0))
    if not handle.accepted:
        raise RuntimeError(f"settling goal rejected ({handle.code.value}): {handle.reason}")
    client.wait(handle, RESULT_TIMEOUT)
    settle(bus, client, 10.0)


def zero_length_round_trips(
    client: MotionClient, pose: Pose, count: int
) -> tuple[list[float], list[float]]:
    """(goal -> accepted, goal -> result) [s] of `count` zero-length MoveTo goals."""
    accepted, finished = [], []
    for _ in range(count):
        goal = pose.here()
        t0 = time.perf_counter()
        handle = client.send(ActionName.MOVE_TO, goal)
        t1 = time.perf_counter()
        if not handle.accepted:
            raise RuntimeError(f"zero-length goal rejected ({handle.code.value}): {handle.reason}")
        result = client.wait(handle, RESULT_TIMEOUT)
        t2 = time.perf_counter()
        if result is None or result.status is not GoalStatus.SUCCEEDED:
            raise RuntimeError(f"zero-length goal did not succeed: {result}")
        accepted.append(t1 - t0)
        finished.append(t2 - t0)
    return accepted, finished


def cancel_round_trips(client: MotionClient, pose: Pose, count: int) -> list[float]:
    """cancel -> answered [s] of `count` running goals (alternately up and down)."""
    start, yaw = pose.now()
    times = []
    for i in range(count):
        offset = CANCEL_OFFSET if i % 2 == 0 else -CANCEL_OFFSET
        handle = client.send(
            ActionName.MOVE_TO, pose.goal(start + np.array([0.0, 0.0, offset]), yaw)
        )
        if not handle.accepted:
            raise RuntimeError(f"goal to cancel rejected ({handle.code.value}): {handle.reason}")
        t0 = time.perf_counter()
        code = client.cancel(handle)
        t1 = time.perf_counter()
        if code is not CancelCode.ERROR_NONE:
            raise RuntimeError(f"cancel answered {code}, expected error_none")
        result = client.wait(handle, RESULT_TIMEOUT)
        if result is None or result.status is not GoalStatus.CANCELED:
            raise RuntimeError(f"canceled goal ended {result}")
        times.append(t1 - t0)
    return times


def floor_round_trips(
    client: MotionClient, pose: Pose, count: int
) -> tuple[list[float], list[float]]:
    """(goal -> accepted, get_result -> answered) [s] of `count` turns: a zero-length goal to
    its result, then a get_result for an id the server never saw (the request floor)."""
    accepted, floor = [], []
    for _ in range(count):
        accepted += zero_length_round_trips(client, pose, 1)[0]
        unknown = uuid.uuid4().hex
        t0 = time.perf_counter()
        response = client.fetch_result(ActionName.MOVE_TO, unknown)
        t1 = time.perf_counter()
        if response is None or response.known:
            raise RuntimeError(f"get_result of an unknown goal answered {response}")
        floor.append(t1 - t0)
    return accepted, floor


def measure_actions(bus: Bus, client: MotionClient, arm: Arm) -> dict[str, Stats]:
    """The three round trips on an open bus whose server is up; warm-up first."""
    pose = Pose(client, arm)
    prepare(bus, client, pose)
    zero_length_round_trips(client, pose, WARMUP)
    cancel_round_trips(client, pose, WARMUP)
    settle(bus, client, 10.0)
    accepted, finished = zero_length_round_trips(client, pose, SAMPLES)
    canceled = cancel_round_trips(client, pose, SAMPLES)
    settle(bus, client, 10.0)
    turns, floor = floor_round_trips(client, pose, SAMPLES)
    return {
        "goal -> accepted": Stats.of(accepted),
        "cancel -> answered": Stats.of(canceled),
        "goal -> result (zero-length)": Stats.of(finished),
        TURNS: Stats.of(turns),
        FLOOR: Stats.of(floor),
    }


@dataclass(frozen=True)
class Throughput:
    messages: int
    wall: float  # [s] first to last message received
    simulated: float  # [s] JointState.t of the last minus the first

    @property
    def rate(self) -> float:
        return (self.messages - 1) / self.wall

    @property
    def ratio(self) -> float:
        return self.simulated / self.wall


def measure_joint_states(bus: ZenohBus, keys: Keys, seconds: float) -> Throughput:
    """Joint states received on `bus` over `seconds` of wall time."""
    received: list[tuple[float, JointState]] = []
    subscription = bus.subscribe(
        keys.joint_state, JointState, lambda state: received.append((time.perf_counter(), state))
    )
    try:
        time.sleep(seconds)  # the measurement window itself, not a readiness wait
    finally:
        subscription.close()
    samples = list(received)
    if len(samples) < 2:
        raise RuntimeError(f"only {len(samples)} joint states in {seconds:g} s")
    first, last = samples[0][1], samples[-1][1]
    return Throughput(len(samples), samples[-1][0] - samples[0][0], last.t - first.t)


@contextlib.contextmanager
def robot_session(
    arm: Arm, keys: Keys, key_dir: str | None = None
) -> Iterator[tuple[ZenohBus, MotionClient]]:
    """Robot process on a free loopback port and a client here, ready; always stopped.

    With `key_dir`, both ends use mutual TLS from that key set (client: operator).
    """
    port = free_port()
    endpoint = f"{'tcp' if key_dir is None else 'tls'}/127.0.0.1:{port}"
    command = [sys.executable, "-m", "pickplace", "robot", "--listen", endpoint]
    command += ["--speed", f"{SPEED:g}", "--name", keys.robot]
    tls = None
    if key_dir is not None:
        command += ["--tls", key_dir]
        tls = TlsOptions(Path(key_dir), Identity.OPERATOR)
    with tempfile.TemporaryFile(mode="w+") as log:
        robot = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)
        try:
            options = ZenohOptions(connect=(endpoint,), tls=tls, robot_name=keys.robot)
            with ZenohBus(options) as bus, MotionClient(bus, keys) as client:
                if not client.wait_for_server(READY_TIMEOUT):
                    log.seek(0)
                    raise RuntimeError(
                        f"robot process on {endpoint} not ready within {READY_TIMEOUT:g} s "
                        f"(exit code {robot.poll()}):\n{log.read()}"
                    )
                client.acquire_lease()  # the robot takes goals from its lease holder only
                yield bus, client
        finally:
            robot.terminate()
            try:
                robot.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                robot.kill()
                robot.wait()


def run_zenoh(arm: Arm, keys: Keys) -> tuple[dict[str, Stats], Throughput]:
    """The three round trips and the joint-state rate against a robot process."""
    with robot_session(arm, keys) as (bus, client):
        throughput = measure_joint_states(bus, keys, RATE_SECONDS)
        return measure_actions(bus, client, arm), throughput


def run_tls_comparison(arm: Arm, keys: Keys, key_dir: str) -> dict[str, dict[str, Stats]]:
    """Zero-length goals to a plain-TCP robot and a mutual-TLS robot, taken in turns.

    Both robot processes run at once and the samples alternate one by one, so both see the
    same machine load; {"tcp" | "tls": {metric: Stats}}.
    """
    with (
        robot_session(arm, keys) as (plain_bus, plain_client),
        robot_session(arm, keys, key_dir) as (tls_bus, tls_client),
    ):
        sides = {"tcp": (plain_bus, plain_client), "tls": (tls_bus, tls_client)}
        poses = {name: Pose(client, arm) for name, (_, client) in sides.items()}
        for name, (bus, client) in sides.items():
            prepare(bus, client, poses[name])
            zero_length_round_trips(client, poses[name], WARMUP)
        accepted: dict[str, list[float]] = {name: [] for name in sides}
        finished: dict[str, list[float]] = {name: [] for name in sides}
        for _ in range(SAMPLES):
            for name, (_, client) in sides.items():
                a, f = zero_length_round_trips(client, poses[name], 1)
                accepted[name] += a
                finished[name] += f
    return {
        name: {
            "goal -> accepted": Stats.of(accepted[name]),
            "goal -> result (zero-length)": Stats.of(finished[name]),
        }
        for name in sides
    }


def run_in_process(arm: Arm, keys: Keys) -> dict[str, Stats]:
    with (
        InProcessSystem(arm.description, keys.robot) as system,
        MotionClient(system.bus, system.keys) as client,
    ):
        if not client.wait_for_server(5.0):
            raise RuntimeError("in-process server not ready")
        client.acquire_lease()
        return measure_actions(system.bus, client, arm)


def table(rows: list[tuple[str, str, Stats]]) -> str:
    header = (
        f"{'metric':<30}{'bus':<12}{'n':>5}{'p50 ms':>10}{'p99 ms':>10}{'max ms':>10}"
        f"{'mean ms':>10}"
    )
    lines = [header, "-" * len(header)]
    for metric, bus, s in rows:
        lines.append(
            f"{metric:<30}{bus:<12}{s.n:>5}{s.p50:>10.3f}{s.p99:>10.3f}{s.max:>10.3f}"
            f"{s.mean:>10.3f}"
        )
    return "\n".join(lines)


def main() -> int:
    print(
        f"bench_actions: python {platform.python_version()}, "
        f"eclipse-zenoh {version('eclipse-zenoh')}, "
        f"{platform.machine()}, {os.cpu_count()} CPUs; {WARMUP} warm-up + {SAMPLES} samples "
        f"per metric; robot process at --speed {SPEED:g}",
        flush=True,
    )
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"load average {load} (tails grow when other processes compete for the CPUs)")
    arm = load_arm()
    keys = Keys(DEFAULT_ROBOT_NAME)
    zenoh_stats, throughput = timed("zenoh loopback", lambda: run_zenoh(arm, keys))
    with tempfile.TemporaryDirectory() as folder:
        key_dir = str(create_key_set(Path(folder) / "keys"))
        compared = timed(
            "plain TCP and mutual TLS in turns", lambda: run_tls_comparison(arm, keys, key_dir)
        )
    local_stats = timed("in process", lambda: run_in_process(arm, keys))

    rows = [(m, "zenoh", s) for m, s in zenoh_stats.items()]
    rows += [(m, "tcp, turns", s) for m, s in compared["tcp"].items()]
    rows += [(m, "tls, turns", s) for m, s in compared["tls"].items()]
    rows += [(m, "in-process", s) for m, s in local_stats.items()]
    print()
    print("Round trips (wall time, MotionClient in this process)")
    print(table(rows))
    print()
    expected = arm.description.rate_hz * SPEED
    print(f"Joint states over Zenoh at --speed {SPEED:g} ({RATE_SECONDS:g} s window)")
    print(
        f"  {throughput.messages} messages, {throughput.rate:.1f}/s "
        f"(expected {expected:.0f}/s = {arm.description.rate_hz:g} Hz x {SPEED:g}, "
        f"{throughput.rate / expected * 100:.1f} %)"
    )
    print(
        f"  simulated-to-wall ratio {throughput.ratio:.3f} "
        f"({throughput.simulated:.3f} s simulated over {throughput.wall:.3f} s wall, "
        f"asked {SPEED:g})"
    )
    print()
    accept = zenoh_stats["goal -> accepted"]
    verdict = "PASS" if accept.p99 <= TARGET_P99_MS else "FAIL"
    print(
        f"Target: goal acceptance p99 <= {TARGET_P99_MS:g} ms over Zenoh on loopback "
        f"(rclcpp reports ~{RCLCPP_ACCEPT_MS:g} ms): {verdict} "
        f"(p99 {accept.p99:.3f} ms, p50 {accept.p50:.3f} ms, max {accept.max:.3f} ms, "
        f"n = {accept.n})"
    )
    turns, floor = zenoh_stats[TURNS], zenoh_stats[FLOOR]
    print(
        f"Request floor over Zenoh (get_result of an unknown id, in turns with zero-length "
        f"goals): p50 {floor.p50:.3f} ms, p99 {floor.p99:.3f} ms; goal acceptance in the same "
        f"turns p50 {turns.p50:.3f} ms, p99 {turns.p99:.3f} ms (load average now "
        f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}: the floor's tail is the machine's)"
    )
    print()
    print("Mutual TLS against plain TCP (robots side by side, goals in turns; TLS / plain)")
    for metric, plain in compared["tcp"].items():
        secure = compared["tls"][metric]
        print(
            f"  {metric:<30} p50 {secure.p50:.3f} / {plain.p50:.3f} ms = "
            f"{secure.p50 / plain.p50:.2f}x   p99 {secure.p99:.3f} / {plain.p99:.3f} ms = "
            f"{secure.p99 / plain.p99:.2f}x"
        )
    tls_accept = compared["tls"]["goal -> accepted"]
    plain_accept = compared["tcp"]["goal -> accepted"]
    ratio = tls_accept.p99 / plain_accept.p99
    tls_verdict = "PASS" if ratio <= TARGET_TLS_RATIO else "FAIL"
    print(
        f"Target: goal acceptance p99 over TLS <= {TARGET_TLS_RATIO:g}x plain TCP: {tls_verdict} "
        f"(TLS p99 {tls_accept.p99:.3f} ms, plain p99 {plain_accept.p99:.3f} ms, "
        f"ratio {ratio:.2f})"
    )
    return 0 if verdict == tls_verdict == "PASS" else 1


if __name__ == "__main__":
    sys.exit(main())
