"""Recording a run as one MCAP file in the ROS 2 ecosystem's format (profile ros2, CDR).

Foxglove, Lichtblick and `ros2 bag` open it. Topics, all stamped with the robot's simulated
time (a run starts near t = 0, so the clock reads 1970):

- /robot_description, std_msgs/msg/String: once, the URDF (`pickplace urdf`);
- /joint_states, sensor_msgs/msg/JointState: every tick, q, qd and tau as position,
  velocity and effort;
- /joint_reference, sensor_msgs/msg/JointState: every tick, the controller's reference as
  position (our addition: the joint figures need it);
- /tf, tf2_msgs/msg/TFMessage: every tick, each link's frame in its parent's, base_link,
  link1..link6, ee (the URDF's links);
- /bricks, visualization_msgs/msg/MarkerArray: at the start every brick and goal outline,
  then the bricks that moved or changed status;
- /task/state, std_msgs/msg/String: every transition, "<state>" or "<state> <brick>".

Brick markers: namespace "bricks", one CUBE per brick (id = its index in the pattern, `text`
= its name, colour = its status); goal outlines: namespace "goals", a LINE_LIST per brick in
the goal's frame (its pose = the goal's centre and yaw, the points the cube's edges).

The messages are packed as CDR from fixed templates (pickplace.recording.cdr) and written with
pickplace.recording.mcap_file, both for speed (a tick costs about 20 us here); their definitions are
rosbags' for ROS 2 Jazzy (data/ros2_jazzy_types.json, made by tools/ros2_types.py, checked
by the tests), and the tests check the bytes against rosbags' serializer. The file is
complete whenever the recording is closed, which the demo does on every way out; a process
killed before that leaves it readable up to its last complete chunk (a second of simulated
time at most is lost), see pickplace.recording.mcap_file. A write or the final rename that fails
once the run has started does not stop the run: the recording stops and says which file
holds what (pickplace.recording.outcome).
"""

from __future__ import annotations

import enum
import json
import math
import os
import tempfile
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import pinocchio as pin

from pickplace.comm.messages import JointState
from pickplace.errors import ConfigError, OutputError
from pickplace.model.arm import EE_FRAME, Arm
from pickplace.model.brick import Brick, cube_edges
from pickplace.model.description import RobotDescription
from pickplace.model.urdf import link_name, to_urdf
from pickplace.recording.cdr import CdrTemplate, CdrWriter
from pickplace.recording.mcap_file import McapFile, name_max
from pickplace.recording.outcome import RecordingOutcome
from pickplace.task.brick_tracker import BrickTracker
from pickplace.version import __version__

BASE_FRAME = "base_link"
EE_LINK = "ee"  # the URDF's end-effector link
BRICKS_NS = "bricks"
GOALS_NS = "goals"
GOAL_LINE_WIDTH = 0.003  # [m]


class Topic(enum.Enum):
    """The recording's topics."""

    ROBOT_DESCRIPTION = "/robot_description"
    JOINT_STATES = "/joint_states"
    JOINT_REFERENCE = "/joint_reference"
    TF = "/tf"
    BRICKS = "/bricks"
    TASK_STATE = "/task/state"


class MsgType(enum.Enum):
    """The ROS 2 message types used."""

    STRING = "std_msgs/msg/String"
    JOINT_STATE = "sensor_msgs/msg/JointState"
    TF_MESSAGE = "tf2_msgs/msg/TFMessage"
    MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"


TOPIC_TYPES: Mapping[Topic, MsgType] = {
    Topic.ROBOT_DESCRIPTION: MsgType.STRING,
    Topic.JOINT_STATES: MsgType.JOINT_STATE,
    Topic.JOINT_REFERENCE: MsgType.JOINT_STATE,
    Topic.TF: MsgType.TF_MESSAGE,
    Topic.BRICKS: MsgType.MARKER_ARRAY,
    Topic.TASK_STATE: MsgType.STRING,
}

