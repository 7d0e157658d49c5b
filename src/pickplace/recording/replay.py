"""`pickplace replay`: a recording (ours, or any MCAP with the same ROS 2 topics) back into a
run's log, bricks and transitions, and the run's figures redrawn from them.

Read from the file (the mcap package's reader and mcap-ros2-support's decoder, so any
compression and any definition of the types that has the fields used):
- /joint_states (sensor_msgs/msg/JointState): t from the header stamp, q, qd, tau from
  position, velocity, effort, joints matched by name to the robot description's when the
  names are theirs, else taken in order;
- /joint_reference (same type, optional; ours): the reference; NaN where missing;
- /task/state (std_msgs/msg/String, optional): the transitions, "<state> [brick]";
- /bricks (visualization_msgs/msg/MarkerArray, optional): the last CUBE of each (ns, id)
  is a brick where it ended, each LINE_LIST of namespace "goals" a goal outline.
The end-effector path comes from the robot description's kinematics (`--robot`).

An unfinished file (its recorder killed before it closed it) is replayed up to its last
complete chunk (pickplace.recording.mcap_reading); `Replay.ending` says how the file ends and
`Replay.unfinished_note` gives the line that says so.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pickplace.comm.messages import MAX_ANGLE, MAX_SPEED, MAX_TORQUE
from pickplace.errors import ConfigError
from pickplace.model.arm import Arm
from pickplace.model.brick import Brick
from pickplace.recording.mcap_reading import Ending, McapReadError, read_mcap
from pickplace.sim.log import SimulationLog

JOINT_STATES = "/joint_states"
JOINT_REFERENCE = "/joint_reference"
TASK_STATE = "/task/state"
BRICKS = "/bricks"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
STRING_TYPE = "std_msgs/msg/String"
MARKER_ARRAY_TYPE = "visualization_msgs/msg/MarkerArray"
EXPECTED_TYPES = {
    JOINT_STATES: JOINT_STATE_TYPE,
    JOINT_REFERENCE: JOINT_STATE_TYPE,
    TASK_STATE: STRING_TYPE,
    BRICKS: MARKER_ARRAY_TYPE,
}
MARKER_CUBE, MARKER_LINE_LIST = 1, 5
GOALS_NS = "goals"


@dataclass(frozen=True)
class Replay:
    """What a recording holds, as the demo's figures take it."""

    log: SimulationLog
    transitions: tuple[tuple[float, str, str], ...]  # (t [s], state, brick)
    bricks: tuple[Brick, ...]  # where they ended
    goals: tuple[Brick, ...]
    urdf: str  # /robot_description, "" if absent
    # [s] and every brick then, with its status ("pending", "held", "placed", ...), after
    # each /bricks message
    brick_history: tuple[tuple[float, tuple[tuple[Brick, str], ...]], ...] = ()
    # how the file ends: anything but FINISHED means its recorder was stopped before it
    # closed the file, and what is here ends where its last complete chunk does
    ending: Ending = Ending.FINISHED

    def unfinished_note(self, path: Path) -> str | None:
        """The one line that says a recording is unfinished and where it ends; None if its
        file was finished."""
        t = float(self.log.t[-1])
        # a file still being written reads the same as one whose recorder was killed
        stopped = "the recorder was stopped before it finished, or is still writing it"
        if self.ending is Ending.CUT:
            return f"{path}: recording ends early at t = {t:.2f} s ({stopped})"
        if self.ending is Ending.UNREADABLE:
            return (
                f"{path}: recording ends early at t = {t:.2f} s ({stopped}; the rest of the "
                "file is unreadable)"
            )
        if self.ending is Ending.NO_END:
            return (
                f"{path}: recording has every message, to t = {t:.2f} s, but no valid end "
                "(summary, footer): it was not finished, or its end is damaged"
            )
        return None

    def events(self) -> list[tuple[float, str]]:
        """The state changes as the joint figures mark them (SELECT left out, as the demo)."""
        return [(t, state.upper()) for t, state, _ in self.transitions if state != "select"]


def _stamp(header: Any) -> float:
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


