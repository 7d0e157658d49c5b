"""--record: the MCAP file, read back with independent readers (mcap + mcap-ros2-support,
and rosbags' MCAP reader).

The CDR bytes and the message definitions are checked against rosbags' own; the file's
content against what the run itself saw (its joint states, transitions and final world),
the arm's kinematics and `pickplace urdf`.
"""

from __future__ import annotations

import io
import itertools
import signal
import struct
import subprocess
import sys
import time
import zlib
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, DataEnd
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2.storage_mcap import McapReader
from rosbags.typesys import Stores, get_typestore

from pickplace.cli.main import main
from pickplace.comm.messages import JointState
from pickplace.model.brick import Brick
from pickplace.model.loader import load_arm
from pickplace.nodes.system import InProcessSystem
from pickplace.recording.mcap_recording import (
    STATUS_COLOURS,
    DemoRecorder,
    MarkerSpec,
    McapRecording,
    encode_joint_state,
    encode_marker_array,
    encode_string,
    encode_tf,
    goal_marker,
    type_definitions,
)
from pickplace.run.options import TaskOptions
from pickplace.run.task_run import run_task
from pickplace.task.pattern import load_pattern

STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types


def read_mcap(path: Path) -> tuple[dict[str, list[tuple[int, object]]], dict[str, str], str]:
    """{topic: [(log time, decoded message)]}, {topic: schema name}, the profile."""
    by_topic: dict[str, list[tuple[int, object]]] = {}
    types: dict[str, str] = {}
    with path.open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        profile = reader.get_header().profile
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            by_topic.setdefault(channel.topic, []).append((message.log_time, decoded))
            types[channel.topic] = schema.name
            assert channel.message_encoding == "cdr"
    return by_topic, types, profile


# -- the CDR bytes against rosbags' serializer ----------------------------------------------


def _stamp(ns: int) -> object:
    return T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def test_joint_state_bytes_equal_rosbags() -> None:
    rng = np.random.default_rng(1)
    names = ["j1", "joint_two", "j3", "j4", "j5", "j6"]
    for ns in (0, 1_020_000_000, 25_460_000_001):
        q, qd, tau = (rng.normal(size=6) for _ in range(3))
        header = T["std_msgs/msg/Header"](stamp=_stamp(ns), frame_id="")
        expected = STORE.serialize_cdr(
            T["sensor_msgs/msg/JointState"](
                header=header, name=names, position=q, velocity=qd, effort=tau
            ),
            "sensor_msgs/msg/JointState",
        )
        assert encode_joint_state(ns, names, q, qd, tau) == bytes(expected)
        only_position = STORE.serialize_cdr(
            T["sensor_msgs/msg/JointState"](
                header=header, name=names, position=q, velocity=np.zeros(0), effort=np.zeros(0)
            ),
            "sensor_msgs/msg/JointState",
        )
        assert encode_joint_state(ns, names, q) == bytes(only_position)


def test_tf_and_string_bytes_equal_rosbags() -> None:
    rng = np.random.default_rng(2)
    parents, children = ["base_link", "link1", "l2"], ["link1", "l2", "ee"]
    poses = [rng.normal(size=7).tolist() for _ in parents]
    ns = 3_500_000_000
    tfs = [
        T["geometry_msgs/msg/TransformStamped"](
            header=T["std_msgs/msg/Header"](stamp=_stamp(ns), frame_id=p),
            child_frame_id=c,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=v[0], y=v[1], z=v[2]),
                rotation=T["geometry_msgs/msg/Quaternion"](x=v[3], y=v[4], z=v[5], w=v[6]),
            ),
        )
        for p, c, v in zip(parents, children, poses, strict=True)
    ]
    expected = STORE.serialize_cdr(
        T["tf2_msgs/msg/TFMessage"](transforms=tfs), "tf2_msgs/msg/TFMessage"
    )
    assert encode_tf(ns, parents, children, poses) == bytes(expected)
    for text in ("", "pick b1", "<robot>\u00e9</robot>"):
        msg = T["std_msgs/msg/String"](data=text)
        assert encode_string(text) == bytes(STORE.serialize_cdr(msg, "std_msgs/msg/String"))