# RGBA of a brick by status (BrickStatus values; "held" while in the gripper)
STATUS_COLOURS: Mapping[str, tuple[float, float, float, float]] = {
    "pending": (0.95, 0.55, 0.10, 1.0),  # orange
    "held": (0.20, 0.45, 0.95, 1.0),  # blue
    "placed": (0.20, 0.70, 0.25, 1.0),  # green
    "failed": (0.85, 0.15, 0.15, 1.0),  # red
    "skipped": (0.55, 0.55, 0.55, 1.0),  # grey
}
GOAL_COLOUR = (0.10, 0.60, 0.20, 1.0)


def nanoseconds(t: float) -> int:
    """[ns] of simulated time `t` [s] (never negative: MCAP log times are unsigned)."""
    return max(0, round(t * 1e9))


MARKER_CUBE = 1  # visualization_msgs/msg/Marker type constants
MARKER_LINE_LIST = 5
MARKER_ADD = 0


@dataclass(frozen=True)
class MarkerSpec:
    """The fields of a visualization_msgs/msg/Marker this project sets (the rest are empty)."""

    ns: str
    id: int
    type: int  # MARKER_CUBE or MARKER_LINE_LIST
    pose: tuple[float, ...]  # [m, -] position x, y, z, orientation x, y, z, w
    scale: tuple[float, float, float]  # [m] size (CUBE) or line width in x (LINE_LIST)
    color: tuple[float, float, float, float]  # RGBA in [0, 1]
    text: str = ""  # the brick's name
    points: tuple[tuple[float, float, float], ...] = ()  # [m] in the marker's frame


def brick_pose(brick: Brick) -> tuple[float, ...]:
    """(7,) position and quaternion of a brick (a turn by its yaw about z)."""
    half = 0.5 * brick.yaw
    return (*brick.position, 0.0, 0.0, math.sin(half), math.cos(half))


def encode_string(text: str) -> bytes:
    """std_msgs/msg/String as CDR."""
    cdr = CdrWriter()
    cdr.string(text)
    return cdr.data()


def joint_state_template(
    names: Sequence[str],
    position: Sequence[float],
    velocity: Sequence[float] = (),
    effort: Sequence[float] = (),
) -> CdrTemplate:
    """sensor_msgs/msg/JointState; fill(ns, groups): one group per non-empty array."""
    cdr = CdrWriter()
    stamp = cdr.header(0, "")
    cdr.strings(names)
    arrays = [v for v in (position, velocity, effort)]
    groups = [(cdr.float64_sequence(v), len(v)) for v in arrays]
    return CdrTemplate(cdr, [stamp], [g for g in groups if g[1]])


def encode_joint_state(
    ns: int,
    names: Sequence[str],
    position: Sequence[float],
    velocity: Sequence[float] = (),
    effort: Sequence[float] = (),
) -> bytes:
    """sensor_msgs/msg/JointState as CDR, stamped `ns` [ns]."""
    template = joint_state_template(names, position, velocity, effort)
    return template.fill(ns, [v for v in (position, velocity, effort) if len(v)])


def tf_template(parents: Sequence[str], children: Sequence[str]) -> CdrTemplate:
    """tf2_msgs/msg/TFMessage, child in parent; fill(ns, poses): each x, y, z, qx, qy, qz, qw."""
    cdr = CdrWriter()
    cdr.uint32(len(parents))
    stamps, poses = [], []
    for parent, child in zip(parents, children, strict=True):
        stamps.append(cdr.header(0, parent))
        cdr.string(child)
        poses.append((cdr.float64s((0.0,) * 7), 7))  # Vector3 translation, Quaternion rotation
    return CdrTemplate(cdr, stamps, poses)


def encode_tf(
    ns: int, parents: Sequence[str], children: Sequence[str], poses: Sequence[Sequence[float]]
) -> bytes:
    """tf2_msgs/msg/TFMessage as CDR: child in parent, each pose x, y, z, qx, qy, qz, qw."""
    return tf_template(parents, children).fill(ns, poses)