def _yaw(q: Any) -> float:
    """[rad] the turn about z of quaternion q (its yaw, for a turn about z alone)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _order(names: Sequence[str], wanted: Sequence[str]) -> list[int]:
    """Indices into `names` of the joints `wanted`, by name if all are there, else 0..5."""
    if all(n in names for n in wanted):
        return [list(names).index(n) for n in wanted]
    if len(names) < len(wanted):
        raise ConfigError(f"{JOINT_STATES} has {len(names)} joints, the robot {len(wanted)}")
    return list(range(len(wanted)))


def _vector(values: Sequence[float], order: list[int]) -> list[float]:
    if len(values) == 0:
        return [math.nan] * len(order)
    return [float(values[i]) for i in order]


MAX_RECORDING_BYTES = 4 * 2**30  # ~40 hours of a recorded robot at 50 Hz


def _read(path: Path) -> tuple[dict[str, list[tuple[int, Any]]], Ending]:
    """{topic: [(log time [ns], decoded message)]} of the topics replay uses, and how the
    file ends; ConfigError if the file is not a readable recording."""
    from mcap_ros2.decoder import DecoderFactory

    wanted: dict[str, list[tuple[int, Any]]] = {topic: [] for topic in EXPECTED_TYPES}
    wanted["/robot_description"] = []
    try:
        content = read_mcap(path, wanted, MAX_RECORDING_BYTES)
    except McapReadError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"cannot read {path}: {exc.strerror or exc}") from None
    factory = DecoderFactory()
    decoders: dict[int, Callable[[bytes], Any]] = {}
    try:
        for schema, channel, message in content.messages:
            expected = EXPECTED_TYPES.get(channel.topic, STRING_TYPE)
            if schema is None or schema.name != expected:
                got = schema.name if schema is not None else "no schema"
                raise ConfigError(f"{path}: {channel.topic} has type {got}, not {expected}")
            decoder = decoders.get(channel.id)
            if decoder is None:
                decoder = factory.decoder_for(channel.message_encoding, schema)
                if decoder is None:
                    raise ConfigError(
                        f"{path}: no ROS 2 decoder for {channel.topic} "
                        f"({channel.message_encoding!r} messages, {schema.encoding!r} schema)"
                    )
                decoders[channel.id] = decoder
            wanted[channel.topic].append((message.log_time, decoder(message.data)))
    except ConfigError:
        raise
    except Exception as exc:  # any failure of the decoder means "not a readable recording"
        why = str(exc) or type(exc).__name__
        raise ConfigError(f"{path} is not a readable MCAP recording: {why}") from None
    if not wanted[JOINT_STATES]:
        if content.ending is not Ending.FINISHED:
            raise ConfigError(
                f"{path}: no complete {JOINT_STATES} message before the file ends (the "
                "recorder was stopped before it finished, or is still writing it): nothing "
                "to replay"
            )
        raise ConfigError(f"{path} has no {JOINT_STATES} ({JOINT_STATE_TYPE}) messages")
    return wanted, content.ending


# [rad], [rad/s], [N m]: beyond these a recording is not of an arm (and cannot be plotted)
PLAUSIBLE = {"position": MAX_ANGLE, "velocity": MAX_SPEED, "effort": MAX_TORQUE}  # a joint state's


def load_recording(path: str | Path, arm: Arm) -> Replay:
    """The run recorded in `path`, for `arm`'s description; ConfigError if unreadable."""
    path = Path(path)
    try:
        return _load(path, arm)
    except ConfigError:
        raise
    except Exception as exc:  # well-formed MCAP, messages of unexpected shape or content
        raise ConfigError(
            f"{path}: not a recording pickplace can replay ({type(exc).__name__}: {exc})"
        ) from None


