"""The message codec: msgspec's against the hand-written reflective one it replaced.

Run it with `.venv/bin/python benchmarks/bench_codec.py` (about a minute) from a git
checkout; the exit status is 1 when the target fails. It measures, in one run:

1. `encode` and `decode` of three representative messages, in microseconds a message: the
   robot's JointState (published at 50 Hz, the hot one), a WorldState of MAX_BRICKS bricks
   (the largest message a run sends) and a GoalRequest of a MoveToGoal. The old codec is
   measured from git: the package as it was at HAND_WRITTEN_CODEC (the last commit with the
   reflective codec) is extracted into a temporary folder, and this same script measures it
   in a fresh interpreter with that folder first on the path; the new codec is measured
   the same way from this checkout's `src`. Old and new take turns, ROUNDS times, so that a
   change in the machine's load hits both alike; each figure is the best of its rounds.
   Both trees' interpreters cache bytecode in one temporary folder (whatever
   PYTHONDONTWRITEBYTECODE says), so that neither is compiled at every start.
2. Import times (`python -X importtime`, old and new trees in turns, IMPORT_RUNS each) of
   `pickplace.comm.messages`, `pickplace.comm.codec` and of what `pickplace demo` loads
   (`from pickplace import run_demo`), counting the modules a bare interpreter does not
   import. Each is given two ways: the median over the runs of their total time (for one
   module, the cumulative time `python -X importtime -c 'import M'` shows; on a loaded
   machine it swings by more than the change, numpy and Pinocchio being most of it), and
   the cost of what differs between the trees with that noise taken out: the least self
   time over the runs of each module that is the package's own or that only one tree
   imports, summed (the others are the same code in both). The verdict on the latter
   (new <= old) is printed but does not set the exit status.
3. The target: the new codec at least as fast as the old for both encode and decode of
   every message (ratio new/old <= 1), PASS or FAIL.

The messages hold full-precision numbers (as a simulation makes them), the longest names
a pattern allows and a real client id and secret; every figure is checked to round-trip.
"""

from __future__ import annotations

import io
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import tarfile
import tempfile
import timeit
from dataclasses import dataclass
from pathlib import Path
from typing import Any

HAND_WRITTEN_CODEC = "70e8668cc3d0a69fa0c25b8ba467f174f66c4b24"  # main, before msgspec
ROOT = Path(__file__).resolve().parents[1]  # the checkout: src/ holds the new codec
ROUNDS = 3  # measuring processes of each codec, alternating
REPEATS = 5  # timings of each figure in a process (the best is kept)
SECONDS = 0.1  # [s] about how long one timing runs
IMPORT_RUNS = 10  # `python -X importtime` runs of each tree and statement, alternating
IMPORTS = (  # run_demo: the demo's modules, which the package loads on first use
    "import pickplace.comm.messages",
    "import pickplace.comm.codec",
    "from pickplace import run_demo",
)
_IMPORT_LINE = re.compile(r"^import time:\s+(\d+) \|\s+\d+ \| *(\S+)$", re.MULTILINE)
MESSAGES = ("JointState", "WorldState", "GoalRequest")
BRICKS = 100  # in the WorldState: the robot's MAX_BRICKS


# -- in the measuring process (`bench_codec.py --measure`) --------------------------------


def _messages() -> dict[str, Any]:
    """The representative messages, built with the constructors both codecs share."""
    from pickplace.comm.messages import Brick, GoalRequest, JointState, MoveToGoal, WorldState

    q = (0.123456789012345, 1.4012345678901, -1.39876543210987, 0.0, 1e-17, -3.14159265358979)
    state = JointState(
        t=123.45600000000002,
        q=q,
        qd=tuple(x * 0.5 for x in q),
        q_ref=q,
        tau=(12.3456789, -45.678901, 3.21e-05, 0.0, -1.2345e-08, 7.654321),
        saturated=(False, False, True, False, False, False),
        held="b17",
        grip_seq=42,
        instance="d3b07384d113edec49eaa6238ad5ff00",
    )
    bricks = tuple(  # names of 64 characters, the longest a pattern allows
        Brick(f"b{i}".rjust(64, "x"), 0.05, 0.1 * i - 5.0, (0.4 + i * 1e-3, -0.2, 0.025))
        for i in range(BRICKS)
    )
    client = "planner-vm-12345-" + "0123456789abcdef" * 2
    goal = MoveToGoal(0.005, 10.0, position=(0.412345678901, -0.1987654321, 0.0612345), yaw=0.7)
    return {
        "JointState": state,
        "WorldState": WorldState(bricks, held=bricks[-1].name),
        "GoalRequest": GoalRequest("9f" * 16, client, goal, "ab" * 32),
    }


