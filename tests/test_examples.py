"""Every script in examples/ runs to completion (they are the first documentation).

Each runs in a fresh interpreter, as a reader would run it, with fast settings where the
script offers them; the checks are the facts each script prints.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
TIMEOUT = 120.0  # [s] wall per script; each takes a few seconds


def run(name: str, *args: str, cwd: Path) -> str:
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        cwd=cwd,
    )
    assert done.returncode == 0, f"{name} exited {done.returncode}:\n{done.stdout}{done.stderr}"
    return done.stdout


def test_every_example_has_a_test() -> None:
    tested = {
        "step_response.py",
        "model_error_droop.py",
        "custom_pattern.py",
        "move_over_zenoh.py",
        "robust_under_model_error.py",
    }
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


def test_step_response(tmp_path: Path) -> None:
    out = run("step_response.py", "--duration", "3", "--out", str(tmp_path / "step"), cwd=tmp_path)
    rises = [float(x) for x in re.findall(r"rise ([0-9.]+) s", out)]
    assert len(rises) == 6 and all(0.5 < r < 1.5 for r in rises)  # the seed: about 1 s
    assert (tmp_path / "step" / "joints.png").stat().st_size > 10_000


def test_model_error_droop_matches_its_prediction(tmp_path: Path) -> None:
    out = run("model_error_droop.py", "--payload", "0.2", "--duration", "4", cwd=tmp_path)
    pairs = re.findall(r"droop ([-+0-9.]+) rad, predicted ([-+0-9.]+) rad", out)
    assert len(pairs) == 6
    for droop, predicted in ((float(a), float(b)) for a, b in pairs):
        assert droop == pytest.approx(predicted, abs=2e-4)  # [rad] 4 s is enough to settle
    assert float(pairs[2][0]) < -0.01  # the payload pulls the forearm down


def test_robust_controller_places_what_the_seed_drops(tmp_path: Path) -> None:
    out = run("robust_under_model_error.py", cwd=tmp_path)
    seed = re.search(r"seed: (\d) of 4 bricks placed.*exit code (\d)", out)
    robust = re.search(r"robust: (\d) of 4 bricks placed.*exit code (\d)", out)
    assert seed and robust, out
    assert seed.group(1) == "0" and seed.group(2) == "1"  # 20 % heavier, 0.5 kg unknown
    assert robust.group(1) == "4" and robust.group(2) == "0"


@pytest.mark.slow
def test_custom_pattern_places_both_bricks(tmp_path: Path) -> None:
    out = run("custom_pattern.py", "--out", str(tmp_path / "custom"), cwd=tmp_path)
    assert "exit code 0" in out
    assert re.search(r"bottom\s+placed", out) and re.search(r"top\s+placed", out)
    assert (tmp_path / "custom" / "report.json").is_file()


@pytest.mark.zenoh
def test_move_over_zenoh(tmp_path: Path) -> None:
    out = run("move_over_zenoh.py", "--speed", "10", cwd=tmp_path)
    assert "goal accepted: True" in out and "result: succeeded" in out


def test_the_working_set_is_importable_and_typed_alike() -> None:
    # every name in __all__ resolves, from the module the lazy table names, and the
    # TYPE_CHECKING imports (what type checkers see) list the same names
    import ast
    import importlib

    import pickplace

    tree = ast.parse(Path(pickplace.__file__).read_text(encoding="utf-8"))
    typed = {
        alias.name: node.module
        for block in tree.body
        if isinstance(block, ast.If) and ast.unparse(block.test) == "TYPE_CHECKING"
        for node in block.body
        if isinstance(node, ast.ImportFrom)
        for alias in node.names
    }
    assert set(pickplace.__all__) == set(typed) | {"__version__"}
    for name in pickplace.__all__:
        value = getattr(pickplace, name)
        if name != "__version__":
            assert value is getattr(importlib.import_module(typed[name]), name), name
