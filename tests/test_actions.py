"""The motion server's action protocol, the same tests over the local bus and over Zenoh.

Goals are accepted or rejected with a code and reason; feedback comes in order; exactly one
terminal result; cancel by id with ROS 2 codes; repeated ids and concurrent goals refused;
late result fetch within the retention; the gripper attaches the brick under the ee and
carries its payload. On Zenoh the robot runs paced at 10x real time in a thread of this
process, so its RobotNode is at hand for the payload checks.
"""

from __future__ import annotations

import itertools
import math
import uuid

import numpy as np
import pytest
from nodes_helpers import BUS_KINDS, Harness, open_harness, speed

from pickplace.comm.bus import Keys
from pickplace.comm.local_bus import LocalBus
from pickplace.comm.messages import (
    ActionName,
    Brick,
    CancelCode,
    ErrorCode,
    ErrorReply,
    GoalRequest,
    GoalResponse,
    GoalStatus,
    GripAction,
    GripGoal,
    JointState,
    MoveToGoal,
    RestGoal,
)
from pickplace.errors import UnreachableReason
from pickplace.model.angles import wrap_to_pi
from pickplace.model.loader import load_arm
from pickplace.nodes.motion_client import GoalHandle, MotionClient
from pickplace.nodes.motion_server import MotionServer
from pickplace.nodes.robot_node import RobotNode
from pickplace.sim.reference import ReferenceKind, SmoothReference, StopReference

NEAR = (0.4, 0.1, 0.05)  # [m] reachable at table height, ~1.7 s from rest with a step
FAR = (-0.4, 0.0, 0.05)  # [m] behind the base: joint 1 turns by pi
SETTLED = 1e-3  # [rad/s] joint speed counted as stopped
HOLD_DRIFT = 0.01  # [m] how far a holding ee may wander
LEVER = 1.0  # [m] bound on any joint's lever arm to the ee (the arm spans 0.95 m at most)
# [s] simulated, from the brake's start until every joint is below SETTLED. A smooth move
# (joint speeds <= 1.5 rad/s) settles in <= 1.75 s measured. The seed's step reference drives
# joint 1 to 3.5-4.6 rad/s; braking that at 20 rad/s^2 under the 50 Hz zero-order hold leaves
# up to 0.013 rad of tracking error (j3), which decays at the loop's slowest rate (kd/2 =
# 2.5 1/s for j3): measured 2.0-2.26 s, so step-driven stops get 2.5 s.
SETTLE_SMOOTH = 2.0
SETTLE_STEP = 2.5


@pytest.fixture(params=BUS_KINDS)
def harness(request: pytest.FixtureRequest, description) -> Harness:
    with open_harness(request.param, description) as h:
        yield h


def long_goal() -> MoveToGoal:
    """A goal that keeps running for seconds of wall time on either bus (a 1 nm tolerance
    takes ~10 s simulated to meet), so a slow test thread cannot miss it running."""
    return MoveToGoal(tolerance=1e-9, timeout=60.0, position=FAR)


def move(position=NEAR, tolerance=0.01, timeout=10.0, reference=ReferenceKind.STEP) -> MoveToGoal:
    return MoveToGoal(tolerance=tolerance, timeout=timeout, reference=reference, position=position)


def brake_start(h: Harness) -> int:
    """Index into h.states of the state the robot's brake started from.

    A hold makes the robot's reference a StopReference from the plant's (t, q, qd) at that
    moment, which is exactly the last state it had published: find it and check it.
    """
    h.wait(lambda: isinstance(h.robot.loop.reference, StopReference), "the robot to brake")
    brake = h.robot.loop.reference
    h.wait(lambda: h.now() > brake.t0 + 1e-9, "a state after the brake began")
    states = list(h.states)
    start = next(i for i, s in enumerate(states) if abs(s.t - brake.t0) < 1e-9)
    np.testing.assert_array_equal(states[start].q, brake.q0)
    np.testing.assert_array_equal(states[start].qd, brake.qd0)
    return start


