"""Paths the file system cannot even look up (a name longer than 255 bytes, a loop of links)
are bad input like any other: one line naming the option or the path, exit 2, nothing
written, through the real command line. The CLI's last net under the boundaries turns such an
OSError into one line too, and leaves every other OSError (a fault) alone."""

from __future__ import annotations

import errno
import os
import subprocess
from pathlib import Path

import pytest
from process_helpers import run_cli

import pickplace.cli.step
from pickplace.cli.main import main

LONG = "x" * 300  # one name of 300 bytes: every Linux file system allows at most 255
TOO_LONG = os.strerror(errno.ENAMETOOLONG)  # "File name too long", in the C library's words
LOOP = os.strerror(errno.ELOOP)  # "Too many levels of symbolic links"
STEP = ("step", "--to", "0,1,-1,0,0,0")
NOWHERE_TLS = "tls/127.0.0.1:9"  # never connected to: the key folder is refused first

# (command line, what the one line must say); "existing.mcap" is an empty file made first.
# --record names its limit itself (pickplace.recording.mcap_recording.check_record_path).
RECORD_NAME = (f"--record {LONG}.mcap", "its name is 305 bytes long, more than the 255")
LONG_NAME_CASES = [
    (("demo", "--record", f"{LONG}.mcap"), RECORD_NAME),
    (("robot", "--listen", "tcp/127.0.0.1:0", "--record", f"{LONG}.mcap"), RECORD_NAME),
    (("demo", "--out", LONG), (f"--out {LONG}", TOO_LONG)),
    ((*STEP, "--out", LONG), (LONG, TOO_LONG)),
    ((*STEP, "--out", f"a/b/{LONG}"), (f"a/b/{LONG}", TOO_LONG)),  # a/, a/b/ not left behind
    (("sweep", "--runs", "1", "--out", LONG), (LONG, TOO_LONG)),
    (("replay", "existing.mcap", "--out", LONG), (f"--out {LONG}", TOO_LONG)),
    (("replay", f"{LONG}.mcap"), (f"{LONG}.mcap", TOO_LONG)),
    (("check", LONG), (f"pattern {LONG}", TOO_LONG)),
    (("demo", "--pattern", LONG), (f"pattern {LONG}", TOO_LONG)),
    (("sweep", "--pattern", LONG), (f"pattern {LONG}", TOO_LONG)),
    (("keys", "init", LONG), (LONG, TOO_LONG)),
    (("keys", "init", f"a/b/{LONG}"), (f"a/b/{LONG}", TOO_LONG)),
    (("status", "--connect", NOWHERE_TLS, "--tls", LONG), (f"--tls {LONG}", TOO_LONG)),
    (
        ("move", "0.3", "0", "0.1", "--connect", NOWHERE_TLS, "--tls", LONG),
        (f"--tls {LONG}", TOO_LONG),
    ),
]
LONG_NAME_IDS = [
    "demo --record",
    "robot --record",
    "demo --out",
    "step --out",
    "step --out nested",
    "sweep --out",
    "replay --out",
    "replay FILE",
    "check PATTERN",
    "demo --pattern",
    "sweep --pattern",
    "keys init DIR",
    "keys init nested",
    "status --tls",
    "move --tls",
]


def _files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def assert_one_line(result: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert result.returncode == 2, (result.returncode, result.stderr[-2000:])
    assert "Traceback" not in result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr[-2000:]
    assert lines[0].startswith("pickplace: error: "), lines[0]
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.mark.parametrize(("args", "says"), LONG_NAME_CASES, ids=LONG_NAME_IDS)
def test_a_name_too_long_is_one_line_and_writes_nothing(
    args: tuple[str, ...], says: tuple[str, ...], tmp_path: Path
) -> None:
    (tmp_path / "existing.mcap").touch()
    before = _files(tmp_path)
    result = run_cli(*args, cwd=tmp_path)  # demo's, step's and sweep's default out/ is here
    assert_one_line(result, *says)
    assert _files(tmp_path) == before


@pytest.mark.parametrize(
    "args",
    [(*STEP, "--out", "loop"), ("check", "loop"), ("demo", "--out", "loop")],
    ids=["step --out", "check", "demo --out"],
)
def test_a_loop_of_links_is_named_as_such(args: tuple[str, ...], tmp_path: Path) -> None:
    (tmp_path / "loop").symlink_to("loop")
    result = run_cli(*args, cwd=tmp_path)
    assert_one_line(result, "loop", LOOP)
    assert _files(tmp_path) == {"loop"}


# -- the net in main(): an OSError that a given path caused is bad input, any other a fault --


def _step_raising(monkeypatch: pytest.MonkeyPatch, exc: OSError) -> None:
    """`pickplace step` replaced by a command that fails with `exc` (the part under test is
    main's mapping of the exception, not the step)."""

    def run(args: object) -> int:
        raise exc

    monkeypatch.setattr(pickplace.cli.step, "cmd_step", run)


def test_a_name_too_long_escaping_a_command_is_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / LONG
    where = str(out / "joints.png")
    _step_raising(monkeypatch, OSError(errno.ENAMETOOLONG, TOO_LONG, where))
    assert main([*STEP, "--out", str(out)]) == 2
    assert capsys.readouterr().err == f"pickplace: error: {where}: {TOO_LONG}\n"


@pytest.mark.parametrize("code", [errno.ELOOP, errno.ENOTDIR])
def test_a_bad_given_path_escaping_a_command_is_one_line(
    code: int, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    where = str(tmp_path / "out" / "joints.png")  # inside the --out folder given
    _step_raising(monkeypatch, OSError(code, os.strerror(code), where))
    assert main([*STEP, "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err == f"pickplace: error: {where}: {os.strerror(code)}\n"


@pytest.mark.parametrize(
    ("code", "where"),
    [
        (errno.ENOTDIR, "/proc/self/elsewhere/x"),  # not a path the user gave: a fault
        (errno.ELOOP, None),  # no path at all
        (errno.EIO, "GIVEN"),  # the user's path, but the disk failed: a fault
        (errno.ENOSPC, "GIVEN"),
    ],
)
def test_other_oserrors_stay_faults(
    code: int, where: str | None, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    name = str(out / "joints.png") if where == "GIVEN" else where
    _step_raising(monkeypatch, OSError(code, os.strerror(code), name))
    with pytest.raises(OSError) as raised:
        main([*STEP, "--out", str(out)])
    assert raised.value.errno == code


def test_make_folders_returns_what_it_made_and_removes_only_that(tmp_path: Path) -> None:
    from pickplace.errors import ConfigError
    from pickplace.output import make_folders, remove_folders

    (tmp_path / "a").mkdir()
    made = make_folders(tmp_path / "a" / "b" / "c", ConfigError, "folder")
    assert made == [tmp_path / "a" / "b", tmp_path / "a" / "b" / "c"]
    assert make_folders(tmp_path / "a" / "b" / "c", ConfigError, "folder") == []
    remove_folders(made)
    assert _files(tmp_path) == {"a"}  # the folder that was there stays
