"""Pattern files: the shipped ones are valid, and each kind of bad pattern is refused by name.

Every bad case asserts `PatternError` and that the message names the brick or field at fault.
The CLI's `check` (and `demo`) turn the error into one line on stderr and exit code 2.
"""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from pickplace.cli.main import main
from pickplace.errors import ConfigError
from pickplace.model.arm import Arm
from pickplace.model.loader import load_arm
from pickplace.task.pattern import (
    PatternError,
    load_pattern,
    parse_pattern,
    resolve_pattern,
    shipped_patterns,
)

SIZE = 0.05  # [m]

# Three bricks, valid: b1 and b3 go onto the table, b2 onto b1.
VALID = {
    "name": "base",
    "brick_size": SIZE,
    "brick": [
        {"name": "b1", "from": [0.30, -0.25, 0.025, 0.0], "to": [0.38, 0.10, 0.025, 0.0]},
        {"name": "b2", "from": [0.40, -0.25, 0.025, 0.3], "to": [0.38, 0.10, 0.075, 0.0]},
        {"name": "b3", "from": [0.32, -0.13, 0.025, 0.0], "to": [0.38, 0.20, 0.025, 0.0]},
    ],
}

VALID_TOML = """\
name = "base"
brick_size = 0.05
[[brick]]
name = "b1"
from = [0.30, -0.25, 0.025, 0.0]
to   = [0.38,  0.10, 0.025, 0.0]
[[brick]]
name = "b2"
from = [0.40, -0.25, 0.025, 0.3]
to   = [0.38,  0.10, 0.075, 0.0]
"""


@pytest.fixture(scope="module")
def arm() -> Arm:
    return load_arm()


def variant(**bricks: dict) -> dict:
    """VALID with some bricks' fields replaced: variant(b1={"from": [...]})."""
    raw = copy.deepcopy(VALID)
    for entry in raw["brick"]:
        entry.update(bricks.get(entry["name"], {}))
    return raw


def refused(raw: dict, arm: Arm) -> str:
    with pytest.raises(PatternError) as info:
        parse_pattern(raw, arm, "test.toml")
    message = str(info.value)
    assert message.startswith("test.toml: "), message
    return message


# -- valid patterns -------------------------------------------------------------------------


def test_the_shipped_patterns_are_row_tower_and_pyramid() -> None:
    assert set(shipped_patterns()) == {"row", "tower", "pyramid"}


@pytest.mark.parametrize("name", ["row", "tower", "pyramid"])
def test_each_shipped_pattern_is_valid(name: str, arm: Arm) -> None:
    pattern = load_pattern(name, arm)
    assert pattern.name == name
    assert pattern.brick_size == SIZE
    top = max(max(b.start[2], b.goal[2]) for b in pattern.bricks) + 0.5 * SIZE
    assert pattern.travel_height > top + SIZE  # a hanging brick clears every top
    names = [b.name for b in pattern.bricks]
    for i, brick in enumerate(pattern.bricks):
        assert set(brick.depends_on) <= set(names[:i])  # only on bricks that move earlier


def test_dependencies_follow_the_stack(arm: Arm) -> None:
    tower = load_pattern("tower", arm)
    assert [b.depends_on for b in tower.bricks] == [(), ("base",), ("base", "middle")]
    pattern = parse_pattern(VALID, arm)
    assert [b.depends_on for b in pattern.bricks] == [(), ("b1",), ()]


def test_a_goal_over_a_moved_bricks_start_depends_on_it(arm: Arm) -> None:
    # b3's goal is where b1 started: b3 must wait for b1 to have moved
    raw = variant(b3={"to": [0.30, -0.25, 0.025, 0.0]})
    assert parse_pattern(raw, arm).bricks[2].depends_on == ("b1",)


def test_a_valid_toml_file_loads(tmp_path: Path, arm: Arm) -> None:
    path = tmp_path / "ok.toml"
    path.write_text(VALID_TOML, encoding="utf-8")
    pattern = load_pattern(str(path), arm)
    assert [b.name for b in pattern.bricks] == ["b1", "b2"]
    assert pattern.bricks[1].start == (0.40, -0.25, 0.025, 0.3)
    assert pattern.source == str(path)