def assert_brakes_and_holds(h: Harness, start: int, settle_within: float) -> dict[str, float]:
    """After a hold from h.states[start]: speeds fall below SETTLED within `settle_within` s,
    the ee then stays within HOLD_DRIFT for 2 s, and its travel stays within the braking bound.
    """
    s0 = h.states[start]

    def rest_index() -> int | None:
        states = list(h.states)
        return next((i for i in range(start, len(states)) if speed(states[i]) < SETTLED), None)

    def held_two_seconds() -> bool:
        r = rest_index()
        return r is not None and h.now() >= h.states[r].t + 2.0

    h.wait(held_two_seconds, "the arm to stop and hold for 2 s")
    states = list(h.states)
    r = rest_index()
    assert r is not None
    settle = states[r].t - s0.t
    assert settle <= settle_within + 1e-9, f"speeds fell below {SETTLED} rad/s after {settle} s"

    p_rest = h.ee(states[r])
    window = [s for s in states[r:] if s.t <= states[r].t + 2.0]
    drift = max(float(np.linalg.norm(h.ee(s) - p_rest)) for s in window)
    assert drift < HOLD_DRIFT

    qd0 = np.array(s0.qd)
    a_stop = h.description.column("stop_acceleration")
    bound = float(np.sum(qd0**2 / (2.0 * a_stop))) * LEVER + 0.01
    p0 = h.ee(s0)
    travel = max(float(np.linalg.norm(h.ee(s) - p0)) for s in states[start:])
    assert travel <= bound
    return {"settle": settle, "drift": drift, "travel": travel, "bound": bound, "v0": speed(s0)}


# -- accept and reject --------------------------------------------------------------------


def test_a_reachable_goal_is_accepted(harness: Harness) -> None:
    handle = harness.client.send(ActionName.MOVE_TO, move())
    assert handle.accepted
    assert handle.code is ErrorCode.NONE
    assert handle.reason == "accepted"


def test_an_unreachable_position_is_rejected_with_the_ik_reason(harness: Harness) -> None:
    handle = harness.client.send(ActionName.MOVE_TO, move(position=(2.4, 0.1, 0.05)))
    assert not handle.accepted
    assert handle.code is ErrorCode.UNREACHABLE
    assert UnreachableReason.TOO_FAR.value in handle.reason
    assert handle.done and harness.client.wait(handle, 1.0) is None


def raw_request(goal_json: str) -> bytes:
    """A GoalRequest packet written by hand (json.dumps refuses NaN, so text it is)."""
    head = f'{{"v": 1, "type": "GoalRequest", "goal_id": "{uuid.uuid4().hex}", "client_id": "t"'
    return (head + ', "goal": ' + goal_json + "}").encode()


@pytest.mark.parametrize(
    "packet",
    [
        raw_request(
            '{"type": "MoveToGoal", "tolerance": 0.01, "timeout": 5, "position": [NaN, 0.1, 0.05]}'
        ),
        raw_request(
            '{"type": "MoveToGoal", "tolerance": 0.01, "timeout": 5, "position": [1e999, 0, 0]}'
        ),
        raw_request(
            '{"type": "MoveToGoal", "tolerance": 0.01, "timeout": 5, "position": [0.4, 0.1]}'
        ),
        raw_request(
            '{"type": "MoveToGoal", "tolerance": NaN, "timeout": 5, "position": [0.4, 0, 0]}'
        ),
        b"this is not JSON",
        b'{"v": 2, "type": "GoalRequest"}',
    ],
    ids=["nan", "inf", "two-value-position", "nan-tolerance", "not-json", "version-2"],
)
@pytest.mark.zenoh
def test_a_malformed_goal_packet_gets_an_error_reply(packet) -> None:
    # raw packets exist only where messages are encoded: at the Zenoh boundary
    with open_harness("zenoh", load_arm().description) as harness:
        reply = harness.raw_goal(ActionName.MOVE_TO, packet)
        assert isinstance(reply, ErrorReply) and reply.message
        # the server is unharmed: a good goal right after is accepted
        assert harness.client.send(ActionName.MOVE_TO, move()).accepted