def marker_array_template(frame: str, markers: Sequence[MarkerSpec]) -> CdrTemplate:
    """visualization_msgs/msg/MarkerArray (ROS 2 Jazzy's Marker); fill(ns, poses): the
    markers' poses (7 each), everything else as in `markers`."""
    cdr = CdrWriter()
    cdr.uint32(len(markers))
    stamps, poses = [], []
    for m in markers:
        stamps.append(cdr.header(0, frame))
        cdr.string(m.ns)
        cdr.int32(m.id)
        cdr.int32(m.type)
        cdr.int32(MARKER_ADD)
        poses.append((cdr.float64s(m.pose), 7))
        cdr.float64s(m.scale)
        cdr.float32s(m.color)
        cdr.time(0)  # lifetime: forever
        cdr.boolean(False)  # frame_locked
        cdr.uint32(len(m.points))
        for point in m.points:
            cdr.float64s(point)
        cdr.uint32(0)  # colors
        cdr.string("")  # texture_resource
        cdr.header(0, "")  # texture: sensor_msgs/CompressedImage, empty
        cdr.string("")
        cdr.uint8_sequence(b"")
        cdr.uint32(0)  # uv_coordinates
        cdr.string(m.text)
        cdr.string("")  # mesh_resource
        cdr.string("")  # mesh_file: visualization_msgs/MeshFile, empty
        cdr.uint8_sequence(b"")
        cdr.boolean(False)  # mesh_use_embedded_materials
    return CdrTemplate(cdr, stamps, poses)


def encode_marker_array(ns: int, frame: str, markers: Sequence[MarkerSpec]) -> bytes:
    """visualization_msgs/msg/MarkerArray (ROS 2 Jazzy's Marker) as CDR."""
    return marker_array_template(frame, markers).fill(ns, [m.pose for m in markers])


def brick_marker(index: int, brick: Brick, status: str) -> MarkerSpec:
    """The CUBE of a brick, coloured by `status`."""
    s = brick.size
    return MarkerSpec(
        BRICKS_NS,
        index,
        MARKER_CUBE,
        brick_pose(brick),
        (s, s, s),
        STATUS_COLOURS[status],
        brick.name,
    )


def goal_marker(index: int, goal: Brick) -> MarkerSpec:
    """The outline (12 edges) of a goal, in the goal's frame."""
    edges = tuple((float(x), float(y), float(z)) for x, y, z in cube_edges(goal.size))
    return MarkerSpec(
        GOALS_NS,
        index,
        MARKER_LINE_LIST,
        brick_pose(goal),
        (GOAL_LINE_WIDTH, 0.0, 0.0),
        GOAL_COLOUR,
        goal.name,
        edges,
    )


def check_record_path(path: Path) -> Path:
    """`path` if an MCAP file can be written there; ConfigError naming the problem if not."""
    longest = name_max(path.parent)
    length = len(os.fsencode(path.name))
    if length > longest:
        raise ConfigError(
            f"--record {path}: its name is {length} bytes long, more than the {longest} "
            "its folder takes"
        )
    # an existing file is replaced by way of `<stem>.partial-XXXXXXXX<suffix>` beside it,
    # its stem cut to fit (pickplace.recording.mcap_file.partial_name)
    try:
        if path.is_dir():
            raise ConfigError(f"--record {path}: is a folder, not a file")
        if path.is_symlink() or (path.exists() and not path.is_file()):
            # the finished file is renamed onto the path: never onto a device, FIFO or link
            raise ConfigError(f"--record {path}: exists and is not a regular file")
        if not path.parent.is_dir():
            raise ConfigError(f"--record {path}: folder {path.parent} does not exist")
        with tempfile.TemporaryFile(dir=path.parent):
            pass
    except OSError as exc:  # e.g. a path longer than the system takes, a folder not ours
        raise ConfigError(f"--record {path}: cannot write there: {_why(exc)}") from None
    return path


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


def type_definitions() -> dict[str, str]:
    """{ROS 2 type: its ros2msg definition} as shipped in data/ros2_jazzy_types.json."""
    text = (
        resources.files("pickplace")
        .joinpath("recording/data/ros2_jazzy_types.json")
        .read_text("utf-8")
    )
    return json.loads(text)


