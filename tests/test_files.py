"""User files read defensively: special files, huge files and parser-breaking text end as one
line on stderr and exit code 2, through the real command line, for robot files, patterns and
Zenoh configs; plus a fuzz of the TOML loaders with generated text."""

from __future__ import annotations

import os
import subprocess
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from process_helpers import run_cli

from pickplace.comm.zenoh_bus import ZenohOptions, _config
from pickplace.errors import ConfigError, DescriptionError
from pickplace.files import MAX_FILE_BYTES, check_json5_nesting, read_text
from pickplace.model.description import default_description_path
from pickplace.model.loader import load_arm, load_description
from pickplace.task.pattern import PatternError, load_pattern, shipped_patterns


def assert_one_line_error(result: subprocess.CompletedProcess[str], *needles: str) -> None:
    """Exit 2, nothing on stdout, exactly one line on stderr containing every needle."""
    assert result.returncode == 2, (result.returncode, result.stderr[-2000:])
    assert "Traceback" not in result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr[-2000:]
    assert lines[0].startswith("pickplace: error: ")
    assert len(lines[0]) < 400
    for needle in needles:
        assert needle in lines[0], lines[0]


def _make(kind: str, folder: Path) -> tuple[str, str]:
    """A hostile file of `kind` in `folder`: (its path, what the error must say)."""
    path = folder / f"{kind}.toml"
    if kind == "dev_zero":
        return "/dev/zero", "a character device, not a regular file"
    if kind == "fifo":
        os.mkfifo(path)  # no writer: a plain open() would block forever
        return str(path), "a FIFO, not a regular file"
    if kind == "directory":
        path.mkdir()
        return str(path), "a directory, not a regular file"
    if kind == "huge":
        path.write_bytes(b"#" * (MAX_FILE_BYTES + 1))
        return str(path), f"{MAX_FILE_BYTES + 1} bytes, more than the {MAX_FILE_BYTES} allowed"
    if kind == "digits":  # past Python's 4300-digit int conversion limit: ValueError
        path.write_text("name = " + "9" * 5000 + "\n")
        return str(path), "an integer of more than 4300 digits"
    if kind == "nested":  # tomllib recurses per level: RecursionError
        path.write_text("name = " + "[" * 2000 + "]" * 2000 + "\n")
        return str(path), "nested too deeply"
    if kind == "binary":
        path.write_bytes(bytes(range(256)) * 4)
        return str(path), "not UTF-8 text (byte 128"
    if kind == "missing":
        return str(path), "No such file or directory"
    raise AssertionError(kind)


KINDS = ("dev_zero", "fifo", "directory", "huge", "digits", "nested", "binary")


@pytest.mark.parametrize("kind", (*KINDS, "missing"))
def test_robot_file_refused_with_one_line(kind: str, tmp_path: Path) -> None:
    path, problem = _make(kind, tmp_path)
    assert_one_line_error(run_cli("arm", "--robot", path), path, problem)


@pytest.mark.parametrize("kind", KINDS)
def test_pattern_file_refused_with_one_line(kind: str, tmp_path: Path) -> None:
    path, problem = _make(kind, tmp_path)
    assert_one_line_error(run_cli("check", path), path, "pattern", problem)


@pytest.mark.parametrize(
    "command",
    [
        ("robot",),
        ("move", "0.4", "0.1", "0.1"),
        ("demo", "--no-figures"),
    ],
    ids=["robot", "move", "demo"],
)
def test_every_networked_command_refuses_dev_zero_as_zenoh_config(
    command: tuple[str, ...], tmp_path: Path
) -> None:
    extra = ("--out", str(tmp_path / "out")) if command[0] == "demo" else ()
    result = run_cli(*command, "--zenoh-config", "/dev/zero", *extra)
    assert_one_line_error(result, "/dev/zero", "a character device, not a regular file")


@pytest.mark.parametrize("kind", ("dev_zero", "fifo", "directory", "huge", "binary", "deep"))
def test_zenoh_config_refused_with_one_line(kind: str, tmp_path: Path) -> None:
    if kind == "deep":  # ~1e5 nested "[" crash Zenoh's native parser with SIGSEGV
        path = tmp_path / "deep.json5"
        path.write_text("{mode: " + "[" * 100_000)
        path_text, problem = str(path), "nests arrays or objects deeper than 100"
    else:
        path_text, problem = _make(kind, tmp_path)
    # cancel opens the session first: the config is refused before any network traffic
    result = run_cli("cancel", "--zenoh-config", path_text)
    assert_one_line_error(result, path_text, "Zenoh config", problem)


def test_huge_integer_that_python_parses_is_refused_by_the_loader(tmp_path: Path) -> None:
    """1000 digits parse as an int but overflow float(): the field is named, exit 2."""
    text = default_description_path().read_text()
    path = tmp_path / "robot.toml"
    path.write_text(text.replace("rate_hz = 50.0", "rate_hz = " + "9" * 1000, 1))
    assert_one_line_error(run_cli("arm", "--robot", str(path)), "control.rate_hz", "1000 digits")