# -- one test per bad case ------------------------------------------------------------------


def test_start_out_of_reach(arm: Arm) -> None:
    message = refused(variant(b2={"from": [0.90, -0.25, 0.025, 0.0]}), arm)
    assert "'b2'" in message and "start out of reach" in message
    assert "beyond radial reach" in message  # the IK's reason


def test_goal_out_of_reach(arm: Arm) -> None:
    message = refused(variant(b3={"to": [0.90, 0.20, 0.025, 0.0]}), arm)
    assert "'b3'" in message and "goal out of reach" in message
    assert "beyond radial reach" in message


def test_approach_point_out_of_reach(arm: Arm) -> None:
    # the grasp point (0.26, 0, 0.05) is reachable, the point above it at travel height is not
    message = refused(variant(b3={"to": [0.26, 0.0, 0.025, 0.0]}), arm)
    assert "'b3'" in message and "goal out of reach: approach point above it" in message
    assert "needs a joint outside its limits" in message


def test_bricks_overlapping_at_the_start(arm: Arm) -> None:
    message = refused(variant(b2={"from": [0.32, -0.24, 0.025, 0.0]}), arm)
    assert "'b1'" in message and "'b2'" in message and "overlap at the start" in message


def test_bricks_overlapping_at_the_goal(arm: Arm) -> None:
    message = refused(variant(b3={"to": [0.39, 0.11, 0.025, 0.0]}), arm)
    assert "'b3'" in message and "goal overlaps 'b1'" in message and "already there" in message


def test_a_goal_a_not_yet_moved_brick_still_occupies(arm: Arm) -> None:
    message = refused(variant(b1={"to": [0.40, -0.25, 0.025, 0.0]}), arm)
    assert "'b1'" in message and "goal overlaps 'b2'" in message
    assert "has not moved yet" in message


def test_a_floating_goal(arm: Arm) -> None:
    message = refused(variant(b3={"to": [0.38, 0.20, 0.075, 0.0]}), arm)
    assert "'b3'" in message and "goal has no support" in message


def test_a_floating_start(arm: Arm) -> None:
    message = refused(variant(b3={"from": [0.32, -0.13, 0.1, 0.0]}), arm)
    assert "'b3'" in message and "start has no support" in message


def test_a_goal_below_the_table(arm: Arm) -> None:
    message = refused(variant(b3={"to": [0.38, 0.20, 0.0, 0.0]}), arm)
    assert "'b3'" in message and "below the table" in message


def test_a_brick_another_still_sits_on_when_its_turn_comes(arm: Arm) -> None:
    # b2 starts on top of b3, and b3 is first to move
    raw = variant(b2={"from": [0.32, -0.13, 0.075, 0.0]})
    raw["brick"].insert(0, raw["brick"].pop(2))
    message = refused(raw, arm)
    assert "'b3'" in message and "'b2' still sits on top of it" in message


@pytest.mark.parametrize("field", ["from", "to"])
@pytest.mark.parametrize("literal", ["nan", "inf", "-inf"])
def test_nan_and_inf_in_a_pose(tmp_path: Path, arm: Arm, field: str, literal: str) -> None:
    line = {"from": "from = [0.40, -0.25, 0.025, 0.3]", "to": "to   = [0.38,  0.10, 0.075, 0.0]"}
    bad = line[field].replace("0.025" if field == "from" else "0.38", literal)
    path = tmp_path / "bad.toml"
    path.write_text(VALID_TOML.replace(line[field], bad), encoding="utf-8")
    assert literal in path.read_text(encoding="utf-8")
    with pytest.raises(PatternError) as info:
        load_pattern(str(path), arm)
    message = str(info.value)
    assert "'b2'" in message and f"{field}:" in message and "NaN or inf" in message


@pytest.mark.parametrize("value", [[0.4, 0.1, 0.025], [0.4, 0.1, 0.025, 0.0, 1.0], "x", 3])
def test_a_pose_that_is_not_four_numbers(arm: Arm, value) -> None:
    message = refused(variant(b1={"from": value}), arm)
    assert "'b1'" in message and "from" in message


