"""One planner at a time: the lease, the world only its holder may change, cancel by owner.

In process over both buses, then the issue's attacks against a robot process: a raw Zenoh
peer cancelling another client's goal with an id read from the feedback stream, replacing
the bricks, and a second demo against a leased robot.
"""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import pytest
import zenoh
from nodes_helpers import BUS_KINDS, Harness, free_port, open_harness
from process_helpers import START_TIMEOUT, run_cli, spawner
from security_helpers import WAIT, raw_config

from pickplace.comm.bus import Bus, Keys, RequestRefusedError
from pickplace.comm.codec import decode, encode
from pickplace.comm.messages import (
    ActionName,
    Brick,
    CancelCode,
    CancelRequest,
    CancelResponse,
    ErrorReply,
    Feedback,
    GoalStatus,
    MoveToGoal,
    WorldRequest,
    WorldState,
)
from pickplace.comm.zenoh_bus import ZenohBus, ZenohOptions
from pickplace.errors import RobotInUseError
from pickplace.model.reference_kind import ReferenceKind
from pickplace.nodes.motion_client import MotionClient

KEYS = Keys("crane")
NEAR = (0.4, 0.1, 0.05)  # [m]
FAR = (-0.4, 0.0, 0.05)  # [m] joint 1 turns by pi: ~3.9 s simulated with a smooth reference
BRICK = Brick("b1", 0.05, 0.0, (0.4, -0.2, 0.025))


@pytest.fixture(params=BUS_KINDS)
def harness(request: pytest.FixtureRequest, description) -> Harness:
    with open_harness(request.param, description) as h:
        yield h


def _world(bus: Bus, request: WorldRequest) -> WorldState | ErrorReply:
    """The world reply, or the refusal as an ErrorReply (its text after the bus's prefix)."""
    try:
        return bus.request(KEYS.world, request, WorldState, 2.0)
    except RequestRefusedError as exc:
        return ErrorReply(str(exc).split("refused the request: ", 1)[1])


def test_a_second_planner_is_told_who_holds_the_lease(harness: Harness) -> None:
    harness.client.acquire_lease()
    harness.client.acquire_lease()  # asking again is fine
    with MotionClient(harness.bus, harness.keys, client_id="second") as other:
        with pytest.raises(RobotInUseError, match=f"robot in use by {harness.client.client_id}"):
            other.acquire_lease()
        handle = other.send(ActionName.MOVE_TO, MoveToGoal(0.01, 5.0, position=NEAR))
        assert not handle.accepted
        assert handle.reason == f"robot in use by {harness.client.client_id}"
        refused = _world(harness.bus, WorldRequest((BRICK,), "second"))
        assert isinstance(refused, ErrorReply)
        assert refused.message == f"robot in use by {harness.client.client_id}"
    # the holder is unaffected
    assert harness.client.send(ActionName.MOVE_TO, MoveToGoal(0.01, 5.0, position=NEAR)).accepted
    assert [b.name for b in harness.world((BRICK,)).bricks] == ["b1"]


def test_the_lease_ends_when_its_holder_goes(harness: Harness) -> None:
    first = MotionClient(harness.bus, harness.keys, client_id="first")
    first.acquire_lease()
    with pytest.raises(RobotInUseError, match="robot in use by first"):
        harness.client.acquire_lease()
    first.close()  # its liveliness token goes, and the lease with it

    def free() -> bool:
        try:
            harness.client.acquire_lease()
        except RobotInUseError:
            return False
        return True

    assert harness.bus.wait_until(free, WAIT)


def test_the_world_cannot_change_without_the_lease(harness: Harness) -> None:
    refused = _world(harness.bus, WorldRequest((BRICK,), harness.client.client_id))
    assert isinstance(refused, ErrorReply)
    assert "take the robot's lease" in refused.message
    assert harness.world().bricks == ()  # reading it needs no lease


@pytest.mark.parametrize(
    ("brick", "message"),
    [
        (Brick("huge", 1e300, 0.0, (0.4, 0.0, 0.5)), "size must be in (0, 0.2] m"),
        (Brick("sunk", 0.05, 0.0, (0.4, 0.0, -0.1)), "must lie above the table"),
        (Brick("away", 0.05, 0.0, (40.0, 0.0, 0.025)), "must lie above the table"),
    ],
)
def test_absurd_bricks_are_refused(harness: Harness, brick: Brick, message: str) -> None:
    harness.client.acquire_lease()
    refused = _world(harness.bus, WorldRequest((brick,), harness.client.client_id))
    assert isinstance(refused, ErrorReply)
    assert message in refused.message