def _rosbags_marker(ns: int, m: MarkerSpec) -> object:
    empty = np.zeros(0, np.uint8)
    return T["visualization_msgs/msg/Marker"](
        header=T["std_msgs/msg/Header"](stamp=_stamp(ns), frame_id="base_link"),
        ns=m.ns,
        id=m.id,
        type=m.type,
        action=0,
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=m.pose[0], y=m.pose[1], z=m.pose[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](
                x=m.pose[3], y=m.pose[4], z=m.pose[5], w=m.pose[6]
            ),
        ),
        scale=T["geometry_msgs/msg/Vector3"](x=m.scale[0], y=m.scale[1], z=m.scale[2]),
        color=T["std_msgs/msg/ColorRGBA"](*m.color),
        lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
        frame_locked=False,
        points=[T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]) for p in m.points],
        colors=[],
        texture_resource="",
        texture=T["sensor_msgs/msg/CompressedImage"](
            header=T["std_msgs/msg/Header"](stamp=_stamp(0), frame_id=""), format="", data=empty
        ),
        uv_coordinates=[],
        text=m.text,
        mesh_resource="",
        mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=empty),
        mesh_use_embedded_materials=False,
    )


def test_marker_array_bytes_equal_rosbags() -> None:
    cube = MarkerSpec(
        "bricks",
        3,
        1,
        (0.4, -0.2, 0.025, 0, 0, 0.1, 0.99),
        (0.05,) * 3,
        STATUS_COLOURS["held"],
        "b4",
    )
    goal = goal_marker(7, Brick("g", 0.05, 0.3, (0.4, 0.2, 0.075)))
    ns = 12_345_678_901
    expected = STORE.serialize_cdr(
        T["visualization_msgs/msg/MarkerArray"](
            markers=[_rosbags_marker(ns, cube), _rosbags_marker(ns, goal)]
        ),
        "visualization_msgs/msg/MarkerArray",
    )
    assert encode_marker_array(ns, "base_link", [cube, goal]) == bytes(expected)


def test_shipped_type_definitions_equal_rosbags() -> None:
    shipped = type_definitions()
    assert set(shipped) == {
        "std_msgs/msg/String",
        "sensor_msgs/msg/JointState",
        "tf2_msgs/msg/TFMessage",
        "visualization_msgs/msg/MarkerArray",
    }
    for kind, text in shipped.items():
        assert text == STORE.generate_msgdef(kind, ros_version=2)[0]


# -- a recorded demo --------------------------------------------------------------------------


class Collector:
    """A RunObserver keeping what the run saw, for comparison with the file."""

    def __init__(self) -> None:
        self.states: list[JointState] = []
        self.transitions: list[str] = []
        self.final: list[Brick] = []

    def start(self, t: float, bricks: Sequence[Brick], goals: Sequence[Brick]) -> None:
        self.goals = list(goals)

    def joint_state(self, state: JointState) -> None:
        self.states.append(state)

    def task_state(self, t: float, state: str, brick: str, statuses: Mapping[str, str]) -> None:
        self.transitions.append(f"{state} {brick}".strip())

    def finish(self, t: float, bricks: Sequence[Brick]) -> None:
        self.final = list(bricks)


@pytest.fixture(scope="module")
def recorded_row(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Collector, dict]:
    """The row demo in process, recorded, with what the planner saw."""
    tmp = tmp_path_factory.mktemp("rec")
    arm = load_arm()
    pattern = load_pattern("row", arm)
    options = TaskOptions()
    collector = Collector()
    path = tmp / "row.mcap"
    with InProcessSystem(arm.description) as system, McapRecording(path, arm.description) as rec:
        report = run_task(
            system.bus,
            system.keys,
            pattern,
            arm.description,
            options,
            [DemoRecorder(rec), collector],
        )
    return path, collector, report