def test_a_pose_with_a_non_number(arm: Arm) -> None:
    message = refused(variant(b1={"to": [0.38, "y", 0.025, 0.0]}), arm)
    assert "'b1'" in message and "to" in message and "numbers" in message


@pytest.mark.parametrize("field", ["from", "to", "name"])
def test_a_missing_brick_field(arm: Arm, field: str) -> None:
    raw = copy.deepcopy(VALID)
    del raw["brick"][1][field]
    message = refused(raw, arm)
    assert f"missing field {field!r}" in message
    if field != "name":
        assert "'b2'" in message


@pytest.mark.parametrize("field", ["name", "brick_size", "brick"])
def test_a_missing_top_level_field(arm: Arm, field: str) -> None:
    raw = copy.deepcopy(VALID)
    del raw[field]
    assert f"missing field {field!r}" in refused(raw, arm)


def test_an_unknown_top_level_field(arm: Arm) -> None:
    raw = copy.deepcopy(VALID)
    raw["colour"] = "red"
    assert "unknown field 'colour'" in refused(raw, arm)


def test_an_unknown_brick_field(arm: Arm) -> None:
    message = refused(variant(b2={"colour": "red"}), arm)
    assert "'b2'" in message and "unknown field 'colour'" in message


def test_duplicate_brick_names(arm: Arm) -> None:
    raw = copy.deepcopy(VALID)
    raw["brick"][2]["name"] = "b1"
    assert "duplicate brick name 'b1'" in refused(raw, arm)


@pytest.mark.parametrize("size", [0, 0.0, -0.05, float("nan"), float("inf"), True, "0.05"])
def test_brick_size_must_be_a_positive_number(arm: Arm, size) -> None:
    raw = copy.deepcopy(VALID)
    raw["brick_size"] = size
    assert "brick_size" in refused(raw, arm)


def test_no_bricks(arm: Arm) -> None:
    raw = copy.deepcopy(VALID)
    raw["brick"] = []
    assert "[[brick]]" in refused(raw, arm)


def test_an_unknown_pattern_name_or_path(tmp_path: Path, arm: Arm) -> None:
    with pytest.raises(PatternError) as info:
        load_pattern("spiral", arm)
    message = str(info.value)
    assert "'spiral'" in message and "row" in message  # names the shipped ones
    missing = str(tmp_path / "nowhere.toml")
    with pytest.raises(PatternError, match=r"nowhere\.toml"):
        resolve_pattern(missing)


def test_invalid_toml(tmp_path: Path, arm: Arm) -> None:
    path = tmp_path / "broken.toml"
    path.write_text('name = "broken"\nbrick_size = \n', encoding="utf-8")
    with pytest.raises(PatternError) as info:
        load_pattern(str(path), arm)
    assert str(path) in str(info.value) and "not valid TOML" in str(info.value)


def test_a_pattern_error_is_a_config_error() -> None:
    assert issubclass(PatternError, ConfigError)


# -- the CLI --------------------------------------------------------------------------------


def bad_file(tmp_path: Path) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(VALID_TOML.replace("0.40, -0.25", "0.95, -0.25"), encoding="utf-8")
    return path


def test_check_row_exits_0(capsys) -> None:
    assert main(["check", "row"]) == 0
    out = capsys.readouterr().out
    assert "'row'" in out and "is valid: 4 bricks" in out


def test_check_of_a_bad_file_exits_2_with_one_line(tmp_path: Path, capsys) -> None:
    path = bad_file(tmp_path)
    assert main(["check", str(path)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("pickplace: error: ")
    assert "'b2'" in lines[0] and "start out of reach" in lines[0]
    assert captured.out == ""


def test_demo_of_a_bad_file_exits_2_and_writes_nothing(tmp_path: Path, capsys) -> None:
    path = bad_file(tmp_path)
    out = tmp_path / "out"
    assert main(["demo", "--pattern", str(path), "--out", str(out), "--no-figures"]) == 2
    assert len(capsys.readouterr().err.splitlines()) == 1
    assert not out.exists()
    out.mkdir()
    assert main(["demo", "--pattern", str(path), "--out", str(out)]) == 2
    assert list(out.iterdir()) == []
