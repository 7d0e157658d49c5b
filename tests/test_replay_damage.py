"""`pickplace replay` of what is not a recording: a FIFO, a device or a folder is named as
what it is; a file whose data section does not match the CRC in its Data End record (which
the seeking reader never checks) is refused as damaged. Exit 2 and one line each.

Real files; the FIFO case runs the installed command with a deadline (a hang fails it).
"""

from __future__ import annotations

import io
import os
import struct
import sys
import zlib
from pathlib import Path

import pytest
from mcap.reader import NonSeekingReader
from process_helpers import run_cli
from recording_helpers import record_joint_states

from pickplace.cli.main import main
from pickplace.model.loader import load_arm
from pickplace.recording.mcap_file import MAGIC
from pickplace.recording.mcap_reading import Ending
from pickplace.recording.replay import load_recording

# -- replay of what is not a regular file ---------------------------------------------------


@pytest.mark.skipif(sys.platform == "win32", reason="FIFOs and /dev/zero")
@pytest.mark.parametrize("kind", ["fifo", "device", "folder"])
def test_replay_of_what_is_not_a_regular_file_says_what_it_is(tmp_path: Path, kind: str) -> None:
    if kind == "fifo":
        path = tmp_path / "pipe.mcap"
        os.mkfifo(path)
        reason = "is a FIFO, not a regular file"
    elif kind == "device":
        path = Path("/dev/zero")
        reason = "is a character device, not a regular file"
    else:
        path = tmp_path / "folder.mcap"
        path.mkdir()
        reason = "is a folder, not a regular file"
    out = tmp_path / "out"
    done = run_cli("replay", str(path), "--out", str(out))  # a hang fails at the deadline
    assert done.returncode == 2
    assert done.stderr.strip() == f"pickplace: error: {path}: {reason}"
    assert not out.exists()


# -- the data section's CRC ------------------------------------------------------------------


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """The bytes of a finished recording of 150 ticks (three chunks)."""
    path = tmp_path_factory.mktemp("crc") / "good.mcap"
    record_joint_states(path, 150).close()
    return path.read_bytes()


def _summary_start(data: bytes) -> int:
    return struct.unpack_from("<Q", data, len(data) - len(MAGIC) - 20)[0]


def _data_crc_at(data: bytes) -> int:
    """[byte offset] of the CRC in the Data End record, just before the summary."""
    start = _summary_start(data) - 13
    assert data[start] == 0x0F and struct.unpack_from("<Q", data, start + 1)[0] == 4
    return start + 9


def _crc(data: bytes) -> int:
    return struct.unpack_from("<I", data, _data_crc_at(data))[0]


def test_our_data_crc_is_the_one_the_mcap_package_checks(finished: bytes) -> None:
    """The stored CRC is that of every byte before the Data End record (the mcap
    package's streaming reader checks it, and raises if it does not match)."""
    assert _crc(finished) == zlib.crc32(finished[: _data_crc_at(finished) - 9]) != 0
    list(NonSeekingReader(io.BytesIO(finished), validate_crcs=True).iter_messages())


@pytest.mark.parametrize("where", ["header", "schema"])
def test_a_finished_file_whose_data_crc_fails_is_refused_as_damaged(
    finished: bytes, tmp_path: Path, capsys, where: str
) -> None:
    """Bytes outside every chunk (no chunk CRC covers them) damaged: the seeking reader
    alone would replay it with exit 0; the data section's CRC says it is damaged."""
    data = bytearray(finished)
    if where == "header":
        data[8:108] = bytes(100)  # the header record and the first schema's start
    else:
        at = finished.index(b"sensor_msgs/msg/JointState")
        data[at + 8 : at + 12] = b"XXXX"
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(data))
    out = tmp_path / "out"
    assert main(["replay", str(path), "--out", str(out)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"pickplace: error: {path}: damaged: its data section does not match")
    assert f"stored 0x{_crc(finished):08x}" in line
    assert not out.exists()


def test_an_unfinished_file_cut_after_its_data_end_checks_the_crc_too(
    finished: bytes, tmp_path: Path, capsys
) -> None:
    """Its summary cut (what a kill in close() leaves): replayed from its data section,
    whose CRC is checked as a finished file's; here the header's library name damaged,
    which no reader needs and no other CRC covers."""
    data = bytearray(finished[: _summary_start(finished) + 10])
    good = tmp_path / "cut.mcap"
    good.write_bytes(bytes(data))
    assert load_recording(good, load_arm()).ending is Ending.NO_END  # intact: replayed
    at = finished.index(b"pickplace")
    assert at < 100  # in the header
    data[at : at + 4] = b"XXXX"
    bad = tmp_path / "cut-damaged.mcap"
    bad.write_bytes(bytes(data))
    assert main(["replay", str(bad), "--out", str(tmp_path / "out")]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert f"{bad}: damaged: its data section does not match" in line


def test_a_data_crc_of_zero_means_none_was_computed(finished: bytes, tmp_path: Path) -> None:
    """MCAP: 0 is "not available"; such a file is read through its summary unchecked."""
    data = bytearray(finished)
    at = _data_crc_at(finished)
    data[at : at + 4] = bytes(4)
    data[8:108] = bytes(100)
    path = tmp_path / "no-crc.mcap"
    path.write_bytes(bytes(data))
    replay = load_recording(path, load_arm())
    assert replay.ending is Ending.FINISHED and len(replay.log.t) == 150