def test_a_goal_of_the_wrong_type_for_the_action_is_invalid(harness: Harness) -> None:
    client = harness.client
    request = GoalRequest(
        uuid.uuid4().hex, client.client_id, GripGoal(GripAction.OPEN), client.credential.secret
    )
    reply = harness.goal_request(ActionName.MOVE_TO, request)
    assert not reply.accepted
    assert reply.code is ErrorCode.INVALID_GOAL
    assert "MoveToGoal" in reply.reason


# -- feedback, success, timeout ------------------------------------------------------------


def test_feedback_comes_in_order_and_the_goal_succeeds(harness: Harness) -> None:
    tolerance = 0.01
    t_accept = harness.now()
    handle = harness.client.send(ActionName.MOVE_TO, move(tolerance=tolerance))
    result = harness.result(handle)

    assert result.status is GoalStatus.SUCCEEDED
    assert result.code is ErrorCode.NONE
    assert result.final_error < tolerance
    # one feedback per tick from acceptance to the end; on Zenoh the last may come just after
    # the result (another topic, another delivery thread), so wait for the count
    ticks = round(result.duration / harness.description.dt)
    harness.wait(lambda: len(handle.feedback) >= ticks, f"{ticks} feedback messages")
    feedback = list(handle.feedback)
    assert len(feedback) == ticks
    assert ticks >= 10
    assert {f.goal_id for f in feedback} == {handle.goal_id}
    times = [f.t for f in feedback]
    assert all(b > a for a, b in itertools.pairwise(times))
    assert np.allclose(np.diff(times), harness.description.dt, rtol=0, atol=1e-9)  # none missed
    # the distance is the ee's from the target; only the last one is within the tolerance
    for f in feedback:
        ee = harness.arm.ee_position(np.array(f.q))
        assert f.distance == pytest.approx(float(np.linalg.norm(ee - NEAR)), abs=1e-6)
    assert feedback[-1].distance < tolerance
    assert all(f.distance >= tolerance for f in feedback[:-1])
    assert result.final_error == pytest.approx(feedback[-1].distance, abs=1e-12)
    # the goal started at acceptance (the state the server had then), 1 tick before feedback
    assert times[0] >= t_accept
    assert result.duration == pytest.approx(times[-1] - times[0] + harness.description.dt, abs=1e-9)


# [s] simulated: the step to FAR is near its fastest then (3.3 rad/s; above 1 rad/s from 0.04
# to 0.9 s). The goal's clock starts at its acceptance, and the paced Zenoh robot ticks on
# until the command reaches it: the goal brakes from speed unless that took over 0.45 s
TIMEOUT_MID_MOVE = 0.5


def test_a_goal_past_its_timeout_aborts_and_the_arm_holds(harness: Harness) -> None:
    n_before = len(harness.states)
    handle = harness.client.send(ActionName.MOVE_TO, move(position=FAR, timeout=TIMEOUT_MID_MOVE))
    result = harness.result(handle)
    assert result.status is GoalStatus.ABORTED
    assert result.code is ErrorCode.TIMEOUT
    assert TIMEOUT_MID_MOVE < result.duration <= TIMEOUT_MID_MOVE + 2 * harness.description.dt
    assert result.final_error > 0.1  # far from the target still

    start = brake_start(harness)
    assert start >= n_before
    assert speed(harness.states[start]) > 1.0  # it was moving fast when it timed out
    assert_brakes_and_holds(harness, start, settle_within=SETTLE_STEP)


# -- cancel --------------------------------------------------------------------------------


def test_cancel_mid_move_brakes_and_holds(harness: Harness) -> None:
    """A smooth move to FAR canceled at half its duration (joint 1 near its 1.5 rad/s peak)."""
    handle = harness.client.send(ActionName.MOVE_TO, move(FAR, reference=ReferenceKind.SMOOTH))
    assert handle.accepted
    robot = harness.robot  # on Zenoh the command reaches it a moment after the acceptance
    harness.wait(lambda: isinstance(robot.loop.reference, SmoothReference), "the robot to move")
    duration = robot.loop.reference.duration
    assert duration > 3.0  # joint 1 turns pi at 1.5 rad/s at most
    harness.advance(0.5 * duration)
    assert handle.result is None
    n_before = len(harness.states)

    assert harness.client.cancel(handle) is CancelCode.ERROR_NONE
    result = harness.result(handle)
    assert result.status is GoalStatus.CANCELED
    assert result.code is ErrorCode.CANCELED
    assert result.final_error > 0.1

    start = brake_start(harness)
    assert start >= n_before - 1
    assert speed(harness.states[start]) > 1.0  # joint 1 near its peak when canceled
    numbers = assert_brakes_and_holds(harness, start, settle_within=SETTLE_SMOOTH)
    assert numbers["travel"] > 0.0


