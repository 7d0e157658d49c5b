"""Crash safety of recordings, as rosbag2's and SQLite's: what was written stays readable.

A recording is written in place, a whole chunk (at most 1 s of log time) at a time; a
process killed before it closes the file leaves it readable up to its last complete chunk,
and `pickplace replay` replays that much with one line on stderr and exit 1. An existing
file is replaced only by a finished recording. The chunk table the tests expect is read
from the finished file with the mcap package (its summary, its chunk records), not with
the code under test; the processes are real (`python -m pickplace demo`), killed with
SIGKILL once the file on disk has grown past a few chunks, or with a file size limit (a full
disk, as far as the writer can tell), which is a fault of the run: it goes on unrecorded.
"""

from __future__ import annotations

import contextlib
import io
import json
import resource
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from importlib import resources
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Chunk
from mcap.stream_reader import breakup_chunk
from mcap_ros2.decoder import DecoderFactory
from process_helpers import run_cli, spawner

from pickplace.cli.main import main
from pickplace.comm.messages import JointState
from pickplace.errors import ConfigError
from pickplace.model.arm import Arm
from pickplace.model.brick import Brick
from pickplace.model.loader import load_arm
from pickplace.recording.mcap_file import CHUNK_SIZE, CHUNK_SPAN, MAGIC
from pickplace.recording.mcap_reading import Ending
from pickplace.recording.mcap_recording import McapRecording
from pickplace.recording.replay import Replay, load_recording

TICK = 0.02  # [s] the recording's tick
TICKS = 300  # 6 s: six chunks and a bit
STOPPED = "the recorder was stopped before it finished, or is still writing it"
JOINT_STATES = "/joint_states"
GROWN = 200_000  # [bytes] a recording this large on disk holds a few whole chunks
DEADLINE = 60.0  # [s] wall, for a recording to grow or a process to end


def _record(path: Path, arm: Arm, ticks: int = TICKS) -> McapRecording:
    """A recording of `ticks` joint states (seeded, within the limits), a transition every
    second and the bricks at the start; left open."""
    rng = np.random.default_rng(11)
    rest = np.array(arm.description.rest_q)
    phase = rng.uniform(0, 2 * np.pi, size=6)
    recording = McapRecording(path, arm.description)
    bricks = [
        Brick("b1", 0.05, 0.0, (0.35, 0.1, 0.025)),
        Brick("b2", 0.05, 0.3, (0.4, -0.1, 0.025)),
    ]
    recording.write_bricks(0.0, [(i, b, "pending") for i, b in enumerate(bricks)])
    for k in range(ticks):
        t = (k + 1) * TICK
        q = tuple(rest + 0.2 * np.sin(0.5 * t + phase))
        recording.write_joint_state(
            JointState(
                t=t,
                q=q,
                qd=tuple(rng.normal(size=6)),
                q_ref=q,
                tau=tuple(rng.normal(size=6)),
                saturated=(False,) * 6,
            )
        )
        if k % 50 == 0:
            recording.write_task_state(t, "pick", f"b{1 + k // 50 % 2}")
    return recording


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, Replay]:
    """The bytes of a finished recording and its replay."""
    path = tmp_path_factory.mktemp("finished") / "good.mcap"
    _record(path, load_arm()).close()
    return path.read_bytes(), load_recording(path, load_arm())


def _chunks(data: bytes) -> list[tuple[int, int, int]]:
    """(start, end [byte offsets], number of /joint_states in it) of each chunk, in file
    order, read with the mcap package from the finished file's summary."""
    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    summary = reader.get_summary()
    assert summary is not None
    (channel,) = [c.id for c in summary.channels.values() if c.topic == JOINT_STATES]
    table = []
    for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        start = index.chunk_start_offset
        end = start + index.chunk_length
        stream = io.BytesIO(data[start + 9 : end])  # past the opcode and the length
        records = breakup_chunk(Chunk.read(ReadDataStream(stream)), validate_crc=True)
        count = sum(1 for r in records if getattr(r, "channel_id", None) == channel)
        table.append((start, end, count))
    return table


