"""`pickplace replay`: a recorded demo gives back its figures' data; bad files get exit 2."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pytest

from pickplace.cli.main import main
from pickplace.comm.messages import JointState
from pickplace.model.brick import Brick
from pickplace.model.loader import load_arm
from pickplace.nodes.system import InProcessSystem
from pickplace.recording.mcap_recording import DemoRecorder, McapRecording
from pickplace.recording.replay import load_recording
from pickplace.run.options import TaskOptions
from pickplace.run.state_recorder import Recorder
from pickplace.run.task_run import run_task
from pickplace.task.pattern import load_pattern
from pickplace.view.figures import joint_figure, torque_figure


class Seen:
    """A RunObserver keeping the run's joint states, transitions and final bricks."""

    def __init__(self) -> None:
        self.recorder = Recorder()
        self.recorder.recording = True
        self.transitions: list[tuple[float, str, str]] = []
        self.final: list[Brick] = []
        self.goals: list[Brick] = []

    def start(self, t: float, bricks: Sequence[Brick], goals: Sequence[Brick]) -> None:
        self.goals = list(goals)

    def joint_state(self, state: JointState) -> None:
        self.recorder.add(state)

    def task_state(self, t: float, state: str, brick: str, statuses: Mapping[str, str]) -> None:
        self.transitions.append((t, state, brick))

    def finish(self, t: float, bricks: Sequence[Brick]) -> None:
        self.final = list(bricks)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Seen, dict]:
    tmp = tmp_path_factory.mktemp("replay")
    arm = load_arm()
    pattern = load_pattern("tower", arm)
    options = TaskOptions()
    seen = Seen()
    path = tmp / "tower.mcap"
    with InProcessSystem(arm.description) as system, McapRecording(path, arm.description) as rec:
        report = run_task(
            system.bus, system.keys, pattern, arm.description, options, [DemoRecorder(rec), seen]
        )
    return path, seen, report


def _lines(fig) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(line.get_xdata(), line.get_ydata()) for ax in fig.axes for line in ax.get_lines()]


def test_replay_reproduces_the_figures_data(recorded) -> None:
    path, seen, report = recorded
    arm = load_arm()
    replay = load_recording(path, arm)
    original = seen.recorder.log(arm)
    np.testing.assert_allclose(replay.log.t, original.t, rtol=0, atol=1e-9)  # ns stamps
    for name in ("q", "qd", "q_ref", "tau", "ee"):
        np.testing.assert_array_equal(getattr(replay.log, name), getattr(original, name))
    events = [(t, s.upper()) for t, s, _ in seen.transitions if s != "select"]
    assert [s for _, s in replay.events()] == [s for _, s in events]
    np.testing.assert_allclose([t for t, _ in replay.events()], [t for t, _ in events], atol=1e-9)
    assert [s for _, s, _ in replay.transitions] == [tr.target.value for tr in report.transitions]
    for draw in (joint_figure, torque_figure):
        a, b = _lines(draw(original, events)), _lines(draw(replay.log, replay.events()))
        assert len(a) == len(b) > 3
        for (xa, ya), (xb, yb) in zip(a, b, strict=True):
            np.testing.assert_allclose(np.asarray(xb, float), np.asarray(xa, float), atol=1e-9)
            np.testing.assert_array_equal(np.asarray(yb, float), np.asarray(ya, float))
    # the scene: the bricks where the robot says they ended, the goals as planned
    final = {b.name: b for b in seen.final}
    assert {b.name for b in replay.bricks} == set(final)
    for brick in replay.bricks:
        assert brick.position == final[brick.name].position
        assert brick.size == pytest.approx(final[brick.name].size, abs=1e-12)
        assert brick.yaw == pytest.approx(final[brick.name].yaw, abs=1e-9)
    assert len(replay.goals) == len(seen.goals)
    for goal, planned in zip(replay.goals, seen.goals, strict=True):
        assert goal.name == planned.name
        np.testing.assert_allclose(goal.position, planned.position, atol=1e-12)
        assert goal.size == pytest.approx(planned.size, abs=1e-12)


def test_replay_command_writes_the_figures(recorded, tmp_path: Path, capsys) -> None:
    path, seen, _ = recorded
    out = tmp_path / "figs"
    assert main(["replay", str(path), "--out", str(out)]) == 0
    for name in ("joints.png", "torques.png", "scene.png"):
        data = (out / name).read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) > 10_000
    assert f"{len(seen.recorder.states)} joint states" in capsys.readouterr().out


