"""Goal admission: capped timeouts and clients that must hold a liveliness token.

Without them, one goal from a client id with no token and a timeout of 1e300 would keep the
robot BUSY until a restart. Over both buses in process, and against a robot process with a
raw Zenoh peer.
"""

from __future__ import annotations

import copy
import time
import tomllib
import uuid

import pytest
import zenoh
from nodes_helpers import BUS_KINDS, Harness, free_port, open_harness
from process_helpers import START_TIMEOUT, spawner
from security_helpers import raw_config

from pickplace.comm.bus import Keys
from pickplace.comm.codec import decode, encode
from pickplace.comm.credential import ClientCredential
from pickplace.comm.messages import (
    ActionName,
    ErrorCode,
    GoalRequest,
    GoalResponse,
    LeaseAction,
    LeaseRequest,
    LeaseResponse,
    MoveToGoal,
    RestGoal,
)
from pickplace.comm.zenoh_bus import ZenohBus, ZenohOptions
from pickplace.errors import DescriptionError
from pickplace.model.description import DEFAULT_MAX_GOAL_TIMEOUT, default_description_path
from pickplace.model.loader import description_from
from pickplace.model.reference_kind import ReferenceKind
from pickplace.nodes.motion_client import MotionClient

NEAR = (0.4, 0.1, 0.05)  # [m] reachable at table height


@pytest.fixture(params=BUS_KINDS)
def harness(request: pytest.FixtureRequest, description) -> Harness:
    with open_harness(request.param, description) as h:
        yield h


def _move(timeout: float) -> MoveToGoal:
    return MoveToGoal(0.01, timeout, ReferenceKind.STEP, position=NEAR)


def test_a_timeout_beyond_the_cap_is_rejected_and_the_robot_stays_free(harness: Harness) -> None:
    cap = harness.description.max_goal_timeout
    assert cap == DEFAULT_MAX_GOAL_TIMEOUT == 120.0  # the shipped file's value
    for timeout in (1e300, cap * 1.01):
        handle = harness.client.send(ActionName.MOVE_TO, _move(timeout))
        assert not handle.accepted
        assert handle.code is ErrorCode.INVALID_GOAL
        assert "exceeds the robot's cap of 120 s" in handle.reason
    handle = harness.client.send(ActionName.REST, RestGoal(timeout=cap))  # at the cap: fine
    assert handle.accepted, handle.reason


def test_a_goal_from_a_client_with_no_token_is_rejected(harness: Harness) -> None:
    ghost = ClientCredential.new("ghost")  # a proven id, but no token declared under it
    request = GoalRequest(uuid.uuid4().hex, ghost.client_id, _move(10.0), ghost.secret)
    reply = harness.goal_request(ActionName.MOVE_TO, request)
    assert not reply.accepted
    assert reply.code is ErrorCode.NOT_ALIVE
    assert f"client {ghost.client_id} holds no liveliness token" in reply.reason
    # the server is free: the real client's goal is accepted at once
    assert harness.client.send(ActionName.MOVE_TO, _move(10.0)).accepted


def test_the_cap_comes_from_the_description(description) -> None:
    with default_description_path().open("rb") as f:
        raw = tomllib.load(f)
    changed = copy.deepcopy(raw)
    changed["control"]["max_goal_timeout"] = 30.0
    assert description_from(changed).max_goal_timeout == 30.0
    del changed["control"]["max_goal_timeout"]
    assert description_from(changed).max_goal_timeout == DEFAULT_MAX_GOAL_TIMEOUT
    changed["control"]["max_goal_timeout"] = -1.0
    with pytest.raises(
        DescriptionError, match=r"control\.max_goal_timeout: -1 s is outside \[0.1, 3600\] s"
    ):
        description_from(changed)


@pytest.mark.zenoh
def test_a_raw_peer_cannot_keep_a_robot_process_busy(tmp_path) -> None:
    keys = Keys("crane")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with spawner(tmp_path) as spawn:
        robot = spawn("robot", "robot", "--listen", endpoint, "--speed", "10")
        robot.wait_for_output("Ctrl-C stops")
        raw = zenoh.open(raw_config(endpoint))  # plain zenoh-python, no token declared
        try:
            intruder = ClientCredential.new("intruder")
            request = GoalRequest(
                uuid.uuid4().hex, intruder.client_id, _move(1e300), intruder.secret
            )

            def ask(key: str, message: object, kind: type):
                replies = [
                    r.ok.payload.to_bytes()
                    for r in raw.get(key, payload=encode(message), timeout=5)
                    if r.ok is not None
                ]
                assert len(replies) == 1
                return decode(replies[0], kind)

            send_goal = keys.action("move_to", "send_goal")
            reply = ask(send_goal, request, GoalResponse)
            assert not reply.accepted
            assert reply.code is ErrorCode.NOT_ALIVE
            # with a token, the lease, but still the huge timeout: refused by the cap
            token = raw.liveliness().declare_token(keys.client_alive(intruder.client_id))
            deadline = time.monotonic() + START_TIMEOUT
            while True:  # asked again while the robot has not seen the token yet, as a client is
                request = GoalRequest(
                    uuid.uuid4().hex, intruder.client_id, _move(1e300), intruder.secret
                )
                code = ask(send_goal, request, GoalResponse).code
                if code is not ErrorCode.NOT_ALIVE:
                    break
                assert time.monotonic() < deadline, "the robot never saw the token"
                time.sleep(0.05)
            assert code is ErrorCode.NO_LEASE
            lease = LeaseRequest(intruder.client_id, LeaseAction.ACQUIRE, intruder.secret)
            assert ask(keys.lease, lease, LeaseResponse).granted
            request = GoalRequest(
                uuid.uuid4().hex, intruder.client_id, _move(1e300), intruder.secret
            )
            assert ask(send_goal, request, GoalResponse).code is ErrorCode.INVALID_GOAL
            token.undeclare()
        finally:
            raw.close()
        with (
            ZenohBus(ZenohOptions(connect=(endpoint,))) as bus,
            MotionClient(bus, keys) as client,
        ):
            assert client.wait_for_server(START_TIMEOUT)
            client.acquire_lease()  # the intruder's went with its token
            handle = client.send(ActionName.MOVE_TO, _move(10.0))
            assert handle.accepted, handle.reason  # available, not BUSY
        assert robot.popen.poll() is None