def test_counts_and_types_per_topic(recorded_row) -> None:
    path, seen, report = recorded_row
    messages, types, profile = read_mcap(path)
    assert profile == "ros2"
    assert types == {
        "/robot_description": "std_msgs/msg/String",
        "/joint_states": "sensor_msgs/msg/JointState",
        "/joint_reference": "sensor_msgs/msg/JointState",
        "/tf": "tf2_msgs/msg/TFMessage",
        "/bricks": "visualization_msgs/msg/MarkerArray",
        "/task/state": "std_msgs/msg/String",
    }
    ticks = len(seen.states)
    assert ticks > 1000  # 25 s at 50 Hz
    counts = {topic: len(v) for topic, v in messages.items()}
    assert counts["/robot_description"] == 1
    assert counts["/joint_states"] == counts["/joint_reference"] == counts["/tf"] == ticks
    assert counts["/task/state"] == len(report.transitions)
    # bricks: the first (all), one per carried tick, one per release and status change, the end
    held_ticks = sum(1 for s in seen.states if s.held)
    assert counts["/bricks"] >= 1 + held_ticks + 1
    # the summary section agrees: statistics, one chunk index per chunk, message indexes
    with path.open("rb") as handle:
        summary = make_reader(handle).get_summary()
    assert summary is not None and summary.statistics is not None
    topic_of = {c.id: c.topic for c in summary.channels.values()}
    stats = summary.statistics
    assert {topic_of[c]: n for c, n in stats.channel_message_counts.items() if n} == counts
    assert stats.message_count == sum(counts.values())
    assert stats.chunk_count == len(summary.chunk_indexes) >= 1
    assert stats.message_start_time == min(t for v in messages.values() for t, _ in v)
    assert stats.message_end_time == max(t for v in messages.values() for t, _ in v)