def test_cancel_of_a_step_move_at_peak_speed_brakes_and_holds(description) -> None:
    """The seed's step reference drives joint 1 to ~3.5 rad/s: a harder brake (local bus).

    Speeds fall below 1e-3 rad/s 2.02 s after this cancel (see SETTLE_STEP).
    """
    with open_harness("local", description) as h:
        handle = h.client.send(ActionName.MOVE_TO, move((-0.3, 0.3, 0.2)))
        h.advance(0.3)
        n_before = len(h.states)
        assert h.client.cancel(handle) is CancelCode.ERROR_NONE
        assert h.result(handle).status is GoalStatus.CANCELED
        start = brake_start(h)
        assert start == n_before - 1  # in process the hold lands before the next tick
        numbers = assert_brakes_and_holds(h, start, settle_within=SETTLE_STEP)
        assert numbers["v0"] > 3.0
        assert numbers["travel"] > 0.05  # it did coast: the brake is not instantaneous


def test_cancel_of_an_unknown_goal_id(harness: Harness) -> None:
    stranger = GoalHandle(uuid.uuid4().hex, ActionName.MOVE_TO, move())
    assert harness.client.cancel(stranger) is CancelCode.UNKNOWN_GOAL_ID


def test_cancel_after_the_end_says_terminated(harness: Harness) -> None:
    handle = harness.client.send(ActionName.MOVE_TO, move())
    assert harness.result(handle).status is GoalStatus.SUCCEEDED
    assert harness.client.cancel(handle) is CancelCode.GOAL_TERMINATED
    assert harness.client.fetch_result(ActionName.MOVE_TO, handle.goal_id).result == handle.result


# -- ids, concurrency, late results -------------------------------------------------------


def test_a_repeated_goal_id_is_rejected(harness: Harness) -> None:
    client = harness.client
    request = GoalRequest(
        uuid.uuid4().hex, client.client_id, GripGoal(GripAction.OPEN), client.credential.secret
    )
    first = harness.goal_request(ActionName.GRIP, request)
    second = harness.goal_request(ActionName.GRIP, request)
    assert first.accepted and first.code is ErrorCode.NONE
    assert not second.accepted
    assert second.code is ErrorCode.DUPLICATE_GOAL_ID
    assert first.goal_id == second.goal_id == request.goal_id
    # the first one ran to its single result
    result = harness.published_result(ActionName.GRIP, request.goal_id)
    assert result.status is GoalStatus.SUCCEEDED
    harness.advance(0.2)
    assert [r.goal_id for r in harness.results[ActionName.GRIP]].count(request.goal_id) == 1


def test_a_goal_while_another_runs_is_rejected_busy(harness: Harness) -> None:
    first = harness.client.send(ActionName.MOVE_TO, long_goal())
    assert first.accepted
    second = harness.client.send(ActionName.REST, RestGoal())
    assert not second.accepted
    assert second.code is ErrorCode.BUSY
    assert first.goal_id in second.reason
    assert first.result is None  # the running goal is untouched
    assert harness.client.cancel(first) is CancelCode.ERROR_NONE
    assert harness.result(first).status is GoalStatus.CANCELED
    third = harness.client.send(ActionName.MOVE_TO, move())
    assert third.accepted  # idle again


def test_a_late_result_fetch_returns_the_same_result(harness: Harness) -> None:
    handle = harness.client.send(ActionName.MOVE_TO, move())
    result = harness.result(handle)
    late = harness.client.fetch_result(ActionName.MOVE_TO, handle.goal_id)
    assert late is not None
    assert late.known and late.goal_id == handle.goal_id
    assert late.result == result
    unknown = harness.client.fetch_result(ActionName.MOVE_TO, uuid.uuid4().hex)
    assert unknown is not None and not unknown.known and unknown.result is None


