"""One planner at a time: the lease, the world only its holder may change, cancel by owner.

In process over both buses, then a hostile peer against a robot process: a raw Zenoh
peer cancelling another client's goal with the goal id read from the feedback stream and
the client id read from the lease holder's token, replacing the bricks, releasing the
victim's lease, keeping a lease with a liveliness token alone, and a second demo against a
leased robot.
"""

from __future__ import annotations

import json
import time
import uuid
from pathlib import Path

import pytest
import zenoh
from nodes_helpers import BUS_KINDS, Harness, free_port, open_harness
from process_helpers import START_TIMEOUT, run_cli, spawner
from security_helpers import WAIT, raw_config

from pickplace.comm.bus import Bus, Keys, RequestRefusedError
from pickplace.comm.codec import decode, encode
from pickplace.comm.credential import ClientCredential, unproven_message
from pickplace.comm.local_bus import LocalBus
from pickplace.comm.messages import (
    ActionName,
    Brick,
    CancelCode,
    CancelRequest,
    CancelResponse,
    ErrorCode,
    ErrorReply,
    Feedback,
    GoalRequest,
    GoalResponse,
    GoalStatus,
    LeaseAction,
    LeaseRequest,
    LeaseResponse,
    MoveToGoal,
    Result,
    WorldRequest,
    WorldState,
)
from pickplace.comm.zenoh_bus import ZenohBus, ZenohOptions
from pickplace.errors import RobotInUseError
from pickplace.model.reference_kind import ReferenceKind
from pickplace.nodes import lease
from pickplace.nodes.lease import LEASE_ENDED_MESSAGE, LEASE_TERM, LeaseEnd, LeaseKeeper
from pickplace.nodes.motion_client import GoalHandle, MotionClient
from pickplace.task.client_port import LEASE_LOST, ClientPort, PortGoal
from pickplace.task.runner import MoveMotion, OutcomeStatus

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
    with MotionClient(harness.bus, harness.keys) as other:
        with pytest.raises(RobotInUseError, match=f"robot in use by {harness.client.client_id}"):
            other.acquire_lease()
        handle = other.send(ActionName.MOVE_TO, MoveToGoal(0.01, 5.0, position=NEAR))
        assert not handle.accepted
        assert handle.code is ErrorCode.IN_USE  # not BUSY: that is a goal already running
        assert handle.reason == f"robot in use by {harness.client.client_id}"
        refused = _world(
            harness.bus, WorldRequest((BRICK,), other.client_id, other.credential.secret)
        )
        assert isinstance(refused, ErrorReply)
        assert refused.message == f"robot in use by {harness.client.client_id}"
    # the holder is unaffected
    assert harness.client.send(ActionName.MOVE_TO, MoveToGoal(0.01, 5.0, position=NEAR)).accepted
    assert [b.name for b in harness.world((BRICK,)).bricks] == ["b1"]


