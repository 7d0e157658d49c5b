"""The network boundary of `pickplace robot`: a raw peer on plain TCP moves nothing.

First in process, the network side played by a second LocalBus; then for real: the robot
process listens on 127.0.0.1 without TLS, and a plain zenoh-python session (no
pickplace code but the encoder of well-formed packets) puts what the robot's own nodes
exchange in process: a joint command that the robot's checks would allow, a gripper command,
a forged joint state from the far future. None of it reaches the nodes: the arm keeps its
reference, a victim's running goal is not disturbed, and the robot stays available.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh
from nodes_helpers import free_port
from process_helpers import START_TIMEOUT, Process, spawner
from security_helpers import WAIT, StateWatch, raw_config

from pickplace.comm.bus import Keys
from pickplace.comm.codec import decode, encode
from pickplace.comm.local_bus import LocalBus
from pickplace.comm.messages import (
    ActionName,
    GoalStatus,
    GripAction,
    GripCommand,
    JointCommand,
    JointState,
    MoveToGoal,
    ReferenceMode,
)
from pickplace.comm.zenoh_bus import ZenohBus, ZenohOptions
from pickplace.model.loader import load_description
from pickplace.model.reference_kind import ReferenceKind
from pickplace.nodes.boundary import NetworkBoundary
from pickplace.nodes.motion_client import MotionClient
from pickplace.nodes.system import RobotSide, start_robot_side

KEYS = Keys("crane")
NEAR = (0.4, 0.1, 0.05)  # [m] reachable at table height
FAR = (-0.4, 0.0, 0.05)  # [m] joint 1 turns by pi: ~3.9 s simulated with a smooth reference


def _forged_state() -> bytes:
    zeros = (0.0,) * 6
    return encode(JointState(1e9, zeros, zeros, zeros, zeros, (False,) * 6))


def _safe_command() -> bytes:
    """A MOVE the robot's own checks would let through: joint 1 turned by 1 rad."""
    q = np.array(load_description().rest_q, dtype=float)
    q[0] += 1.0
    return encode(JointCommand(ReferenceMode.MOVE, ReferenceKind.STEP, tuple(q.tolist())))


def _start(spawn) -> tuple[Process, str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    robot = spawn("robot", "robot", "--listen", endpoint, "--speed", "10")
    robot.wait_for_output("Ctrl-C stops")
    return robot, endpoint


@contextlib.contextmanager
def _bridged(description) -> Iterator[tuple[LocalBus, RobotSide]]:
    """The robot side on its own bus, bridged to a second LocalBus standing in for the
    network (inline and deterministic; the Zenoh tests below use the real thing)."""
    local, network = LocalBus(), LocalBus()
    side = start_robot_side(local, KEYS, description)
    boundary = NetworkBoundary(local, network, KEYS)
    network.add_spinner(side.robot.tick)
    try:
        yield network, side
    finally:
        boundary.close()
        side.close()
        local.close()
        network.close()


def test_only_the_action_interface_crosses_the_boundary(description) -> None:
    with _bridged(description) as (network, side):
        states: list[JointState] = []
        network.subscribe(KEYS.joint_state, JointState, states.append)
        with MotionClient(network, KEYS) as client:
            assert client.wait_for_server(WAIT)
            client.acquire_lease()
            # what the robot's nodes exchange, put on the network side, reaches nobody
            q = np.array(description.rest_q, dtype=float)
            q[0] += 1.0
            network.publish(
                KEYS.joint_command,
                JointCommand(ReferenceMode.MOVE, ReferenceKind.STEP, tuple(q.tolist())),
            )
            network.publish(KEYS.grip_command, GripCommand(1, GripAction.CLOSE))
            for _ in range(25):
                side.robot.tick()
            assert states[-1].q_ref == tuple(description.rest_q)
            assert states[-1].grip_seq == 0
            # the actions do cross, and their feedback and result come back
            handle = client.send(ActionName.MOVE_TO, MoveToGoal(0.01, 10.0, position=NEAR))
            assert handle.accepted, handle.reason
            result = client.wait(handle, WAIT)
            assert result is not None and result.status is GoalStatus.SUCCEEDED
            assert handle.feedback
            holders: list[tuple[str, bool]] = []
            network.watch_tokens(KEYS.lease_holders, lambda k, a: holders.append((k, a)))
            assert holders == [(KEYS.lease_holder(client.client_id), True)]
        # the client's token went on the network side: the lease ends on the robot side
        assert side.lease.holder == ""
        assert holders[-1] == (KEYS.lease_holder(client.client_id), False)


@pytest.mark.zenoh
def test_commands_put_by_a_raw_peer_reach_nobody(tmp_path) -> None:
    with spawner(tmp_path) as spawn:
        robot, endpoint = _start(spawn)
        session = zenoh.open(raw_config(endpoint))
        try:
            watch = StateWatch(session)
            session.declare_subscriber(KEYS.joint_state, watch.on_sample)
            assert watch.wait_for(1, START_TIMEOUT)
            before = decode(watch.payloads[-1], JointState)
            session.put(KEYS.joint_command, _safe_command())
            session.put(KEYS.grip_command, encode(GripCommand(1, GripAction.CLOSE)))
            session.put(KEYS.joint_state, _forged_state())
            assert watch.wait_for(len(watch.payloads) + 50)
            after = decode(watch.payloads[-1], JointState)
        finally:
            session.close()
        assert 0.9 < after.t - before.t < 1e3  # its own clock, not the forged one
        assert after.q_ref == before.q_ref
        assert after.grip_seq == before.grip_seq == 0
        assert float(np.max(np.abs(np.subtract(after.q, before.q)))) < 1e-3
        assert "refused joint command" not in robot.errors()  # it never got that far


@pytest.mark.zenoh
def test_a_forged_joint_state_does_not_abort_a_victims_goal(tmp_path) -> None:
    with spawner(tmp_path) as spawn:
        _, endpoint = _start(spawn)
        with (
            ZenohBus(ZenohOptions(connect=(endpoint,))) as bus,
            MotionClient(bus, KEYS) as victim,
        ):
            assert victim.wait_for_server(START_TIMEOUT)
            victim.acquire_lease()
            raw = zenoh.open(raw_config(endpoint))
            try:
                goal = MoveToGoal(0.01, 20.0, ReferenceKind.SMOOTH, position=FAR)
                handle = victim.send(ActionName.MOVE_TO, goal)
                assert handle.accepted, handle.reason
                assert bus.wait_until(lambda: len(handle.feedback) >= 3, WAIT)
                for _ in range(5):
                    raw.put(KEYS.joint_state, _forged_state())
            finally:
                raw.close()
            result = victim.wait(handle, WAIT)
            assert result is not None
            assert result.status is GoalStatus.SUCCEEDED, result
            assert result.duration < 20.0


@pytest.mark.zenoh
def test_a_second_robot_of_the_same_name_refuses_to_start(tmp_path) -> None:
    with spawner(tmp_path) as spawn:
        first, endpoint = _start(spawn)
        second = spawn(
            "second",
            *("robot", "--connect", endpoint, "--listen", f"tcp/127.0.0.1:{free_port()}"),
        )
        assert second.popen.wait(timeout=START_TIMEOUT) == 2
        assert second.errors().strip() == (
            "pickplace: error: a robot named 'crane' already runs on this network; "
            "give this one another --name"
        )
        other = spawn(
            "other",
            *("robot", "--connect", endpoint, "--listen", f"tcp/127.0.0.1:{free_port()}"),
            *("--name", "crane2"),
        )
        other.wait_for_output("Ctrl-C stops")  # another name is fine
        assert first.popen.poll() is None