def test_a_running_goal_is_known_without_a_result(harness: Harness) -> None:
    handle = harness.client.send(ActionName.MOVE_TO, long_goal())
    running = harness.client.fetch_result(ActionName.MOVE_TO, handle.goal_id)
    assert running is not None and running.known and running.result is None


def test_results_expire_after_the_retention(description) -> None:
    """MotionServer with a 5 s retention and a wall clock the test moves by hand."""
    wall = [1000.0]
    bus = LocalBus()
    keys = Keys("expiry")
    robot = RobotNode(bus, keys, description)
    server = MotionServer(bus, keys, description, retention=5.0, wall_clock=lambda: wall[0])
    spinner = bus.add_spinner(robot.tick)
    client = MotionClient(bus, keys)
    try:
        assert client.wait_for_server(5.0)
        handle = client.send(ActionName.GRIP, GripGoal(GripAction.OPEN))
        assert client.wait(handle, 5.0) is not None
        wall[0] += 4.9
        kept = client.fetch_result(ActionName.GRIP, handle.goal_id)
        assert kept.known and kept.result == handle.result
        wall[0] += 0.2  # 5.1 s after the result
        gone = client.fetch_result(ActionName.GRIP, handle.goal_id)
        assert not gone.known and gone.result is None
        # the id stays used: an expired result does not free it for a repeat
        repeat = GoalRequest(
            handle.goal_id, client.client_id, GripGoal(GripAction.OPEN), client.credential.secret
        )
        reply = bus.request(keys.action("grip", "send_goal"), repeat, GoalResponse, 1.0)
        assert reply.code is ErrorCode.DUPLICATE_GOAL_ID
    finally:
        client.close()
        spinner.close()
        server.close()
        robot.close()
        bus.close()


# -- gripper and rest ----------------------------------------------------------------------


def settle(h: Harness, what: str) -> JointState:
    """Wait until the arm is still (all joint speeds below SETTLED); the state then."""
    h.wait(lambda: speed(h.client.last_state) < SETTLED, what)
    return h.client.last_state


def test_grip_close_with_no_brick_aborts(harness: Harness) -> None:
    handle = harness.client.send(ActionName.GRIP, GripGoal(GripAction.CLOSE))
    result = harness.result(handle)
    assert result.status is GoalStatus.ABORTED
    assert result.code is ErrorCode.NOTHING_TO_GRIP
    assert harness.client.last_state.held == ""
    assert harness.robot.loop.plant.arm.payload_mass == 0.0


def test_grip_picks_the_brick_under_the_ee_carries_and_drops_it(harness: Harness) -> None:
    h, desc = harness, harness.description
    robot = h.robot
    size = 0.04  # [m]
    down = h.client.send(ActionName.MOVE_TO, move((0.4, 0.0, 0.08), tolerance=0.002))
    assert h.result(down).status is GoalStatus.SUCCEEDED
    ee = h.ee(settle(h, "the arm to settle above the brick"))
    # b1's top face centre at the ee (the grasp point); b2 elsewhere on the table
    b1 = Brick("b1", size, 0.3, (float(ee[0]), float(ee[1]), float(ee[2]) - 0.5 * size))
    b2 = Brick("b2", size, 0.0, (0.3, 0.25, 0.5 * size))
    world = h.world((b1, b2))
    assert world.bricks == (b1, b2) and world.held == ""

    close = h.client.send(ActionName.GRIP, GripGoal(GripAction.CLOSE))
    result = h.result(close)
    assert result.status is GoalStatus.SUCCEEDED
    assert "b1" in result.message
    h.wait(lambda: h.client.last_state.held == "b1", "a joint state naming the held brick")
    assert robot.loop.plant.arm.payload_mass == desc.payload_mass
    assert robot.loop.controller.arm.payload_mass == desc.payload_mass

    up = h.client.send(ActionName.MOVE_TO, move((0.35, 0.1, 0.2), tolerance=0.002))
    assert h.result(up).status is GoalStatus.SUCCEEDED  # with the 1 kg payload on
    state = settle(h, "the arm to settle with the brick")
    world = h.world()
    assert world.held == "b1"
    carried = dict((b.name, b) for b in world.bricks)
    ee = h.ee(state)
    T = h.arm.fk(np.array(state.q))
    np.testing.assert_allclose(carried["b1"].position, ee - [0, 0, 0.5 * size], atol=1e-4)
    assert wrap_to_pi(carried["b1"].yaw - math.atan2(T[1, 0], T[0, 0])) == pytest.approx(
        0.0, abs=1e-3
    )
    assert carried["b2"] == b2

    release = h.client.send(ActionName.GRIP, GripGoal(GripAction.OPEN))
    assert h.result(release).status is GoalStatus.SUCCEEDED
    h.wait(lambda: h.client.last_state.held == "", "a joint state with nothing held")
    world = h.world()
    assert world.held == ""
    dropped = dict((b.name, b) for b in world.bricks)["b1"]
    assert dropped.position[2] == pytest.approx(0.5 * size, abs=1e-12)  # on the table
    np.testing.assert_allclose(dropped.position[:2], carried["b1"].position[:2], atol=1e-4)
    assert robot.loop.plant.arm.payload_mass == 0.0
    assert robot.loop.controller.arm.payload_mass == 0.0