def test_every_crc_is_computed_and_checks_out(recorded_row) -> None:
    path, _, _ = recorded_row
    data = path.read_bytes()
    with path.open("rb") as handle:  # checks each chunk's CRC and the data section's
        records = list(StreamReader(handle, validate_crcs=True).records)
    with path.open("rb") as handle:
        chunks = [r for r in StreamReader(handle, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks and all(c.uncompressed_crc == zlib.crc32(c.data) for c in chunks)
    (data_end,) = [r for r in records if isinstance(r, DataEnd)]
    assert data_end.data_section_crc != 0
    # the footer's summary CRC, by the format's definition: summary start up to the CRC
    summary_start, _, summary_crc = struct.unpack("<QQI", data[-8 - 20 : -8])
    assert summary_crc == zlib.crc32(data[summary_start : len(data) - 8 - 4])
    # a flipped byte inside a chunk is caught
    spoiled = bytearray(data)
    spoiled[len(data) // 3] ^= 0xFF
    with pytest.raises(CRCValidationError):
        list(StreamReader(io.BytesIO(bytes(spoiled)), validate_crcs=True).records)


def test_rosbags_reads_the_same_file(recorded_row) -> None:
    path, seen, _ = recorded_row
    messages, _, _ = read_mcap(path)
    reader = McapReader(path)
    reader.open()
    try:
        counts: Counter[str] = Counter()
        first_positions = []
        for connection, _, raw in reader.messages(reader.connections):
            counts[connection.topic] += 1
            if connection.topic == "/joint_states" and len(first_positions) < 50:
                msg = STORE.deserialize_cdr(raw, connection.msgtype)
                first_positions.append(list(msg.position))
    finally:
        reader.close()
    assert counts == {topic: len(v) for topic, v in messages.items()}
    assert first_positions == [list(s.q) for s in seen.states[:50]]


def test_joint_states_equal_the_runs_log(recorded_row) -> None:
    path, seen, _ = recorded_row
    messages, _, _ = read_mcap(path)
    states = messages["/joint_states"]
    refs = messages["/joint_reference"]
    arm = load_arm()
    names = [j.name for j in arm.description.joints]
    for (log_time, msg), (_, ref), s in zip(states, refs, seen.states, strict=True):
        assert log_time == round(s.t * 1e9)
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == log_time
        assert list(msg.name) == names
        assert list(msg.position) == list(s.q)  # exact: float64 in, float64 out
        assert list(msg.velocity) == list(s.qd)
        assert list(msg.effort) == list(s.tau)
        assert list(ref.position) == list(s.q_ref)


def test_tf_equals_forward_kinematics(recorded_row, dh_frames) -> None:
    path, seen, _ = recorded_row
    messages, _, _ = read_mcap(path)
    arm = load_arm()
    chain = ["base_link", "link1", "link2", "link3", "link4", "link5", "link6", "ee"]
    for (_, tf), state in list(zip(messages["/tf"], seen.states, strict=True))[::25]:
        assert [(t.header.frame_id, t.child_frame_id) for t in tf.transforms] == list(
            itertools.pairwise(chain)
        )
        pose = np.eye(4)
        frames = []
        for t in tf.transforms:
            r, p = t.transform.rotation, t.transform.translation
            M = np.eye(4)
            M[:3, :3] = pin.Quaternion(r.w, r.x, r.y, r.z).toRotationMatrix()
            M[:3, 3] = (p.x, p.y, p.z)
            pose = pose @ M
            frames.append(pose)
        q = np.array(state.q)
        pin.forwardKinematics(arm.model, arm.data, q)
        for i in range(1, 7):  # link i is Pinocchio joint i's frame
            np.testing.assert_allclose(frames[i - 1], arm.data.oMi[i].homogeneous, atol=1e-12)
        np.testing.assert_allclose(frames[-1], arm.fk(q), atol=1e-12)
        np.testing.assert_allclose(frames[-1], dh_frames(q)[6], atol=1e-12)  # DH frame 6


def test_urdf_equals_pickplace_urdf(recorded_row, capsys) -> None:
    path, _, _ = recorded_row
    messages, _, _ = read_mcap(path)
    assert main(["urdf"]) == 0
    assert messages["/robot_description"][0][1].data == capsys.readouterr().out
    first_time = min(t for v in messages.values() for t, _ in v)
    assert messages["/robot_description"][0][0] == first_time  # at the start


def test_task_states_and_bricks(recorded_row) -> None:
    path, seen, report = recorded_row
    messages, _, _ = read_mcap(path)
    assert [m.data for _, m in messages["/task/state"]] == seen.transitions
    assert [m.data.split()[0] for _, m in messages["/task/state"]] == [
        tr.target.value for tr in report.transitions
    ]
    assert "pick b1" in seen.transitions
    bricks = messages["/bricks"]
    first = {(m.ns, m.id): m for m in bricks[0][1].markers}
    assert len(first) == 8  # 4 bricks and 4 goal outlines
    assert all(len(m.points) == 24 for (ns, _), m in first.items() if ns == "goals")
    last: dict[tuple[str, int], object] = {}
    for _, array in bricks:
        for m in array.markers:
            last[(m.ns, m.id)] = m
    final = {b.name: b for b in seen.final}
    placed = STATUS_COLOURS["placed"]
    for (ns, _), m in last.items():
        if ns != "bricks":
            continue
        p = m.pose.position
        assert (p.x, p.y, p.z) == final[m.text].position  # the robot's own final world
        assert (m.color.r, m.color.g, m.color.b) == pytest.approx(placed[:3], abs=1e-6)
    # while carried, a brick's marker follows the ee: its centre half an edge below it
    arm = load_arm()
    by_time = {round(s.t * 1e9): s for s in seen.states}
    carried = 0
    for log_time, array in bricks:
        state = by_time.get(log_time)
        for m in array.markers:
            if state is not None and state.held == m.text and m.ns == "bricks":
                ee = arm.ee_position(np.array(state.q))
                p = m.pose.position
                np.testing.assert_allclose((p.x, p.y, p.z), ee - (0, 0, 0.025), atol=1e-12)
                assert (m.color.r, m.color.g, m.color.b) == pytest.approx(
                    STATUS_COLOURS["held"][:3], abs=1e-6
                )
                carried += 1
    assert carried == sum(1 for s in seen.states if s.held)


# -- the command, its errors and bad endings --------------------------------------------------


def test_record_into_missing_folder_is_refused(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    assert (
        main(
            ["demo", "--no-figures", "--out", str(out), "--record", str(tmp_path / "no" / "r.mcap")]
        )
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not exist" in err[0]
    assert main(["demo", "--no-figures", "--out", str(out), "--record", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is a folder" in err[0]
    assert not (out / "report.json").exists()


def _demo(tmp_path: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "pickplace",
            "demo",
            "--no-figures",
            "--out",
            str(tmp_path / "out"),
            "--record",
            str(tmp_path / "run.mcap"),
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_line(proc: subprocess.Popen[str], needle: str, deadline: float) -> None:
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if needle in line:
            return
        if not line and proc.poll() is not None:
            break
    raise AssertionError(f"no line with {needle!r} in time")


@pytest.mark.slow
def test_ctrl_c_leaves_a_complete_recording(tmp_path: Path) -> None:
    proc = _demo(tmp_path, "--speed", "4")
    try:
        _wait_for_line(proc, "-> PLACE", time.monotonic() + 30)
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=60)
    finally:
        proc.kill()
    messages, _, _ = read_mcap(tmp_path / "run.mcap")
    states = [m.data for _, m in messages["/task/state"]]
    assert any(s.startswith("setdown") or s.startswith("rest") for s in states)
    assert states[-1] == "finished"
    assert len(messages["/joint_states"]) == len(messages["/tf"]) > 10
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".run.mcap")]


def test_a_run_refused_before_it_starts_leaves_no_file(tmp_path: Path, capsys) -> None:
    record = tmp_path / "r.mcap"
    argv = ["demo", "--no-figures", "--out", str(tmp_path), "--record", str(record)]
    assert main([*argv, "--pattern", str(tmp_path / "missing.toml")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


@pytest.mark.zenoh
@pytest.mark.slow
def test_robot_and_demo_over_zenoh_both_record(tmp_path: Path) -> None:
    from nodes_helpers import free_port, loopback_endpoint

    endpoint = loopback_endpoint(free_port())
    robot_file, demo_file = tmp_path / "robot.mcap", tmp_path / "demo.mcap"
    robot = subprocess.Popen(
        [sys.executable, "-m", "pickplace", "robot", "--listen", endpoint, "--speed", "10",
         "--record", str(robot_file)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        _wait_for_line(robot, "Ctrl-C stops", time.monotonic() + 30)
        demo = subprocess.run(
            [sys.executable, "-m", "pickplace", "demo", "--connect", endpoint, "--pattern",
             "tower", "--no-figures", "--out", str(tmp_path / "out"), "--record", str(demo_file)],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert demo.returncode == 0, demo.stderr
        robot.send_signal(signal.SIGINT)
        out, err = robot.communicate(timeout=30)
        assert robot.returncode == 0, err
        assert f"recorded {robot_file}" in out
    finally:
        robot.kill()
    on_robot, _, _ = read_mcap(robot_file)
    on_demo, _, _ = read_mcap(demo_file)
    assert "/task/state" not in on_robot and len(on_demo["/task/state"]) > 5
    robot_states = {t: m for t, m in on_robot["/joint_states"]}
    assert len(robot_states) > len(on_demo["/joint_states"]) > 500
    for t, m in on_demo["/joint_states"]:  # every state the planner got, as the robot had it
        assert list(robot_states[t].position) == list(m.position)
    assert on_robot["/robot_description"][0][1].data == on_demo["/robot_description"][0][1].data

    def final(messages: dict) -> dict[str, tuple[float, float, float]]:
        where = {}
        for _, array in messages["/bricks"]:
            for m in array.markers:
                if m.ns == "bricks":
                    where[m.text] = (m.pose.position.x, m.pose.position.y, m.pose.position.z)
        return where

    assert final(on_robot) == final(on_demo)  # the robot's world and the planner's tracking


@pytest.mark.zenoh
@pytest.mark.slow
def test_robot_lost_mid_run_still_leaves_a_complete_recording(tmp_path: Path) -> None:
    from nodes_helpers import free_port, loopback_endpoint

    endpoint = loopback_endpoint(free_port())
    robot = subprocess.Popen(
        [sys.executable, "-m", "pickplace", "robot", "--listen", endpoint, "--speed", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    record = tmp_path / "lost.mcap"
    demo = subprocess.Popen(
        [sys.executable, "-m", "pickplace", "demo", "--connect", endpoint, "--no-figures",
         "--out", str(tmp_path / "out"), "--record", str(record)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        _wait_for_line(robot, "Ctrl-C stops", time.monotonic() + 30)
        _wait_for_line(demo, "-> PLACE", time.monotonic() + 60)
        robot.kill()  # the robot is lost mid-task
        robot.wait(10)
        _, err = demo.communicate(timeout=120)
    finally:
        robot.kill()
        demo.kill()
    assert demo.returncode == 1, err  # ran: the bricks not placed end 'robot lost'
    assert "Traceback" not in err
    messages, _, _ = read_mcap(record)  # complete: the reader needs its summary and footer
    assert len(messages["/robot_description"]) == 1
    assert len(messages["/joint_states"]) == len(messages["/tf"]) > 50
    assert messages["/task/state"][0][1].data == "pick b1"