def _best(run: Any) -> float:
    """[us] the best of REPEATS timings of `run()`, each about SECONDS long."""
    timer = timeit.Timer(run)
    number = max(1, int(SECONDS / max(timer.timeit(1), 1e-7)))
    return min(timer.repeat(REPEATS, number)) / number * 1e6


def measure() -> dict[str, dict[str, float]]:
    """{message: {"encode": us, "decode": us, "bytes": n}} with the codec on the path."""
    from pickplace.comm.codec import decode, encode

    figures = {}
    for name, message in _messages().items():
        kind, packet = type(message), encode(message)
        if decode(packet, kind) != message:
            raise RuntimeError(f"{name} does not round-trip")
        figures[name] = {
            "encode": _best(lambda m=message: encode(m)),
            "decode": _best(lambda p=packet, k=kind: decode(p, k)),
            "bytes": len(packet),
        }
    return figures


# -- the driver ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Tree:
    """A source tree of the package, measured in interpreters that have it first on the path."""

    src: Path
    bytecode: Path  # where those interpreters cache bytecode (shared, outside the checkout)

    def environment(self) -> dict[str, str]:
        """This process's environment, with `src` first on the module path and bytecode
        cached for both trees alike (whatever PYTHONDONTWRITEBYTECODE says here): a tree
        compiled at every import would look slower than it is."""
        kept = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        return {**kept, "PYTHONPATH": str(self.src), "PYTHONPYCACHEPREFIX": str(self.bytecode)}


def _check_tree(tree: Tree) -> None:
    """Fail unless a fresh interpreter of `tree` imports the codec from its src."""
    where = subprocess.run(
        [sys.executable, "-c", "import pickplace.comm.codec as c; print(c.__file__)"],
        env=tree.environment(),
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    if not Path(where).is_relative_to(tree.src):
        raise RuntimeError(f"with {tree.src} first on the path, the codec came from {where}")


def _measured(tree: Tree) -> dict[str, dict[str, float]]:
    """One measuring process's figures for the codec of `tree`."""
    done = subprocess.run(
        [sys.executable, __file__, "--measure"],
        env=tree.environment(),
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        raise RuntimeError(f"measuring {tree.src} failed:\n{done.stderr}")
    return json.loads(done.stdout)


def _import_times(tree: Tree, statement: str) -> dict[str, int]:
    """{module: self time [us]} of everything an interpreter of `tree` imports to run
    `statement`."""
    done = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", statement],
        env=tree.environment(),
        capture_output=True,
        text=True,
        check=True,
    )
    return {m[2]: int(m[1]) for m in _IMPORT_LINE.finditer(done.stderr)}


def _extract_old_tree(folder: Path) -> Path:
    """The package at HAND_WRITTEN_CODEC, extracted under `folder`; its src folder."""
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", "--format=tar", HAND_WRITTEN_CODEC, "src/pickplace"],
        capture_output=True,
        check=True,
    ).stdout
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(folder, filter="data")
    return folder / "src"