def test_only_the_client_that_sent_a_goal_may_cancel_it(harness: Harness) -> None:
    goal = MoveToGoal(0.01, 20.0, ReferenceKind.SMOOTH, position=FAR)
    handle = harness.client.send(ActionName.MOVE_TO, goal)
    assert handle.accepted
    key = harness.keys.action("move_to", "cancel")
    for spoofed in ("", "someone-else"):
        reply = harness.bus.request(
            key, CancelRequest(handle.goal_id, spoofed), CancelResponse, 2.0
        )
        assert reply.code is CancelCode.REJECTED
    result = harness.result(handle)
    assert result.status is GoalStatus.SUCCEEDED


@pytest.mark.zenoh
def test_a_raw_peer_can_neither_cancel_a_victims_goal_nor_swap_its_bricks(tmp_path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with spawner(tmp_path) as spawn:
        robot = spawn("robot", "robot", "--listen", endpoint, "--speed", "10")
        robot.wait_for_output("Ctrl-C stops")
        with (
            ZenohBus(ZenohOptions(connect=(endpoint,))) as bus,
            MotionClient(bus, KEYS, client_id="victim") as victim,
        ):
            assert victim.wait_for_server(START_TIMEOUT)
            victim.acquire_lease()
            raw = zenoh.open(raw_config(endpoint))
            try:
                seen: list[bytes] = []
                raw.declare_subscriber(
                    KEYS.action("move_to", "feedback"),
                    lambda sample: seen.append(sample.payload.to_bytes()),
                )
                goal = MoveToGoal(0.01, 20.0, ReferenceKind.SMOOTH, position=FAR)
                handle = victim.send(ActionName.MOVE_TO, goal)
                assert handle.accepted, handle.reason
                assert bus.wait_until(lambda: bool(seen), WAIT), "no feedback reached the peer"
                stolen_id = decode(seen[0], Feedback).goal_id
                assert stolen_id == handle.goal_id
                cancel = encode(CancelRequest(stolen_id))
                replies = list(raw.get(KEYS.action("move_to", "cancel"), payload=cancel, timeout=5))
                codes = [decode(r.ok.payload.to_bytes(), CancelResponse).code for r in replies]
                assert codes == [CancelCode.REJECTED]
                swap = json.dumps(
                    {
                        "v": 1,
                        "type": "WorldRequest",
                        "client_id": uuid.uuid4().hex,
                        "bricks": [
                            {"name": "b1", "size": 1e300, "yaw": 0.0, "position": [0.4, 0, 0.5]}
                        ],
                    }
                ).encode()
                replies = list(raw.get(KEYS.world, payload=swap, timeout=5))
                assert len(replies) == 1
                assert decode(replies[0].ok.payload.to_bytes(), ErrorReply).message
            finally:
                raw.close()
            result = victim.wait(handle, WAIT)
            assert result is not None and result.status is GoalStatus.SUCCEEDED, result


@pytest.mark.zenoh
@pytest.mark.slow
def test_a_second_demo_against_a_leased_robot_is_refused_and_the_first_finishes(
    tmp_path: Path,
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with spawner(tmp_path) as spawn:
        # 5x real time: the pyramid's ~45 s simulated leave ~9 s for the others to try
        robot = spawn("robot", "robot", "--listen", endpoint, "--speed", "5")
        robot.wait_for_output("Ctrl-C stops")
        first = spawn(
            "first",
            *("demo", "--pattern", "pyramid", "--connect", endpoint),
            *("--no-figures", "--out", str(tmp_path / "first")),
        )
        first.wait_for_output("SELECT -> PICK")
        second = run_cli(
            *("demo", "--connect", endpoint, "--no-figures", "--out", str(tmp_path / "second")),
        )
        assert second.returncode == 1, second.stderr
        assert second.stderr.startswith("pickplace: robot in use by demo-")
        assert len(second.stderr.strip().splitlines()) == 1
        status = run_cli("status", "--connect", endpoint)
        assert status.returncode == 0, status.stderr
        assert "  lease: held by demo-" in status.stdout
        moved = run_cli("move", *map(str, NEAR), "--connect", endpoint)
        assert moved.returncode == 1
        assert "robot in use by demo-" in moved.stderr
        assert first.popen.wait(timeout=START_TIMEOUT) == 0, first.errors()
        report = json.loads((tmp_path / "first" / "report.json").read_text())
        assert all(b["status"] == "placed" for b in report["bricks"])
        assert "Traceback" not in first.errors() + robot.errors()
