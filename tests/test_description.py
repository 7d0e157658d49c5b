"""The robot description loader, the shipped seed arm, and the `pickplace arm` command."""

from __future__ import annotations

import copy
import json
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import pickplace
from pickplace.cli.main import main
from pickplace.errors import DescriptionError
from pickplace.model.description import default_description_path
from pickplace.model.loader import description_from, load_description

# -- a tiny TOML writer, enough for the description's shape -------------------------------


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string for the plain text used here
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML here")


def _dump(raw: dict[str, Any]) -> str:
    """TOML text: top-level values, then [tables], then [[arrays of tables]]."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in raw.items() if not isinstance(v, dict | list)]
    lines += [
        f"{k} = {_toml_value(v)}"
        for k, v in raw.items()
        if isinstance(v, list) and not any(isinstance(x, dict) for x in v)
    ]
    for key, table in raw.items():
        if isinstance(table, dict):
            lines.append(f"[{key}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    for key, tables in raw.items():
        if isinstance(tables, list) and tables and all(isinstance(x, dict) for x in tables):
            for table in tables:
                lines.append(f"[[{key}]]")
                lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def shipped_raw() -> dict[str, Any]:
    with default_description_path().open("rb") as f:
        return tomllib.load(f)


@pytest.fixture
def write(tmp_path: Path):
    """write(raw) -> path of a TOML file holding `raw`."""

    def _write(raw: dict[str, Any], name: str = "robot.toml") -> Path:
        path = tmp_path / name
        path.write_text(_dump(raw), encoding="utf-8")
        return path

    return _write


def test_the_writer_round_trips_the_shipped_file(shipped_raw, write):
    path = write(shipped_raw)
    assert tomllib.loads(path.read_text()) == shipped_raw
    shipped, rewritten = load_description(), load_description(path)
    for a, b in zip(shipped.joints, rewritten.joints, strict=True):
        for field in ("d", "a", "alpha", "lower", "upper", "mass", "kp", "kd"):
            assert getattr(a, field) == getattr(b, field)
        np.testing.assert_array_equal(a.com, b.com)
        np.testing.assert_array_equal(a.inertia, b.inertia)


# -- the shipped seed arm -------------------------------------------------------------------


def test_shipped_file_holds_the_seed_tables():
    desc = load_description()
    assert desc.name == "crane"
    assert len(desc.joints) == 6
    assert [j.name for j in desc.joints] == ["j1", "j2", "j3", "j4", "j5", "j6"]
    pi = math.pi
    # seed Table 1 (standard DH)
    dh = [
        (0.2, -0.15, pi / 2),
        (0, 0.3, 0),
        (0, 0.5, 0),
        (0, 0, -pi / 2),
        (0, 0, pi / 2),
        (0, 0, 0),
    ]
    assert [(j.d, j.a, j.alpha) for j in desc.joints] == dh
    # seed Table 2: only q2 and q3 are limited
    np.testing.assert_array_equal(desc.limited, [False, True, True, False, False, False])
    # the file writes the correctly rounded -2 pi/3, one ulp from Python's -2 * math.pi / 3
    limits = [(j.lower, j.upper) for j in desc.joints[1:3]]
    assert limits == [
        pytest.approx((pi / 6, pi / 2), rel=0, abs=1e-15),
        pytest.approx((-2 * pi / 3, -pi / 8), rel=0, abs=1e-15),
    ]
    # seed Table 3
    np.testing.assert_array_equal(desc.column("mass"), [8, 9, 15, 0.3, 0.3, 0.3])
    diagonals = [[0.03, 0.03, 0.006], [0.06, 0.06, 0.006], [0.16, 0.16, 0.006]] + [[0.001] * 3] * 3
    for joint, diagonal in zip(desc.joints, diagonals, strict=True):
        np.testing.assert_array_equal(joint.inertia, np.diag(diagonal))
    # seed Table 4: kp as given, kd = Kv / dt with dt = 20 ms
    assert desc.rate_hz == 50.0 and desc.dt == pytest.approx(0.02)
    np.testing.assert_array_equal(desc.column("kp"), [15, 15, 8, 10, 10, 10])
    kv = np.array([0.15, 0.15, 0.1, 0.1, 0.1, 0.1])
    np.testing.assert_allclose(desc.column("kd"), kv / desc.dt, rtol=1e-15)
    np.testing.assert_array_equal(desc.column("ki"), np.zeros(6))
    assert desc.reach_threshold == 0.01 and desc.payload_mass == 1.0


def test_each_com_is_the_midpoint_of_its_link_segment():
    # the segment runs from the origin of DH frame i-1 to that of frame i; in frame i the
    # former sits at -Rx(alpha)^T (a, 0, d), so the midpoint is half of it
    for joint in load_description().joints:
        c, s = math.cos(joint.alpha), math.sin(joint.alpha)
        rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
        expected = -0.5 * rx.T @ np.array([joint.a, 0.0, joint.d])
        np.testing.assert_allclose(joint.com, expected, rtol=0, atol=1e-15)


def test_description_arrays_are_read_only():
    desc = load_description()
    for array in (desc.rest_q, desc.joints[0].com, desc.joints[0].inertia, desc.lower):
        with pytest.raises(ValueError):
            array[0] = 1.0


# -- bad files: one DescriptionError naming the field --------------------------------------


def _mutated(raw: dict[str, Any], change) -> dict[str, Any]:
    out = copy.deepcopy(raw)
    change(out)
    return out


def _set(path: tuple, value: Any):
    def change(raw: dict[str, Any]) -> None:
        node = raw
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value

    return change


def _delete(path: tuple):
    def change(raw: dict[str, Any]) -> None:
        node = raw
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]

    return change


BAD = [
    # (id, change, field named in the message, words of the problem)
    ("missing-joint-key", _delete(("joint", 1, "mass")), "joint[1].mass", "missing key"),
    ("missing-table", _delete(("control",)), "control", "missing key"),
    ("missing-rest-q", _delete(("rest", "q")), "rest.q", "missing key"),
    ("com-2-values", _set(("joint", 0, "com"), [0.075, -0.1]), "joint[0].com", "wrong length"),
    ("5-joints", lambda raw: raw["joint"].pop(), "joint", "wrong length"),
    ("rest-5-values", _set(("rest", "q"), [0.0, 1.4, -1.4, 0.0, 0.0]), "rest.q", "wrong length"),
    ("nan", _set(("joint", 2, "d"), math.nan), "joint[2].d", "finite"),
    ("nan-in-com", _set(("joint", 1, "com"), [math.nan, 0.0, 0.0]), "joint[1].com[0]", "finite"),
    ("inf", _set(("joint", 0, "a"), math.inf), "joint[0].a", "finite"),
    ("inf-rate", _set(("control", "rate_hz"), -math.inf), "control.rate_hz", "finite"),
    ("negative-mass", _set(("joint", 3, "mass"), -1.0), "joint[3].mass", "> 0"),
    ("zero-mass", _set(("joint", 4, "mass"), 0.0), "joint[4].mass", "> 0"),
    (
        "inertia-off-diagonal",
        _set(("joint", 1, "inertia"), [0.06, 0.06, 0.006, 0.1, 0.0, 0.0]),
        "joint[1].inertia",
        "not positive definite",
    ),
    (
        "inertia-zero-moment",
        _set(("joint", 0, "inertia"), [0.03, 0.0, 0.006]),
        "joint[0].inertia",
        "not positive definite",
    ),
    (
        "inertia-4-values",
        _set(("joint", 2, "inertia"), [0.16, 0.16, 0.006, 0.0]),
        "joint[2].inertia",
        "wrong length",
    ),
    ("lower-above-upper", _set(("joint", 1, "lower"), 2.0), "joint[1].lower", "not below"),
    ("unknown-top-key", _set(("colour",), "red"), "colour", "unknown key"),
    ("unknown-joint-key", _set(("joint", 4, "friction"), 0.1), "joint[4].friction", "unknown key"),
    ("unknown-control-key", _set(("control", "gain"), 1.0), "control.gain", "unknown key"),
    ("text-for-number", _set(("joint", 5, "kp"), "ten"), "joint[5].kp", "must be a number"),
    ("bool-for-number", _set(("joint", 5, "kd"), True), "joint[5].kd", "must be a number"),
    ("rest-outside-limits", _set(("rest", "q"), [0.0, 0.1, -1.4, 0, 0, 0]), "rest.q[1]", "outside"),
    ("negative-payload", _set(("payload", "mass"), -0.5), "payload.mass", ">= 0"),
    ("duplicate-names", _set(("joint", 2, "name"), "j1"), "joint.name", "duplicate"),
    ("empty-name", _set(("name",), " "), "name", "non-empty string"),
]


@pytest.mark.parametrize(
    ("change", "field", "problem"), [b[1:] for b in BAD], ids=[b[0] for b in BAD]
)
def test_bad_file_names_the_field(shipped_raw, write, change, field, problem):
    path = write(_mutated(shipped_raw, change))
    with pytest.raises(DescriptionError) as info:
        load_description(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {field}: "), message
    assert problem in message
    assert "\n" not in message


@pytest.mark.parametrize(
    ("change", "field", "problem"), [b[1:] for b in BAD], ids=[b[0] for b in BAD]
)
def test_bad_dict_names_the_field(shipped_raw, change, field, problem):
    with pytest.raises(DescriptionError) as info:
        description_from(_mutated(shipped_raw, change), source="<test>")
    assert str(info.value).startswith(f"<test>: {field}: ")
    assert problem in str(info.value)


def test_error_for_several_missing_keys_is_the_same_in_every_process(shipped_raw, write):
    # which missing key is reported must not depend on string hashing (PYTHONHASHSEED)
    path = write(_mutated(shipped_raw, lambda raw: [raw.pop("payload"), raw.pop("control")]))
    script = (
        "import sys\n"
        "from pickplace.model.loader import load_description\n"
        "try:\n"
        "    load_description(sys.argv[1])\n"
        "except Exception as exc:\n"
        "    print(exc)\n"
    )
    messages = {
        subprocess.run(
            [sys.executable, "-c", script, str(path)],
            env={**os.environ, "PYTHONHASHSEED": str(seed)},
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        for seed in (1, 2, 3)
    }
    assert messages == {f"{path}: control: missing key\n"}


def test_unreadable_file(tmp_path):
    missing = tmp_path / "nowhere.toml"
    with pytest.raises(DescriptionError, match="cannot read robot description") as info:
        load_description(missing)
    assert str(missing) in str(info.value)
    with pytest.raises(DescriptionError, match="cannot read robot description"):
        load_description(tmp_path)  # a directory


def test_invalid_toml(tmp_path):
    path = tmp_path / "broken.toml"
    text = default_description_path().read_text().replace('name = "crane"', 'name = "crane', 1)
    path.write_text(text)
    with pytest.raises(DescriptionError, match="not valid TOML") as info:
        load_description(path)
    assert str(path) in str(info.value)


def test_not_utf8(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'name = "cr\xe2ne"\n')
    with pytest.raises(DescriptionError, match="not UTF-8") as info:
        load_description(path)
    assert str(path) in str(info.value)


# -- the command line -------------------------------------------------------------------


def test_cli_arm_prints_the_joints_and_the_rest_pose(capsys):
    assert main(["arm"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    joint_rows = [
        line for line in lines if line.split() and line.split()[0] in {f"j{i}" for i in range(1, 7)}
    ]
    assert [row.split()[0] for row in joint_rows] == ["j1", "j2", "j3", "j4", "j5", "j6"]
    # j2: d 0, a 0.3, alpha 0, limits pi/6 and pi/2, mass 9
    assert joint_rows[1].split()[:7] == [
        "j2",
        "0.000",
        "0.300",
        "0.0000",
        "+0.5236",
        "+1.5708",
        "9.000",
    ]
    assert "rest q [rad] = +0.0000, +1.4000, -1.4000, +0.0000, +0.0000, +0.0000" in lines
    # the hand-computed rest position (test_kinematics): (0.40099, 0, 0.49563) m
    assert "rest end effector [m] = (0.4010, 0.0000, 0.4956)" in lines


def test_cli_bad_robot_file_is_one_line_and_exit_2(shipped_raw, write, capsys):
    path = write(_mutated(shipped_raw, _set(("joint", 3, "mass"), -1.0)), "bad.toml")
    assert main(["arm", "--robot", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    err_lines = captured.err.splitlines()
    assert len(err_lines) == 1
    assert err_lines[0].startswith("pickplace: error: ")
    assert "joint[3].mass" in err_lines[0]
    assert "Traceback" not in captured.err


def test_cli_missing_robot_file_exit_2(tmp_path, capsys):
    assert main(["arm", "--robot", str(tmp_path / "none.toml")]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "cannot read robot description" in err


def test_cli_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out == f"pickplace {pickplace.__version__}\n"


def test_cli_file_that_is_not_utf8_exit_2(tmp_path, capsys):
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'name = "cr\xe2ne"\n')
    assert main(["arm", "--robot", str(path)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "not UTF-8" in err and "Traceback" not in err