def _best_of(rounds: list[dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """Each figure's minimum over the rounds."""
    return {
        name: {key: min(r[name][key] for r in rounds) for key in rounds[0][name]}
        for name in MESSAGES
    }


def _compare_codecs(old_tree: Tree, new_tree: Tree) -> bool:
    """Print the codec figures and ratios; whether the new is at least as fast everywhere."""
    old_rounds, new_rounds = [], []
    for _ in range(ROUNDS):
        old_rounds.append(_measured(old_tree))
        new_rounds.append(_measured(new_tree))
    old, new = _best_of(old_rounds), _best_of(new_rounds)
    print(f"  {'message':<12} {'':>6} {'old us':>9} {'new us':>9} {'new/old':>8}  bytes old/new")
    met = True
    for name in MESSAGES:
        for what in ("encode", "decode"):
            ratio = new[name][what] / old[name][what]
            met = met and ratio <= 1.0
            size = f"{old[name]['bytes']:.0f}/{new[name]['bytes']:.0f}" if what == "encode" else ""
            line = f"  {name:<12} {what:>6} {old[name][what]:9.2f} {new[name][what]:9.2f}"
            print(f"{line} {ratio:8.3f}  {size}".rstrip())
    return met


def _import_figures(
    runs: list[dict[str, int]], startup: set[str], differing: set[str]
) -> tuple[float, float]:
    """[ms] the median of the runs' total import times, counting the modules a bare
    interpreter does not import (not in `startup`); and the least self time of each module
    in `differing` (0 for one this tree does not import), summed."""
    totals = [sum(t for m, t in r.items() if m not in startup) for r in runs]
    least = sum(min((r[m] for r in runs if m in r), default=0) for m in differing)
    return statistics.median(totals) / 1000, least / 1000


def _differing(old: list[dict[str, int]], new: list[dict[str, int]]) -> set[str]:
    """The modules whose import cost the change can alter: the package's own, and those
    that only one tree imports."""
    old_modules, new_modules = set().union(*old), set().union(*new)
    own = {m for m in old_modules | new_modules if m.split(".")[0] == "pickplace"}
    return own | (old_modules ^ new_modules)


def _compare_imports(old_tree: Tree, new_tree: Tree) -> None:
    """Print the import times, old and new, and whether the new costs no more."""
    trees = (old_tree, new_tree)
    startup = {tree: set(_import_times(tree, "pass")) for tree in trees}
    for statement in IMPORTS:
        runs: dict[Tree, list[dict[str, int]]] = {tree: [] for tree in trees}
        for tree in trees:
            _import_times(tree, statement)  # warm-up: caches the bytecode
        for _ in range(IMPORT_RUNS):
            for tree in trees:
                runs[tree].append(_import_times(tree, statement))
        differing = _differing(runs[old_tree], runs[new_tree])
        old, new = (_import_figures(runs[tree], startup[tree], differing) for tree in trees)
        verdict = "PASS" if new[1] <= old[1] else "FAIL"
        print(f"  {statement}: median old {old[0]:.1f} ms, new {new[0]:.1f} ms;")
        print(
            f"    what differs, least self times summed: old {old[1]:.1f} ms,"
            f" new {new[1]:.1f} ms ({new[1] - old[1]:+.1f} ms): {verdict}"
        )


def main() -> int:
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"bench_codec: {os.cpu_count()} CPUs, load average {load}, {platform.python_version()}")
    print(f"  old: the reflective codec at {HAND_WRITTEN_CODEC[:12]}; new: {ROOT / 'src'}")
    with tempfile.TemporaryDirectory(prefix="bench_codec-") as tmp:
        bytecode = Path(tmp) / "bytecode"
        old_tree = Tree(_extract_old_tree(Path(tmp) / "old"), bytecode)
        new_tree = Tree(ROOT / "src", bytecode)
        _check_tree(old_tree)
        _check_tree(new_tree)
        met = _compare_codecs(old_tree, new_tree)
        _compare_imports(old_tree, new_tree)
    verdict = "PASS" if met else "FAIL"
    print(f"  target: new encode and decode at least as fast as old for every message: {verdict}")
    return 0 if met else 1


if __name__ == "__main__":
    if sys.argv[1:] == ["--measure"]:
        print(json.dumps(measure()))
        sys.exit(0)
    sys.exit(main())