def test_the_port_acts_on_the_refusal_code_not_its_wording(
    harness: Harness, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The planner's port tells "another planner holds the robot" (IN_USE: the task is over)
    from "nobody holds the lease" (NO_LEASE: take it and send again) by the code alone: both
    refusals reworded, it does the same; and a BUSY refusal (a goal already runs) that reads
    like the in-use one is a plain rejection, not a lost lease."""
    monkeypatch.setattr(lease, "in_use_message", lambda holder: f"the arm belongs to {holder}")
    monkeypatch.setattr(lease, "NO_LEASE_MESSAGE", "lease first, please")
    motion = MoveMotion(MoveToGoal(0.01, 5.0, position=NEAR), "move near")
    holder = harness.client.client_id
    with MotionClient(harness.bus, harness.keys) as other:
        port = ClientPort(other, reconnect=1.0)
        token = port.start(motion)
        assert token.handle.code is ErrorCode.IN_USE
        assert token.handle.reason == f"the arm belongs to {holder}"
        outcome = port.poll(token, 1.0)
        assert outcome is not None and outcome.status is OutcomeStatus.ROBOT_GONE
        assert outcome.code is ErrorCode.IN_USE
        assert outcome.message == f"{LEASE_LOST}: the arm belongs to {holder}"
        assert other.lease_grant == 0  # it did not try to take the robot

        # a goal already running refused with words that read like another's lease
        busy = GoalHandle("g", ActionName.MOVE_TO, motion.goal)
        busy.code, busy.reason = ErrorCode.BUSY, f"robot in use by {holder}"
        outcome = port.poll(PortGoal(motion, busy), 1.0)
        assert outcome is not None and outcome.status is OutcomeStatus.REJECTED
        assert outcome.code is ErrorCode.BUSY and outcome.message == busy.reason

        # a planner whose lease ended with nobody taking it meanwhile: the reworded
        # NO_LEASE refusal makes the port take the lease again and send the goal again
        harness.client.release_lease()
        port = ClientPort(other, reconnect=1.0)
        port.grant = first = other.acquire_lease()
        other.release_lease()
        token = port.start(motion)
        assert token.handle.code is ErrorCode.NO_LEASE
        assert token.handle.reason == "lease first, please"
        assert port.poll(token, 0.0) is None  # taken, sent again, running
        assert other.lease_grant == port.grant == first + 1 and token.handle.accepted
        result = other.wait(token.handle, 20.0)
        assert result is not None and result.status is GoalStatus.SUCCEEDED


def test_the_lease_ends_when_its_holder_goes(harness: Harness) -> None:
    harness.client.release_lease()
    first = MotionClient(harness.bus, harness.keys)
    first.acquire_lease()
    with pytest.raises(RobotInUseError, match=f"robot in use by {first.client_id}"):
        harness.client.acquire_lease()
    first.close()  # its liveliness token goes, and the lease with it

    def free() -> bool:
        try:
            harness.client.acquire_lease()
        except RobotInUseError:
            return False
        return True

    assert harness.bus.wait_until(free, WAIT)


def test_neither_goals_nor_the_world_without_the_lease(harness: Harness) -> None:
    client = harness.client
    client.release_lease()
    handle = client.send(ActionName.MOVE_TO, MoveToGoal(0.01, 5.0, position=NEAR))
    assert not handle.accepted and handle.code is ErrorCode.NO_LEASE
    assert handle.reason == "take the robot's lease before sending goals"
    refused = _world(
        harness.bus, WorldRequest((BRICK,), client.client_id, client.credential.secret)
    )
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
    client = harness.client
    refused = _world(
        harness.bus, WorldRequest((brick,), client.client_id, client.credential.secret)
    )
    assert isinstance(refused, ErrorReply)
    assert message in refused.message


def test_only_the_client_that_sent_a_goal_may_cancel_it(harness: Harness) -> None:
    goal = MoveToGoal(0.01, 20.0, ReferenceKind.SMOOTH, position=FAR)
    handle = harness.client.send(ActionName.MOVE_TO, goal)
    assert handle.accepted
    key = harness.keys.action("move_to", "cancel")
    # no id, another id, and the sender's own (public) id with a guessed secret
    victim = harness.client.client_id
    for spoofed, secret in (("", ""), ("someone-else", ""), (victim, ""), (victim, "0" * 64)):
        reply = harness.bus.request(
            key, CancelRequest(handle.goal_id, spoofed, secret), CancelResponse, 2.0
        )
        assert reply.code is CancelCode.REJECTED
    result = harness.result(handle)
    assert result.status is GoalStatus.SUCCEEDED


def test_nothing_is_done_under_a_public_id_without_its_secret(harness: Harness) -> None:
    """The holder's id is public (its token, `robot in use by`); its secret is not."""
    victim = harness.client
    victim.acquire_lease()
    victim_id = victim.client_id
    forged = "f" * 64
    goal = harness.goal_request(
        ActionName.MOVE_TO,
        GoalRequest(uuid.uuid4().hex, victim_id, MoveToGoal(0.01, 5.0, position=NEAR), forged),
    )
    assert not goal.accepted
    assert goal.code is ErrorCode.WRONG_SECRET
    assert goal.reason == unproven_message(victim_id)
    refused = _world(harness.bus, WorldRequest((BRICK,), victim_id, forged))
    assert isinstance(refused, ErrorReply) and refused.message == unproven_message(victim_id)
    release = LeaseRequest(victim_id, LeaseAction.RELEASE, forged)
    reply = harness.bus.request(harness.keys.lease, release, LeaseResponse, 2.0)
    assert not reply.granted and reply.holder == victim_id
    assert reply.reason == unproven_message(victim_id)
    # the victim still holds the robot and drives it
    with (
        pytest.raises(RobotInUseError, match=victim_id),
        MotionClient(harness.bus, harness.keys) as other,
    ):
        other.acquire_lease()
    assert victim.send(ActionName.MOVE_TO, MoveToGoal(0.01, 5.0, position=NEAR)).accepted


def _eventually(predicate, timeout: float = 5.0) -> bool:
    """Poll `predicate` until true or `timeout` [s] wall passed (the keeper's watcher is a
    thread of its own: nothing on the local bus to spin)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def test_a_lease_not_renewed_ends_though_its_token_stays() -> None:
    """The lease ends one term after the last renewal (on the local bus, a 0.3 s term)."""
    bus = LocalBus()
    keeper = LeaseKeeper(bus, KEYS, term=0.3)
    ended: list[tuple[str, LeaseEnd]] = []
    keeper.on_end(lambda holder, why: ended.append((holder, why)))
    try:
        holder = ClientCredential.new("stalled")
        token = bus.declare_token(KEYS.client_alive(holder.client_id))
        ask = LeaseRequest(holder.client_id, LeaseAction.ACQUIRE, holder.secret)
        granted = bus.request(KEYS.lease, ask, LeaseResponse, 1.0)
        assert granted.granted and granted.term == 0.3
        start = time.monotonic()
        assert _eventually(lambda: keeper.holder == "")
        assert time.monotonic() - start >= 0.3 - 0.05  # a term, less the watcher's period
        assert ended == [(holder.client_id, LeaseEnd.NOT_RENEWED)]
        # an ended lease is not renewed, only granted anew, with the next number
        renew = LeaseRequest(holder.client_id, LeaseAction.RENEW, holder.secret)
        refused = bus.request(KEYS.lease, renew, LeaseResponse, 1.0)
        assert not refused.granted and refused.reason == LEASE_ENDED_MESSAGE
        again = bus.request(KEYS.lease, ask, LeaseResponse, 1.0)
        assert again.granted and (granted.grant, again.grant) == (1, 2)
        assert bus.request(KEYS.lease, renew, LeaseResponse, 1.0).grant == 2
        assert len(ended) == 1
        token.close()
    finally:
        keeper.close()
        bus.close()


def test_renewing_within_the_term_keeps_the_lease() -> None:
    """Renewed 0.25 s after each renewal, a 0.3 s lease holds over four terms, and ends
    one term after the last. On a clock of the test's own: a pause of this process between
    two renewals would otherwise count against the holder."""
    now = [0.0]
    looks = [0]

    def clock() -> float:
        looks[0] += 1
        return now[0]

    def watcher_looked() -> bool:  # three looks at the term since the clock moved
        seen = looks[0]
        return _eventually(lambda: looks[0] >= seen + 3, WAIT)

    bus = LocalBus()
    keeper = LeaseKeeper(bus, KEYS, term=0.3, clock=clock)
    try:
        holder = ClientCredential.new("renewing")
        token = bus.declare_token(KEYS.client_alive(holder.client_id))
        ask = LeaseRequest(holder.client_id, LeaseAction.ACQUIRE, holder.secret)
        renew = LeaseRequest(holder.client_id, LeaseAction.RENEW, holder.secret)
        assert bus.request(KEYS.lease, ask, LeaseResponse, 1.0).grant == 1
        for _ in range(5):  # 1.25 s: four terms
            now[0] += 0.25
            assert watcher_looked()
            assert keeper.holder == holder.client_id
            assert bus.request(KEYS.lease, renew, LeaseResponse, 1.0).grant == 1
        now[0] += 0.25  # within the term: still held
        assert watcher_looked() and keeper.holder == holder.client_id
        now[0] += 0.1  # 0.35 s since the last renewal
        assert _eventually(lambda: keeper.holder == "", WAIT)
        token.close()
    finally:
        keeper.close()
        bus.close()


def test_a_lease_taken_again_is_renewed_again() -> None:
    """The lease ends under a client (here: given back behind its back); its renewer is told
    so and stops; `acquire_lease` then gets the next grant number and a renewer of its own,
    which keeps it over many terms."""
    bus = LocalBus()
    keeper = LeaseKeeper(bus, KEYS, term=0.3)
    try:
        with MotionClient(bus, KEYS) as client:
            assert client.acquire_lease() == 1
            release = LeaseRequest(client.client_id, LeaseAction.RELEASE, client.credential.secret)
            bus.request(KEYS.lease, release, LeaseResponse, 1.0)
            assert _eventually(lambda: client.lease_lost == LEASE_ENDED_MESSAGE)
            assert client.acquire_lease() == 2
            assert client.lease_lost == ""
            deadline = time.monotonic() + 1.5  # five terms
            while time.monotonic() < deadline:
                assert keeper.holder == client.client_id
                time.sleep(0.05)
    finally:
        keeper.close()
        bus.close()


def test_time_the_robot_itself_was_stopped_does_not_end_the_lease() -> None:
    """A clock jump between two looks (this process was stopped) is not the holder's
    silence: the holder gets a fresh term."""
    now = [0.0]
    looks = [0]

    def clock() -> float:
        looks[0] += 1
        return now[0]

    bus = LocalBus()
    keeper = LeaseKeeper(bus, KEYS, term=0.3, clock=clock)
    try:
        holder = ClientCredential.new("holder")
        token = bus.declare_token(KEYS.client_alive(holder.client_id))
        ask = LeaseRequest(holder.client_id, LeaseAction.ACQUIRE, holder.secret)
        assert bus.request(KEYS.lease, ask, LeaseResponse, 1.0).granted
        now[0] = 60.0  # a minute stopped
        seen = looks[0]
        assert _eventually(lambda: looks[0] >= seen + 3)  # the watcher looked
        assert keeper.holder == holder.client_id
        now[0] += 0.25  # then the holder is silent for a normal term: it ends
        seen = looks[0]
        assert _eventually(lambda: looks[0] >= seen + 3)
        assert keeper.holder == holder.client_id
        now[0] += 0.25  # 0.5 s since the fresh term began
        assert _eventually(lambda: keeper.holder == "")
        token.close()
    finally:
        keeper.close()
        bus.close()


@pytest.mark.zenoh
def test_a_raw_peer_can_neither_cancel_a_victims_goal_nor_swap_its_bricks(tmp_path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with spawner(tmp_path) as spawn:
        robot = spawn("robot", "robot", "--listen", endpoint, "--speed", "10")
        robot.wait_for_output("Ctrl-C stops")
        with (
            ZenohBus(ZenohOptions(connect=(endpoint,))) as bus,
            MotionClient(bus, KEYS) as victim,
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
                # the victim's client id, read from the lease holder's token
                holders = list(raw.liveliness().get(KEYS.lease_holders, timeout=5))
                victim_id = str(holders[0].ok.key_expr).rsplit("/", 1)[1]
                assert victim_id == victim.client_id
                for cancel in (CancelRequest(stolen_id), CancelRequest(stolen_id, victim_id)):
                    replies = list(
                        raw.get(KEYS.action("move_to", "cancel"), payload=encode(cancel), timeout=5)
                    )
                    codes = [decode(r.ok.payload.to_bytes(), CancelResponse).code for r in replies]
                    assert codes == [CancelCode.REJECTED]
                release = encode(LeaseRequest(victim_id, LeaseAction.RELEASE))
                replies = list(raw.get(KEYS.lease, payload=release, timeout=5))
                reply = decode(replies[0].ok.payload.to_bytes(), LeaseResponse)
                assert reply.holder == victim_id and "does not prove" in reply.reason
                swap = json.dumps(
                    {
                        "v": 1,
                        "type": "WorldRequest",
                        "client_id": victim_id,
                        "bricks": [
                            {"name": "b1", "size": 1e300, "yaw": 0.0, "position": [0.4, 0, 0.5]}
                        ],
                    }
                ).encode()
                replies = list(raw.get(KEYS.world, payload=swap, timeout=5))
                assert len(replies) == 1
                assert decode(replies[0].ok.payload.to_bytes(), ErrorReply).message
                swap = encode(WorldRequest((BRICK,), victim_id))  # sane bricks, no secret
                replies = list(raw.get(KEYS.world, payload=swap, timeout=5))
                refusal = decode(replies[0].ok.payload.to_bytes(), ErrorReply).message
                assert refusal == unproven_message(victim_id)
            finally:
                raw.close()
            result = victim.wait(handle, WAIT)
            assert result is not None and result.status is GoalStatus.SUCCEEDED, result


@pytest.mark.zenoh
def test_a_token_alone_keeps_no_lease_and_the_holders_goal_is_aborted(tmp_path) -> None:
    """A raw peer takes the lease once with its secret, keeps its liveliness token up and
    never renews (a vanished holder whose id someone else declares a token under looks
    the same): one term later the lease is free and the holder's running goal aborted."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with spawner(tmp_path) as spawn:
        robot = spawn("robot", "robot", "--listen", endpoint, "--speed", "1")
        robot.wait_for_output("Ctrl-C stops")
        raw = zenoh.open(raw_config(endpoint))
        try:
            holder = ClientCredential.new("raw")
            token = raw.liveliness().declare_token(KEYS.client_alive(holder.client_id))
            results: list[bytes] = []
            raw.declare_subscriber(
                KEYS.action("move_to", "result"), lambda s: results.append(s.payload.to_bytes())
            )
            ask = encode(LeaseRequest(holder.client_id, LeaseAction.ACQUIRE, holder.secret))
            no_token = f"client {holder.client_id} holds no liveliness token"
            deadline = time.monotonic() + START_TIMEOUT
            while True:  # asked again while the robot has not seen the new token, as a client is
                asked = time.monotonic()  # the term starts after this, when the robot grants
                replies = list(raw.get(KEYS.lease, payload=ask, timeout=5))
                granted = decode(replies[0].ok.payload.to_bytes(), LeaseResponse)
                if not granted.reason.startswith(no_token):
                    break
                assert time.monotonic() < deadline, "the robot never saw the token"
                time.sleep(0.05)
            assert granted.granted and granted.term == LEASE_TERM, granted
            # a ~4 s move at real time: still running when the term is over
            goal = MoveToGoal(0.01, 60.0, ReferenceKind.SMOOTH, position=FAR)
            while True:  # the motion server watches the tokens apart from the lease
                request = GoalRequest(uuid.uuid4().hex, holder.client_id, goal, holder.secret)
                replies = list(
                    raw.get(KEYS.action("move_to", "send_goal"), payload=encode(request), timeout=5)
                )
                accepted = decode(replies[0].ok.payload.to_bytes(), GoalResponse)
                if accepted.code is not ErrorCode.NOT_ALIVE:
                    break
                assert time.monotonic() < deadline, "the motion server never saw the token"
                time.sleep(0.05)
            assert accepted.accepted, accepted.reason

            def lease_free() -> bool:
                return not list(raw.liveliness().get(KEYS.lease_holders, timeout=5))

            deadline = asked + LEASE_TERM + WAIT
            while not lease_free():
                assert time.monotonic() < deadline, "the lease outlived its term"
                time.sleep(0.1)
            assert time.monotonic() - asked >= LEASE_TERM - 0.2
            # the robot frees the lease, then aborts the goal and publishes its result
            assert _eventually(lambda: bool(results), WAIT), "no result within the deadline"
            ended = [decode(r, Result) for r in results]
            assert [r.goal_id for r in ended] == [request.goal_id]
            assert ended[0].status is GoalStatus.ABORTED
            assert ended[0].code is ErrorCode.LEASE_ENDED
            assert ended[0].message == (
                f"lease of client {holder.client_id} ended: not renewed within its term"
            )
            # the robot is free for the next planner
            with (
                ZenohBus(ZenohOptions(connect=(endpoint,))) as bus,
                MotionClient(bus, KEYS) as next_,
            ):
                assert next_.wait_for_server(START_TIMEOUT)
                next_.acquire_lease()
            token.undeclare()
        finally:
            raw.close()


@pytest.mark.zenoh
@pytest.mark.slow
def test_a_second_demo_against_a_leased_robot_is_refused_and_the_first_finishes(
    tmp_path: Path,
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with spawner(tmp_path) as spawn:
        # 2x real time: the pyramid's ~45 s simulated leave ~22 s for the three others to
        # start and try, each a new interpreter (several seconds apiece on a busy machine)
        robot = spawn("robot", "robot", "--listen", endpoint, "--speed", "2")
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