def _summary_start(data: bytes) -> int:
    """The footer's summary_start [byte offset]: the Data End record is just before it."""
    return struct.unpack_from("<Q", data, len(data) - len(MAGIC) - 20)[0]


def _offsets(data: bytes, rng: np.random.Generator, n: int) -> list[int]:
    """`n` seeded cut points, and the edges: the magic, each chunk's first and last byte,
    the Data End record, the summary, the end magic."""
    edges = {0, 1, 7, 8, 9, 20}
    for start, end, _ in _chunks(data):
        edges |= {start - 1, start, start + 1, end - 1, end, end + 1}
    summary = _summary_start(data)
    edges |= {summary - 13, summary - 1, summary, summary + 1, len(data) - 8, len(data) - 1}
    return sorted(edges | {int(k) for k in rng.integers(0, len(data), size=n)})


def _expected(data: bytes, intact: list[bool]) -> int:
    """How many joint states a reader must give: those of the leading intact chunks."""
    n = 0
    for (_, _, count), whole in zip(_chunks(data), intact, strict=True):
        if not whole:
            break
        n += count
    return n


def _check_partial(replay: Replay, full: Replay, n: int, path: Path, ending: Ending) -> None:
    assert replay.ending is ending
    assert len(replay.log.t) == n
    np.testing.assert_array_equal(replay.log.t, full.log.t[:n])
    np.testing.assert_array_equal(replay.log.q, full.log.q[:n])
    np.testing.assert_array_equal(replay.log.tau, full.log.tau[:n])
    note = replay.unfinished_note(path)
    assert note is not None and "\n" not in note and str(path) in note
    if ending is not Ending.NO_END:
        assert f"recording ends early at t = {full.log.t[n - 1]:.2f} s ({STOPPED}" in note


def test_chunks_span_at_most_a_second_of_log_time(finished) -> None:
    """What a kill can lose is bounded: no chunk holds more than CHUNK_SPAN [ns] of log
    time, nor (much) more than CHUNK_SIZE bytes."""
    data, _ = finished
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None and len(summary.chunk_indexes) >= TICKS * TICK
    for index in summary.chunk_indexes:
        assert index.message_end_time - index.message_start_time <= CHUNK_SPAN
        assert index.uncompressed_size < CHUNK_SIZE + 4096  # one message past the limit
    assert data.endswith(MAGIC)


@pytest.mark.slow
def test_a_cut_at_any_byte_replays_up_to_the_last_whole_chunk_or_is_refused(
    finished, tmp_path: Path
) -> None:
    """A recording cut at a byte (a kill) is never a traceback: before the magic and
    before the first whole chunk, a refusal naming the file; after it, every joint state
    of the whole chunks before the cut, none of the cut one, and the truthful ending."""
    data, full = finished
    rng = np.random.default_rng(2024)
    chunks = _chunks(data)
    summary = _summary_start(data)
    path = tmp_path / "cut.mcap"
    seen = set()
    for k in _offsets(data, rng, 150):
        path.write_bytes(data[:k])
        n = _expected(data, [end <= k for _, end, _ in chunks])
        try:
            replay = load_recording(path, load_arm())
        except ConfigError as exc:
            message = str(exc)
            assert "\n" not in message and str(path) in message, (k, message)
            if k < len(MAGIC):
                assert "not an MCAP file" in message, (k, message)
            else:
                assert n == 0 and "nothing to replay" in message, (k, message)
            seen.add("refused")
            continue
        if k == len(data):
            assert replay.ending is Ending.FINISHED and replay.unfinished_note(path) is None
            assert len(replay.log.t) == len(full.log.t)
            continue
        ending = Ending.NO_END if k >= summary else Ending.CUT
        _check_partial(replay, full, n, path, ending)
        seen.add(ending.value)
    assert seen == {"refused", "cut", "no end"}