@pytest.mark.parametrize("spelling", ["same path", "dot in the path", "symbolic link", "hard link"])
def test_a_recording_among_the_replays_own_outputs_is_refused_untouched(
    recorded, tmp_path: Path, capsys, spelling: str
) -> None:
    """The recording is (another name of) one of the figures replay writes in --out: it
    would be read and then overwritten. One line naming it, exit 2, nothing written, the
    recording as it was, however the path is spelled."""
    path, _, _ = recorded
    out = tmp_path / "out"
    out.mkdir()
    figure = out / ("torques.png" if spelling == "hard link" else "scene.png")
    figure.write_bytes(path.read_bytes())
    given = {
        "same path": figure,
        "dot in the path": Path(f"{out}/./{figure.name}"),
        "symbolic link": tmp_path / "link.mcap",
        "hard link": tmp_path / "hard.mcap",
    }[spelling]
    if spelling == "symbolic link":
        given.symlink_to(figure)
    elif spelling == "hard link":
        given.hardlink_to(figure)
    assert main(["replay", str(given), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    (line,) = captured.err.strip().splitlines()
    assert line == (
        f"pickplace: error: {given}: is one of the replay's own output files ({out / figure.name})"
    )
    assert figure.read_bytes() == path.read_bytes()
    assert sorted(p.name for p in out.iterdir()) == [figure.name]


def test_the_own_output_check_comes_before_the_recording_is_read(tmp_path: Path, capsys) -> None:
    """Not even an MCAP file: refused as replay's own output, not for what it holds."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "joints.png").write_bytes(b"not an MCAP file")
    assert main(["replay", str(out / "joints.png"), "--out", str(out)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.endswith(f"is one of the replay's own output files ({out / 'joints.png'})")
    assert (out / "joints.png").read_bytes() == b"not an MCAP file"


@pytest.mark.parametrize("damage", ["cut-in-magic", "garbage", "empty", "scrambled"])
def test_unreadable_files_are_refused_with_exit_2(
    recorded, tmp_path: Path, capsys, damage: str
) -> None:
    """Not an MCAP file, or a finished one damaged inside (a cut file, what a killed
    recorder leaves, is replayed as far as it goes: tests/test_recording_crash.py)."""
    path, _, _ = recorded
    data = path.read_bytes()
    bad = tmp_path / "bad.mcap"
    if damage == "cut-in-magic":
        bad.write_bytes(data[:5])
    elif damage == "garbage":
        bad.write_bytes(np.random.default_rng(5).bytes(4096))
    elif damage == "empty":
        bad.write_bytes(b"")
    else:  # 300 bytes in the middle of a chunk overwritten: its CRC no longer matches
        middle = len(data) // 3
        bad.write_bytes(data[:middle] + b"\xff" * 300 + data[middle + 300 :])
    out = tmp_path / "out"
    assert main(["replay", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0], err
    assert not out.exists() or not any(out.iterdir())


def test_a_damaged_end_replays_every_message_with_exit_1(recorded, tmp_path: Path, capsys) -> None:
    """The end magic broken: every message is still there (each chunk's CRC checked), so
    it is replayed whole, and the one line on stderr says the end is not valid."""
    path, seen, _ = recorded
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(path.read_bytes()[:-3] + b"xyz")
    out = tmp_path / "out"
    assert main(["replay", str(bad), "--out", str(out)]) == 1
    captured = capsys.readouterr()
    (line,) = captured.err.strip().splitlines()
    t = seen.recorder.states[-1].t
    assert line == (
        f"{bad}: recording has every message, to t = {t:.2f} s, but no valid end (summary, "
        "footer): it was not finished, or its end is damaged"
    )
    assert f"{len(seen.recorder.states)} joint states" in captured.out
    assert sorted(p.name for p in out.iterdir()) == ["joints.png", "scene.png", "torques.png"]


def test_missing_file_and_wrong_topics_are_refused(tmp_path: Path, capsys) -> None:
    assert main(["replay", str(tmp_path / "none.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err
    # a valid MCAP without joint states
    from pickplace.recording.mcap_file import McapFile

    other = tmp_path / "other.mcap"
    mcap = McapFile(other, "ros2", "test")
    schema = mcap.add_schema("std_msgs/msg/String", "ros2msg", b"string data\n")
    channel = mcap.add_channel("/chatter", schema, "cdr")
    mcap.write(channel, 1, b"\x00\x01\x00\x00\x03\x00\x00\x00hi\x00")
    mcap.close()
    assert main(["replay", str(other), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no /joint_states" in err[0]


def test_replay_reads_another_writers_mcap(tmp_path: Path, capsys) -> None:
    """Not ours: the mcap package's writer (zstd chunks), rosbags' ROS 2 Foxy definitions
    and serializer, joint names in another order, no /joint_reference, no /task/state."""
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_FOXY)  # its Marker has no texture or mesh_file fields
    T = store.types
    arm = load_arm()
    names = [j.name for j in arm.description.joints]
    shuffled = [names[i] for i in (3, 0, 5, 1, 4, 2)]
    rng = np.random.default_rng(7)
    q = arm.description.rest_q + rng.normal(scale=0.1, size=(50, 6))
    path = tmp_path / "foreign.mcap"
    with path.open("wb") as handle:
        writer = Writer(handle)
        writer.start(profile="ros2", library="someone else")
        ids = {}
        for topic, kind in (
            ("/joint_states", "sensor_msgs/msg/JointState"),
            ("/bricks", "visualization_msgs/msg/MarkerArray"),
        ):
            text = store.generate_msgdef(kind, ros_version=2)[0]
            schema = writer.register_schema(kind, "ros2msg", text.encode())
            ids[topic] = writer.register_channel(topic, "cdr", schema)
        for k, row in enumerate(q):
            ns = 1_000_000_000 + k * 20_000_000
            stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            order = [names.index(n) for n in shuffled]
            message = T["sensor_msgs/msg/JointState"](
                header=T["std_msgs/msg/Header"](stamp=stamp, frame_id=""),
                name=shuffled,
                position=row[order],
                velocity=np.zeros(6),
                effort=np.full(6, float(k)),
            )
            data = bytes(store.serialize_cdr(message, "sensor_msgs/msg/JointState"))
            writer.add_message(ids["/joint_states"], log_time=ns, data=data, publish_time=ns)
        marker = T["visualization_msgs/msg/Marker"](
            header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="base_link"),
            ns="bricks", id=0, type=1, action=0,
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=0.4, y=0.1, z=0.025),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
            scale=T["geometry_msgs/msg/Vector3"](x=0.05, y=0.05, z=0.05),
            color=T["std_msgs/msg/ColorRGBA"](r=1.0, g=0.5, b=0.0, a=1.0),
            lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
            frame_locked=False, points=[], colors=[], text="cube", mesh_resource="",
            mesh_use_embedded_materials=False,
        )  # fmt: skip
        data = bytes(
            store.serialize_cdr(
                T["visualization_msgs/msg/MarkerArray"](markers=[marker]),
                "visualization_msgs/msg/MarkerArray",
            )
        )
        writer.add_message(ids["/bricks"], log_time=ns, data=data, publish_time=ns)
        writer.finish()
    replay = load_recording(path, arm)
    np.testing.assert_array_equal(replay.log.q, q)  # back in the description's joint order
    np.testing.assert_array_equal(replay.log.tau[:, 0], np.arange(50.0))
    assert np.isnan(replay.log.q_ref).all() and replay.transitions == ()
    assert replay.bricks == (Brick("cube", 0.05, 0.0, (0.4, 0.1, 0.025)),)
    assert main(["replay", str(path), "--out", str(tmp_path / "figs")]) == 0
    assert (tmp_path / "figs" / "joints.png").stat().st_size > 10_000


def _joint_states_file(path: Path, rows: list[tuple[list[str], list[float]]]) -> Path:
    """An MCAP of /joint_states only, written with the mcap package and rosbags' types."""
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    kind = "sensor_msgs/msg/JointState"
    with path.open("wb") as handle:
        writer = Writer(handle)
        writer.start(profile="ros2", library="test")
        text = store.generate_msgdef(kind, ros_version=2)[0]
        channel = writer.register_channel(
            "/joint_states", "cdr", writer.register_schema(kind, "ros2msg", text.encode())
        )
        for k, (names, position) in enumerate(rows):
            ns = 1_000_000_000 + k * 20_000_000
            stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            message = T[kind](
                header=T["std_msgs/msg/Header"](stamp=stamp, frame_id=""),
                name=names,
                position=np.array(position, dtype=np.float64),
                velocity=np.zeros(len(names)),
                effort=np.zeros(len(names)),
            )
            data = bytes(store.serialize_cdr(message, kind))
            writer.add_message(channel, log_time=ns, data=data, publish_time=ns)
        writer.finish()
    return path


@pytest.mark.parametrize("case", ["joints-change", "absurd-position"])
def test_well_formed_files_with_odd_content_are_refused_in_one_line(
    tmp_path: Path, capsys, case: str
) -> None:
    names = [j.name for j in load_arm().description.joints]
    rest = list(load_arm().description.rest_q)
    if case == "joints-change":  # the second state has three joints, the first six
        rows = [(names, rest), (names[:3], rest[:3])]
    else:  # finite, but no arm turns 1e308 rad (and no figure can show it)
        rows = [(names, rest), (names, [1e308] * 6)]
    path = _joint_states_file(tmp_path / f"{case}.mcap", rows)
    assert main(["replay", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0], err
    assert not (tmp_path / "o").exists() or not list((tmp_path / "o").iterdir())


def test_a_huge_file_is_refused_before_it_is_read(tmp_path: Path, capsys) -> None:
    # sparse: 20 GiB of holes between the magic at both ends, nothing written to disk
    path = tmp_path / "huge.mcap"
    with path.open("wb") as handle:
        handle.write(b"\x89MCAP0\r\n")
        handle.seek(20 * 2**30)
        handle.write(b"\x89MCAP0\r\n")
    assert main(["replay", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "more than the 4 GiB replay reads" in err[0]