class McapRecording:
    """The MCAP file of one run being written; methods write one message each (one thread
    at a time).

    `path` is where the file goes; errors about it are raised here, before anything is
    written, and by the first message (OutputError, a fault of the run: the file cannot
    be created; nothing is left). It is written in place and stays readable up to its
    last complete chunk whatever ends the process (pickplace.recording.mcap_file); an existing
    file at `path` is replaced only by a finished recording. A recording closed before any
    message was written leaves no file.

    A write that fails later (a full disk) is a fault of the run, not bad input: nothing is
    raised, the recording stops (later messages are dropped), `on_failure` is told the
    outcome at once, and `outcome()` says which file holds what; so does a rename that
    fails in `close()`.
    """

    def __init__(
        self,
        path: str | Path,
        description: RobotDescription,
        on_failure: Callable[[RecordingOutcome], None] | None = None,
    ) -> None:
        self.path = check_record_path(Path(path))
        self._on_failure = on_failure
        self._error = ""  # what failed, once something did
        self._failed_at: float | None = None  # [s] simulated
        self._last_ns = 0  # [ns] log time of the last message handed to the file
        self._file: McapFile | None = None  # opened with the first message
        self._channels: dict[Topic, int] = {}
        self._closed = False
        self._described = False
        self._urdf = to_urdf(description)
        self._joint_names = [j.name for j in description.joints]
        self.arm = Arm(description)
        model = self.arm.model
        ee_frame = model.frames[model.getFrameId(EE_FRAME)]
        self._ee_in_last = tuple(pin.SE3ToXYZQUAT(ee_frame.placement).tolist())
        # every joint turns about its own z (pickplace.model.arm builds them so): link i in link
        # i-1 is the joint's fixed placement, then Rz(q_i); its translation is the fixed one
        self._fixed = [
            tuple(pin.SE3ToXYZQUAT(model.jointPlacements[i]).tolist())
            for i in range(1, model.njoints)
        ]
        self._cubes: dict[tuple[int, str, float, str], CdrTemplate] = {}
        last = model.njoints - 1
        self._children = [link_name(i) for i in range(1, last + 1)] + [EE_LINK]
        self._parents = [link_name(i - 1) for i in range(1, last + 1)] + [link_name(last)]
        six = (0.0,) * len(self._joint_names)
        self._joint_states = joint_state_template(self._joint_names, six, six, six)
        self._joint_reference = joint_state_template(self._joint_names, six)
        self._tf = tf_template(self._parents, self._children)
        self.counts: dict[Topic, int] = dict.fromkeys(Topic, 0)

    def _open(self) -> McapFile:
        # opened at the run's first message: a file that cannot be made now (a full disk,
        # a folder gone since the path was checked) is a fault of the run, not bad input
        try:
            mcap = McapFile(self.path, "ros2", f"pickplace {__version__}")
        except OSError as exc:
            raise OutputError(f"cannot write {self.path}: {_why(exc)}") from None
        try:
            definitions = type_definitions()
            schemas = {
                kind: mcap.add_schema(kind.value, "ros2msg", definitions[kind.value].encode())
                for kind in MsgType
            }
            for topic in Topic:
                self._channels[topic] = mcap.add_channel(
                    topic.value, schemas[TOPIC_TYPES[topic]], "cdr"
                )
            mcap.flush()  # the header, schemas and channels on disk before the first chunk
        except OSError as exc:
            mcap.discard()  # nothing of the run in it yet
            raise OutputError(f"cannot write {mcap.writing}: {_why(exc)}") from None
        return mcap

    @property
    def writing(self) -> Path | None:
        """The file being written: `path`, or a partial file beside an existing `path`
        (None before the first message)."""
        return None if self._file is None else self._file.writing

    # -- context manager --------------------------------------------------------------------

    def __enter__(self) -> McapRecording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Finish the file (summary, footer) and, if `path` existed, rename it onto `path`;
        idempotent, never raises. After a failed write the file is only closed: it keeps
        what it holds, readable up to its last complete chunk, and is not moved onto
        `path`. A failure here is in `outcome()` (not told to `on_failure`: the run is
        over)."""
        if self._closed:
            return
        self._closed = True
        if self._file is None:
            return
        try:
            self._file.close()
        except OSError as exc:  # (after a failed write it only closes, and never raises)
            if self._file.lost:
                self._error = str(exc)
            elif self._file.finished:  # every byte is there; only the rename failed
                self._error = f"cannot rename {self._file.writing} onto {self.path}: {_why(exc)}"
            else:
                self._error = f"cannot write {self._file.writing}: {_why(exc)}"
            self._failed_at = self._last_ns / 1e9

    def outcome(self) -> RecordingOutcome:
        """Which file holds the recording, whether it is finished, up to when, and what
        failed (see RecordingOutcome); final once `close()` has run."""
        if self._file is None or self._file.lost:
            return RecordingOutcome(str(self.path), "", False, None, self._error, self._failed_at)
        kept = self._file.kept_until
        return RecordingOutcome(
            str(self.path),
            str(self._file.location),
            self._file.finished,
            None if kept is None else kept / 1e9,
            self._error,
            self._failed_at,
        )

    def _fail(self, exc: OSError, ns: int) -> None:
        """A write failed at log time `ns`: stop recording, and say so at once."""
        assert self._file is not None
        self._error = f"cannot write {self._file.writing}: {_why(exc)}"
        self._failed_at = ns / 1e9
        self._file.close()  # only closes it: the failed file gets no end
        if self._on_failure is not None:
            self._on_failure(self.outcome())

    # -- messages ---------------------------------------------------------------------------

    def _write(self, topic: Topic, ns: int, data: bytes) -> None:
        if self._error or self._closed:
            return  # after a failure the run goes on unrecorded
        if self._file is None:  # the URDF first, stamped with the first message's time
            self._file = self._open()
            self._write(Topic.ROBOT_DESCRIPTION, ns, encode_string(self._urdf))
            if self._error:
                return
        try:
            self._file.write(self._channels[topic], ns, data)
        except OSError as exc:
            self._fail(exc, ns)
            return
        self._last_ns = max(self._last_ns, ns)
        self.counts[topic] += 1

    def write_joint_state(self, state: JointState) -> None:
        """/joint_states, /joint_reference and /tf of one tick."""
        ns = nanoseconds(state.t)
        self._write(
            Topic.JOINT_STATES, ns, self._joint_states.fill(ns, (state.q, state.qd, state.tau))
        )
        self._write(Topic.JOINT_REFERENCE, ns, self._joint_reference.fill(ns, (state.q_ref,)))
        self._write(Topic.TF, ns, self._tf.fill(ns, self.link_poses(state.q)))

    def link_poses(self, q: Sequence[float]) -> list[tuple[float, ...]]:
        """(7,) pose of each link in its parent at `q` [rad], then the ee in link6."""
        poses: list[tuple[float, ...]] = []
        for (x, y, z, ax, ay, az, aw), angle in zip(self._fixed, q, strict=True):
            s, c = math.sin(0.5 * angle), math.cos(0.5 * angle)
            # quaternion product a * (0, 0, s, c)
            poses.append(
                (x, y, z, ax * c + ay * s, ay * c - ax * s, az * c + aw * s, aw * c - az * s)
            )
        poses.append(self._ee_in_last)
        return poses

    def write_task_state(self, t: float, state: str, brick: str) -> None:
        """/task/state: the state entered at `t` [s] and the brick handled ("" for none)."""
        self._write(Topic.TASK_STATE, nanoseconds(t), encode_string(f"{state} {brick}".strip()))

    def write_bricks(
        self,
        t: float,
        bricks: Sequence[tuple[int, Brick, str]],
        goals: Sequence[tuple[int, Brick]] = (),
    ) -> None:
        """/bricks: markers of (id, brick, status) and goal outlines (id, goal brick)."""
        ns = nanoseconds(t)
        if len(bricks) == 1 and not goals:  # a carried brick, every tick: from a template
            index, brick, status = bricks[0]
            key = (index, brick.name, brick.size, status)
            if key not in self._cubes:
                self._cubes[key] = marker_array_template(
                    BASE_FRAME, [brick_marker(index, brick, status)]
                )
            self._write(Topic.BRICKS, ns, self._cubes[key].fill(ns, [brick_pose(brick)]))
            return
        markers = [brick_marker(i, b, s) for i, b, s in bricks]
        markers += [goal_marker(i, g) for i, g in goals]
        self._write(Topic.BRICKS, ns, encode_marker_array(ns, BASE_FRAME, markers))


class RobotRecorder:
    """Writes `pickplace robot`'s ticks: joints, frames and, when they change, the bricks.

    On the robot side there is no task: no /task/state, no goal outlines, and the bricks are
    coloured pending (or held); their positions are the robot's own world, read after each
    tick on the ticking thread (`bricks` returns it).
    """

    def __init__(self, recording: McapRecording, bricks: Callable[[], tuple[Brick, ...]]) -> None:
        self.recording = recording
        self._bricks = bricks
        self._last: dict[str, Brick] = {}
        self._index: dict[str, int] = {}

    def tick(self, state: JointState) -> None:
        """One tick (run_paced's on_tick)."""
        self.recording.write_joint_state(state)
        now = self._bricks()
        changed = [b for b in now if self._last.get(b.name) != b]
        if changed:
            for b in changed:
                self._index.setdefault(b.name, len(self._index))
                self._last[b.name] = b
            shown = [
                (self._index[b.name], b, "held" if b.name == state.held else "pending")
                for b in changed
            ]
            self.recording.write_bricks(state.t, shown)


class DemoRecorder:
    """A RunObserver writing the demo into an McapRecording (see pickplace.task.observer).

    The bricks are followed from the joint states (pickplace.task.brick_tracker); the robot's
    own final world closes the recording. One lock: joint states arrive on the bus's
    thread, transitions on the planner's.
    """

    def __init__(self, recording: McapRecording) -> None:
        self.recording = recording
        self._lock = threading.Lock()
        self._bricks = BrickTracker(recording.arm)
        self._index: dict[str, int] = {}
        self._status: dict[str, str] = {}

    def start(self, t: float, bricks: Sequence[Brick], goals: Sequence[Brick]) -> None:
        """The first /bricks message: every brick and every goal outline."""
        with self._lock:
            self._bricks = BrickTracker(self.recording.arm, bricks)
            self._index = {b.name: i for i, b in enumerate(bricks)}
            self._status = {b.name: "pending" for b in bricks}
            self.recording.write_bricks(
                t, [(i, b, "pending") for i, b in enumerate(bricks)], list(enumerate(goals))
            )

    def _shown(self, names: Sequence[str]) -> list[tuple[int, Brick, str]]:
        held = self._bricks.held
        return [
            (self._index[n], self._bricks.brick(n), "held" if n == held else self._status[n])
            for n in names
        ]

    def joint_state(self, state: JointState) -> None:
        """Joints, frames, and the held brick if it moved, was grasped or released."""
        with self._lock:
            self.recording.write_joint_state(state)
            changed = self._bricks.update(state)
            if changed:
                self.recording.write_bricks(state.t, self._shown(changed))

    def task_state(self, t: float, state: str, brick: str, statuses: Mapping[str, str]) -> None:
        """/task/state, and /bricks for the bricks whose status changed."""
        with self._lock:
            self.recording.write_task_state(t, state, brick)
            changed = [n for n, s in statuses.items() if self._status.get(n) != s]
            self._status.update(statuses)
            if changed:
                self.recording.write_bricks(t, self._shown(changed))

    def finish(self, t: float, bricks: Sequence[Brick]) -> None:
        """The robot's own final world: every brick where it is."""
        with self._lock:
            self._bricks.set_final(bricks)
            names = [b.name for b in bricks if b.name in self._index]
            self.recording.write_bricks(t, self._shown(names))