def test_zeros_after_a_cut_as_a_power_cut_leaves_replay_the_whole_chunks(
    finished, tmp_path: Path
) -> None:
    """A power cut can leave the file at its full length with zeros where the last data
    never reached the disk: replayed up to the last intact chunk, the rest unreadable."""
    data, full = finished
    rng = np.random.default_rng(7)
    chunks = _chunks(data)
    data_end = _summary_start(data) - 13
    path = tmp_path / "zeros.mcap"
    first_whole = chunks[0][1]
    for k in sorted(int(k) for k in rng.integers(first_whole, data_end, size=40)):
        path.write_bytes(data[:k] + bytes(len(data) - k))
        # a chunk is intact if it ends before the cut or its bytes after it were zeros
        intact = [end <= k or not any(data[k:end]) for _, end, _ in chunks]
        replay = load_recording(path, load_arm())
        _check_partial(replay, full, _expected(data, intact), path, Ending.UNREADABLE)
        assert "the rest of the file is unreadable" in str(replay.unfinished_note(path))


def test_the_replay_command_on_cut_files(finished, tmp_path: Path, capsys) -> None:
    """The command: exit 2 and one line for what it refuses; for a partial replay the
    figures, exit 1 and one line on stderr."""
    data, full = finished
    chunks = _chunks(data)
    third = chunks[2][1]  # the end of the third chunk
    cases = {
        "header": (20, 2),
        "magic": (5, 2),
        "three-chunks-and-a-bit": (third + 100, 1),
        "summary": (_summary_start(data) + 10, 1),
        "whole": (len(data), 0),
    }
    for name, (k, code) in cases.items():
        path = tmp_path / f"{name}.mcap"
        path.write_bytes(data[:k])
        out = tmp_path / f"out-{name}"
        assert main(["replay", str(path), "--out", str(out)]) == code, name
        captured = capsys.readouterr()
        err = captured.err.strip().splitlines()
        if code == 0:
            assert err == []
        else:
            assert len(err) == 1 and str(path) in err[0], (name, err)
        written = sorted(p.name for p in out.iterdir()) if out.exists() else []
        assert written == ([] if code == 2 else ["joints.png", "scene.png", "torques.png"])
    n = sum(count for _, _, count in chunks[:3])
    t = full.log.t[n - 1]
    path = tmp_path / "three-chunks-and-a-bit.mcap"
    main(["replay", str(path), "--out", str(tmp_path / "again")])
    assert capsys.readouterr().err.strip() == (
        f"{path}: recording ends early at t = {t:.2f} s ({STOPPED})"
    )


# -- the writer: in place, or beside an existing file ----------------------------------------


def test_a_new_recording_grows_in_place_and_never_looks_finished_before_close(
    tmp_path: Path,
) -> None:
    path = tmp_path / "new.mcap"
    arm = load_arm()
    recording = _record(path, arm)
    assert recording.writing == path
    assert not path.read_bytes().endswith(MAGIC)  # what a kill now would leave
    replay = load_recording(path, arm)
    # 6 s written: on disk all but the open chunk, at most CHUNK_SPAN and a tick
    assert replay.ending is Ending.CUT
    assert replay.log.t[-1] >= TICKS * TICK - CHUNK_SPAN * 1e-9 - TICK - 1e-9
    recording.close()
    assert path.read_bytes().endswith(MAGIC)
    assert load_recording(path, arm).ending is Ending.FINISHED
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new.mcap"]