def test_rest_returns_to_the_rest_pose(harness: Harness) -> None:
    h, desc = harness, harness.description
    assert h.result(h.client.send(ActionName.MOVE_TO, move())).status is GoalStatus.SUCCEEDED
    rest_ee = h.arm.ee_position(desc.rest_q)
    assert float(np.linalg.norm(h.ee(h.client.last_state) - rest_ee)) > 0.3

    handle = h.client.send(ActionName.REST, RestGoal())
    result = h.result(handle)
    assert result.status is GoalStatus.SUCCEEDED
    assert result.final_error < desc.reach_threshold
    # the goal ended on its last feedback's tick; the server answers as it receives that
    # tick's state, so over Zenoh the state may reach this client after the result
    end = handle.feedback[-1].t
    h.wait(lambda: h.now() >= end, f"the state of the goal's end, t = {end:.2f} s")
    assert float(np.linalg.norm(h.ee(h.client.last_state) - rest_ee)) < desc.reach_threshold
    state = settle(h, "the arm to settle at rest")
    error = wrap_to_pi(np.array(state.q) - desc.rest_q)
    assert float(np.max(np.abs(error))) < 1e-3  # every joint, the wrist included


def test_a_rest_goal_with_a_bad_timeout_is_invalid(harness: Harness) -> None:
    for timeout in (0.0, -1.0):
        handle = harness.client.send(ActionName.REST, RestGoal(timeout=timeout))
        assert not handle.accepted and handle.code is ErrorCode.INVALID_GOAL
    reply = harness.goal_request(ActionName.REST, GoalRequest("", "x", RestGoal()))
    assert not reply.accepted and reply.code is ErrorCode.INVALID_GOAL


@pytest.mark.parametrize(
    "goal",
    [
        MoveToGoal(0.01, 5.0, position=(0.4, 0.1)),  # two values for a 3-vector
        MoveToGoal("0.01", 5.0, position=(0.4, 0.1, 0.05)),  # type: ignore[arg-type]
        MoveToGoal(True, 5.0, position=(0.4, 0.1, 0.05)),  # a bool is not a number
        MoveToGoal(0.01, 5.0, position="abc"),  # type: ignore[arg-type]
        MoveToGoal(0.01, math.nan, position=(0.4, 0.1, 0.05)),
    ],
    ids=["short-position", "text-tolerance", "bool-tolerance", "text-position", "nan-timeout"],
)
def test_a_malformed_goal_object_is_refused_alike_on_both_buses(harness: Harness, goal) -> None:
    # in process nothing is encoded, yet a request meets the checks it would meet on the wire
    handle = harness.client.send(ActionName.MOVE_TO, goal)
    assert not handle.accepted and handle.code is ErrorCode.BAD_REQUEST, handle.reason
    assert harness.client.send(ActionName.MOVE_TO, move()).accepted  # the server is unharmed