def test_huge_integer_in_pattern_is_refused(tmp_path: Path) -> None:
    text = shipped_patterns()["row"].read_text()
    path = tmp_path / "p.toml"
    path.write_text(text.replace("0.40", "1" + "0" * 1000, 1))
    assert_one_line_error(run_cli("check", str(path)), "number too large")


def test_file_of_exactly_the_limit_is_read(tmp_path: Path) -> None:
    path = tmp_path / "limit.toml"
    path.write_bytes(b"#" * MAX_FILE_BYTES)
    assert read_text(path, "test file", ConfigError) == "#" * MAX_FILE_BYTES
    path.write_bytes(b"#" * (MAX_FILE_BYTES + 1))
    with pytest.raises(ConfigError, match="more than the"):
        read_text(path, "test file", ConfigError)


def test_json5_nesting_ignores_brackets_in_strings_and_comments(tmp_path: Path) -> None:
    deep = "[" * 150
    text = f"{{a: \"{deep}\", b: '{deep}', // {deep}\n c: /* {deep} */ [[1]]}}"
    check_json5_nesting(text, "x", "Zenoh config", ConfigError)  # depth 3: accepted
    with pytest.raises(ConfigError, match="deeper than 100"):
        check_json5_nesting("{a: " + "[" * 100 + "]" * 100 + "}", "x", "Zenoh config", ConfigError)


def test_valid_zenoh_config_file_is_still_applied(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text('// a comment\n{ mode: "peer", scouting: { delay: 123 } }\n')
    config = _config(ZenohOptions(config_file=str(path)))
    assert config.get_json("mode") == '"peer"'
    assert config.get_json("scouting/delay") == "123"


_TOML_PIECES = st.sampled_from(
    [
        "name = ",
        "[control]\n",
        "[[joint]]\n",
        "[[brick]]\n",
        "rate_hz = ",
        "brick_size = ",
        "from = ",
        "9" * 400,
        "1e400",
        "-inf",
        "nan",
        "[" * 50,
        "]" * 50,
        "{",
        "}",
        '"',
        "'''",
        "\\u0000",
        "\n",
        "=",
        ",",
        "0x",
        "1979-05-27T07:32:00Z",
    ]
)
_TOML_TEXT = st.one_of(
    st.lists(_TOML_PIECES, max_size=30).map("".join),
    st.text(max_size=200),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text=_TOML_TEXT)
def test_fuzz_description_loader_raises_only_description_error(text: str, tmp_path_factory) -> None:
    path = tmp_path_factory.mktemp("fuzz") / "robot.toml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        load_description(path)
    except DescriptionError as exc:
        assert "\n" not in str(exc)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text=_TOML_TEXT)
def test_fuzz_pattern_loader_raises_only_pattern_error(text: str, tmp_path_factory) -> None:
    path = tmp_path_factory.mktemp("fuzz") / "pattern.toml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        load_pattern(str(path), ARM)
    except PatternError as exc:
        assert "\n" not in str(exc)


ARM = load_arm()


# -- a leading UTF-8 byte-order mark (Windows editors write one) is not part of the text ----

BOM = b"\xef\xbb\xbf"


def test_robot_file_with_a_byte_order_mark_is_read_as_without(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_bytes(BOM + default_description_path().read_bytes())
    result = run_cli("arm", "--robot", str(path))
    assert result.returncode == 0, result.stderr
    read, shipped = load_description(path), load_description()
    np.testing.assert_equal([asdict(j) for j in read.joints], [asdict(j) for j in shipped.joints])
    assert (read.dt, read.payload_mass) == (shipped.dt, shipped.payload_mass)


def test_pattern_with_a_byte_order_mark_is_read_as_without(tmp_path: Path) -> None:
    path = tmp_path / "row.toml"
    path.write_bytes(BOM + shipped_patterns()["row"].read_bytes())
    result = run_cli("check", str(path))
    assert result.returncode == 0, result.stderr
    assert load_pattern(str(path), ARM).bricks == load_pattern("row", ARM).bricks


def test_zenoh_config_with_a_byte_order_mark_is_applied(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_bytes(BOM + b'{ mode: "peer", scouting: { delay: 123 } }\n')
    assert read_text(path, "Zenoh config", ConfigError).startswith("{")
    assert _config(ZenohOptions(config_file=str(path))).get_json("scouting/delay") == "123"


def test_only_one_leading_byte_order_mark_is_dropped(tmp_path: Path) -> None:
    """A second one is text (U+FEFF), where TOML allows none: refused, with its position."""
    path = tmp_path / "twice.toml"
    path.write_bytes(BOM + BOM + shipped_patterns()["row"].read_bytes())
    assert_one_line_error(run_cli("check", str(path)), str(path), "not valid TOML", "line 1")
    path.write_bytes(BOM + b"name = '\xff'\n")  # a byte error is counted in the file
    assert_one_line_error(run_cli("check", str(path)), "not UTF-8 text (byte 11")