def test_an_existing_file_is_replaced_only_by_a_finished_recording(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    path.write_bytes(b"the user's earlier recording")
    arm = load_arm()
    recording = _record(path, arm)
    partial = recording.writing
    assert partial is not None and partial.parent == tmp_path
    assert partial.name.startswith("run.partial-") and partial.suffix == ".mcap"
    assert path.read_bytes() == b"the user's earlier recording"  # a kill now keeps it
    assert load_recording(partial, arm).ending is Ending.CUT  # and the new one, readable
    recording.close()
    assert load_recording(path, arm).ending is Ending.FINISHED
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap"]


# -- real processes: SIGKILL, a full disk ----------------------------------------------------


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator:
    with spawner(tmp_path) as start:
        yield start


def _wait_for_growth(path_of, process, size: int) -> Path:
    """Wait until the file `path_of()` names exists with at least `size` bytes."""
    deadline = time.monotonic() + DEADLINE
    while True:
        path = path_of()
        if path is not None and path.exists() and path.stat().st_size >= size:
            return path
        assert process.popen.poll() is None, (process.output(), process.errors())
        assert time.monotonic() < deadline, f"no recording of {size} bytes in {DEADLINE} s"
        with contextlib.suppress(subprocess.TimeoutExpired):  # a bounded wait between looks
            process.popen.wait(timeout=0.02)


def _read_with_mcap(path: Path) -> list[tuple[int, object]]:
    """(log time, decoded JointState) of every /joint_states the mcap package's streaming
    reader gives before the file ends (CRCs checked)."""
    states = []
    decoders = DecoderFactory()
    with path.open("rb") as handle:
        reader = NonSeekingReader(handle, validate_crcs=True)
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                if channel.topic == JOINT_STATES:
                    decode = decoders.decoder_for(channel.message_encoding, schema)
                    assert decode is not None
                    states.append((message.log_time, decode(message.data)))
        except EndOfFile:
            pass  # where the recorder was killed
    return states


def _check_killed_recording(path: Path, tmp_path: Path) -> float:
    """The recording a SIGKILL left: readable by the mcap package's reader and by
    `pickplace replay` alike, up to the same time, every tick up to there; that time [s]."""
    data = path.read_bytes()
    assert data.startswith(MAGIC) and not data.endswith(MAGIC)  # never looks finished
    states = _read_with_mcap(path)
    stamps = np.array([s.header.stamp.sec + 1e-9 * s.header.stamp.nanosec for _, s in states])
    assert len(stamps) > 50
    # every tick from the first on, none missing, none cut
    np.testing.assert_allclose(np.diff(stamps), TICK, atol=1e-6)
    replay = load_recording(path, load_arm())
    np.testing.assert_array_equal(replay.log.t, stamps)
    np.testing.assert_array_equal(replay.log.q, [list(s.position) for _, s in states])
    done = run_cli("replay", str(path), "--out", str(tmp_path / "replayed"))
    t = float(stamps[-1])
    assert done.returncode == 1, done.stderr
    assert done.stderr.strip() == f"{path}: recording ends early at t = {t:.2f} s ({STOPPED})"
    assert f"{len(stamps)} joint states" in done.stdout
    assert (tmp_path / "replayed" / "joints.png").stat().st_size > 10_000
    return t


@pytest.mark.slow
@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_sigkill_of_a_recording_demo_leaves_it_readable_to_its_last_chunk(
    spawn, tmp_path: Path
) -> None:
    folder = tmp_path / "rec"
    folder.mkdir()
    path = folder / "run.mcap"
    demo = spawn("demo", "demo", "--speed", "4", "--no-figures", "--out", str(tmp_path / "out"),
                 "--record", str(path))  # fmt: skip
    _wait_for_growth(lambda: path, demo, GROWN)
    demo.popen.send_signal(signal.SIGKILL)  # no handler runs: nothing can finish the file
    demo.popen.wait(timeout=DEADLINE)
    assert sorted(p.name for p in folder.iterdir()) == ["run.mcap"]  # at the user's path
    t = _check_killed_recording(path, tmp_path)
    # at least the chunks (1 s each) that made it GROWN bytes; at most what ran (25 s)
    assert 2.0 <= t <= 30.0


@pytest.mark.slow
@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_sigkill_while_replacing_a_recording_keeps_the_old_one_and_the_partial(
    spawn, tmp_path: Path
) -> None:
    folder = tmp_path / "rec"
    folder.mkdir()
    path = folder / "run.mcap"
    _record(path, load_arm(), ticks=60).close()  # an earlier, finished recording
    before = path.read_bytes()
    demo = spawn("demo", "demo", "--speed", "4", "--no-figures", "--out", str(tmp_path / "out"),
                 "--record", str(path))  # fmt: skip

    def partial() -> Path | None:
        found = sorted(folder.glob("run.partial-*.mcap"))
        return found[0] if found else None

    _wait_for_growth(partial, demo, GROWN)
    demo.popen.send_signal(signal.SIGKILL)
    demo.popen.wait(timeout=DEADLINE)
    assert path.read_bytes() == before  # the user's file as it was
    left = partial()
    assert left is not None and len(list(folder.iterdir())) == 2
    _check_killed_recording(left, tmp_path)


def _no_bigger_than(size: int):
    def limit() -> None:  # in the child: writes past `size` fail (EFBIG) as on a full disk
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))

    return limit


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX resource limits")
@pytest.mark.parametrize("existing", [False, True], ids=["new", "existing"])
def test_a_full_disk_mid_run_is_a_fault_the_task_goes_on_and_the_report_says_it(
    tmp_path: Path, existing: bool
) -> None:
    """A write that fails once the run has started (a full disk) is not bad input: the
    task goes on unrecorded, report.json says which file holds the recording up to when,
    the stderr line names that file as partial, exit 1."""
    path = tmp_path / "run.mcap"
    if existing:
        path.write_bytes(b"earlier")
    limit = 300_000  # [bytes] a few chunks of the row demo
    out = tmp_path / "out"
    done = subprocess.run(
        [sys.executable, "-m", "pickplace", "demo", "--no-figures", "--out", str(out),
         "--record", str(path)],
        capture_output=True, text=True, timeout=DEADLINE, preexec_fn=_no_bigger_than(limit),
    )  # fmt: skip
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    written = next(tmp_path.glob("run.partial-*.mcap")) if existing else path
    assert 0 < written.stat().st_size <= limit
    if existing:
        assert path.read_bytes() == b"earlier"
    replay = load_recording(written, load_arm())
    assert replay.ending is Ending.CUT and replay.log.t[-1] > 1.0
    report = json.loads((out / "report.json").read_text())
    schema = json.loads((resources.files("pickplace.run") / "data/report.schema.json").read_text())
    jsonschema.Draft202012Validator(schema).validate(report)
    # the task went on to its end: every brick placed, to the end of REST
    assert [b["status"] for b in report["bricks"]] == ["placed"] * 4
    assert report["transitions"][-1]["to"] == "finished"
    recording = report["recording"]
    until, failed = recording["recorded_until_s"], recording["failed_at_s"]
    assert recording["path"] == str(path) and recording["file"] == str(written)
    assert recording["finished"] is False
    assert recording["error"] == f"cannot write {written}: File too large"
    # the file holds the run to its last message there (a joint state, or a transition at
    # the same tick); the write that failed was that of the next chunk, at most 1 s on
    assert abs(until - replay.log.t[-1]) <= TICK + 1e-9
    assert until < failed <= until + CHUNK_SPAN * 1e-9 + TICK + 1e-9
    assert failed < report["transitions"][-1]["t"]  # long before the task ended
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith(f"pickplace: recording failed at t = {failed:.2f} s: ")
    assert f"{written} is partial" in line and f"t = {until:.2f} s" in line
    assert (f"{path} was not touched" in line) is existing
    # said as it happened, and the task went on after it
    stdout = done.stdout
    assert stdout.index("recording failed") < stdout.index("REST -> FINISHED")
    assert f"{written} (partial)" in stdout.splitlines()[-1]


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX resource limits")
def test_a_figure_the_full_disk_refuses_after_the_run_is_a_fault_not_bad_input(
    tmp_path: Path,
) -> None:
    """The output folder was fine when the run started; the disk filled during it, and the
    first figure cannot be written: one line naming the file and why, exit 1 (a fault), not
    exit 2 (bad input), and no half-written file left in the folder."""
    out = tmp_path / "out"
    done = subprocess.run(
        [sys.executable, "-m", "pickplace", "demo", "--out", str(out)],
        capture_output=True, text=True, timeout=DEADLINE, preexec_fn=_no_bigger_than(20_000),
    )  # fmt: skip
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 1, done.stderr
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert lines[0].startswith("pickplace: error: cannot write ") and "File too large" in lines[0]
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]