def _load(path: Path, arm: Arm) -> Replay:
    topics, ending = _read(path)
    wanted = [j.name for j in arm.description.joints]
    states = [m for _, m in topics[JOINT_STATES]]
    order = _order(list(states[0].name), wanted)
    t = np.array([_stamp(m.header) for m in states])
    q = np.array([_vector(m.position, order) for m in states], dtype=np.float64)
    qd = np.array([_vector(m.velocity, order) for m in states], dtype=np.float64)
    tau = np.array([_vector(m.effort, order) for m in states], dtype=np.float64)
    for field, values in (("position", q), ("velocity", qd), ("effort", tau)):
        if not np.all(np.isfinite(values)) or np.any(np.abs(values) > PLAUSIBLE[field]):
            raise ConfigError(
                f"{path}: {JOINT_STATES} with a {field} that is not finite or beyond "
                f"{PLAUSIBLE[field]:g}"
            )
    references = {_stamp(m.header): m for _, m in topics[JOINT_REFERENCE]}
    q_ref = np.array(
        [
            _vector(references[ti].position, order) if ti in references else [math.nan] * 6
            for ti in t
        ],
        dtype=np.float64,
    ).reshape(-1, len(wanted))
    log = SimulationLog(
        t=t,
        q=q,
        qd=qd,
        q_ref=q_ref,
        tau=tau,
        saturated=np.zeros(q.shape, dtype=bool),
        ee=np.array([arm.ee_position(row) for row in q]).reshape(-1, 3),
        target_index=np.full(len(t), -1, dtype=np.int64),
        targets=np.zeros((0, len(wanted))),
        reached_t=np.zeros(0),
    )
    transitions = []
    for log_time, message in topics[TASK_STATE]:  # a String has no header: its log time
        state, _, brick = str(message.data).partition(" ")
        transitions.append((log_time * 1e-9, state, brick))
    bricks, goals = _bricks([m for _, m in topics[BRICKS]])
    descriptions = topics["/robot_description"]
    urdf = str(descriptions[0][1].data) if descriptions else ""
    history = _brick_history(topics[BRICKS])
    return Replay(log, tuple(transitions), bricks, goals, urdf, history, ending)


def _status(colour: Any) -> str:
    """The status whose colour (pickplace.recording.mcap_recording.STATUS_COLOURS) is nearest."""
    from pickplace.recording.mcap_recording import STATUS_COLOURS

    rgb = (colour.r, colour.g, colour.b)
    return min(
        STATUS_COLOURS,
        key=lambda s: sum((a - b) ** 2 for a, b in zip(STATUS_COLOURS[s][:3], rgb, strict=True)),
    )


def _brick_history(
    arrays: Sequence[tuple[int, Any]],
) -> tuple[tuple[float, tuple[tuple[Brick, str], ...]], ...]:
    now: dict[tuple[str, int], tuple[Brick, str]] = {}
    history = []
    for log_time, array in sorted(arrays, key=lambda item: item[0]):
        for m in array.markers:
            if m.type == MARKER_CUBE:
                p = m.pose.position
                brick = Brick(
                    str(m.text) or f"{m.ns}/{m.id}",
                    float(m.scale.x),
                    _yaw(m.pose.orientation),
                    (p.x, p.y, p.z),
                )
                now[(m.ns, m.id)] = (brick, _status(m.color))
        history.append((log_time * 1e-9, tuple(now[k] for k in sorted(now))))
    return tuple(history)


def _bricks(arrays: Sequence[Any]) -> tuple[tuple[Brick, ...], tuple[Brick, ...]]:
    last: dict[tuple[str, int], Any] = {}
    for array in arrays:
        for marker in array.markers:
            last[(marker.ns, marker.id)] = marker
    bricks, goals = [], []
    for (ns, index), m in sorted(last.items()):
        name = str(m.text) or f"{ns}/{index}"
        p = m.pose.position
        if m.type == MARKER_CUBE:
            size = float(m.scale.x)
            bricks.append(Brick(name, size, _yaw(m.pose.orientation), (p.x, p.y, p.z)))
        elif m.type == MARKER_LINE_LIST and ns == GOALS_NS and len(m.points):
            xs = [pt.x for pt in m.points]
            size = float(max(xs) - min(xs))
            goals.append(Brick(name, size, _yaw(m.pose.orientation), (p.x, p.y, p.z)))
    return tuple(bricks), tuple(goals)
