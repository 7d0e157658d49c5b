"""Brick patterns: which bricks start where and where they must go, validated before motion.

File format (TOML):

    name = "row"
    brick_size = 0.05              # cube edge [m]
    [[brick]]
    name = "b1"
    from = [0.40, -0.20, 0.025, 0.0]   # brick centre in the base frame, yaw [m, m, m, rad]
    to   = [0.40,  0.20, 0.025, 0.0]

Bricks move in file order. Validation replays that order on an empty-handed world: no two
bricks overlap at the start; each brick, when its turn comes, has nothing on top of it; its
goal overlaps no brick still in the way (not yet moved, or already placed) and rests on the
table or on a brick already there; every grasp and approach point is within the arm's reach.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from pickplace.comm.codec import world_size_problem
from pickplace.errors import ConfigError, UnreachableError
from pickplace.files import load_toml, path_status
from pickplace.model.arm import Arm
from pickplace.model.brick import Brick
from pickplace.model.ik import tool_down_pose
from pickplace.model.loader import load_arm
from pickplace.sim.world import boxes_overlap, footprints_overlap, grasp_position
from pickplace.text import printable

SUPPORT_TOLERANCE = 1e-6  # [m] a face this close to another counts as resting on it
CLEARANCE_MARGIN = 0.03  # [m] travel height above the tallest brick top plus a brick
MAX_NAME = 64  # [characters] pattern and brick names: they go into messages and reports
_TOP_KEYS = ("name", "brick_size", "brick")
_BRICK_KEYS = ("name", "from", "to")


class PatternError(ConfigError):
    """A pattern file that cannot be run; the message names the brick and the problem."""


@dataclass(frozen=True)
class BrickTask:
    """One brick to move: its start and goal as brick centres with yaw."""

    name: str
    start: tuple[float, float, float, float]  # [m, m, m, rad]
    goal: tuple[float, float, float, float]  # [m, m, m, rad]
    depends_on: tuple[str, ...]  # bricks that must have moved/been placed first

    def brick_at(self, pose: tuple[float, float, float, float], size: float) -> Brick:
        """This brick as a `Brick` at `pose`."""
        return Brick(self.name, size, pose[3], pose[:3])


@dataclass(frozen=True)
class Pattern:
    """A validated pattern; `travel_height` is the ee height for moves between bricks."""

    name: str
    brick_size: float  # [m]
    bricks: tuple[BrickTask, ...]
    travel_height: float  # [m] ee height that clears every brick top with a brick hanging
    source: str

    def start_bricks(self) -> tuple[Brick, ...]:
        """The bricks where they start."""
        return tuple(b.brick_at(b.start, self.brick_size) for b in self.bricks)


def shipped_patterns() -> dict[str, Path]:
    """Name to path of each pattern shipped with the package."""
    folder = Path(str(resources.files("pickplace.task") / "patterns"))
    return {p.stem: p for p in sorted(folder.glob("*.toml"))}


def resolve_pattern(name_or_path: str) -> Path:
    """A shipped pattern's name (row, tower, pyramid) or a file path, as a path."""
    shipped = shipped_patterns()
    if name_or_path in shipped:
        return shipped[name_or_path]
    path = Path(name_or_path)
    # anything else that exists is refused by read_text, saying why
    if path_status(path, PatternError, "pattern") is None:
        names = ", ".join(shipped)
        raise PatternError(
            f"pattern {name_or_path!r} is neither a shipped one ({names}) nor a file"
        )
    return path


def load_pattern(name_or_path: str, arm: Arm | None = None) -> Pattern:
    """Read and validate a pattern for `arm` (default: the seed arm).

    `name_or_path` is a shipped pattern's name (row, tower, pyramid) or a TOML file;
    `PatternError` names what is wrong.
    """
    arm = arm or load_arm()
    path = resolve_pattern(name_or_path)
    raw = load_toml(path, "pattern", PatternError)
    return parse_pattern(raw, arm, str(path))


def _keys(table: Mapping[str, Any], allowed: tuple[str, ...], where: str) -> None:
    for key in allowed:
        if key not in table:
            raise PatternError(f"{where}: missing field {key!r}")
    for key in table:
        if key not in allowed:
            raise PatternError(f"{where}: unknown field {key!r} (allowed: {', '.join(allowed)})")


def _pose(value: Any, where: str) -> tuple[float, float, float, float]:
    if not isinstance(value, list) or len(value) != 4:
        raise PatternError(f"{where}: must be [x, y, z, yaw] (4 numbers), got {value!r:.80}")
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        raise PatternError(f"{where}: must be numbers, got {value!r:.80}")
    try:
        pose = tuple(float(v) for v in value)
    except OverflowError:  # an integer with hundreds of digits
        raise PatternError(f"{where}: number too large in {value!r:.80}") from None
    if not all(math.isfinite(v) for v in pose):
        raise PatternError(f"{where}: NaN or inf in {value!r:.80}")
    return pose  # type: ignore[return-value]


def parse_pattern(
    raw: Mapping[str, Any], arm: Arm | None = None, source: str = "<pattern>"
) -> Pattern:
    """Validate a parsed pattern for `arm` (default: the seed arm); see the module docstring.

    `raw` is what a pattern file holds, as a dict: name, brick_size and a list of bricks
    with name, from and to ([x, y, z, yaw] of the brick centre, in m and rad).
    """
    arm = arm or load_arm()
    _keys(raw, _TOP_KEYS, source)
    name = raw["name"]
    if not isinstance(name, str) or not name:
        raise PatternError(f"{source}: name must be a non-empty string")
    if len(name) > MAX_NAME:
        raise PatternError(f"{source}: name has {len(name)} characters, more than {MAX_NAME}")
    if not printable(name):
        raise PatternError(f"{source}: name must be printable text, got {name!r:.80}")
    size = raw["brick_size"]
    if isinstance(size, bool) or not isinstance(size, int | float):
        raise PatternError(f"{source}: brick_size must be a positive number, got {size!r:.80}")
    try:
        size = float(size)
    except OverflowError:  # an integer with hundreds of digits
        size = math.inf
    if not (math.isfinite(size) and size > 0):
        raise PatternError(f"{source}: brick_size must be a positive number, got {size!r}")
    entries = raw["brick"]
    if (
        not isinstance(entries, list)
        or not entries
        or not all(isinstance(e, dict) for e in entries)
    ):
        raise PatternError(f"{source}: needs at least one [[brick]] table")

    names: list[str] = []
    starts, goals = {}, {}
    for i, entry in enumerate(entries):
        where = f"{source}: brick {entry.get('name', f'#{i + 1}')!r}"
        _keys(entry, _BRICK_KEYS, where)
        brick_name = entry["name"]
        if not isinstance(brick_name, str) or not brick_name:
            raise PatternError(f"{source}: brick #{i + 1}: name must be a non-empty string")
        if len(brick_name) > MAX_NAME:
            raise PatternError(
                f"{source}: brick #{i + 1}: name has {len(brick_name)} characters, "
                f"more than {MAX_NAME}"
            )
        if not printable(brick_name):
            raise PatternError(
                f"{source}: brick #{i + 1}: name must be printable text, got {brick_name!r:.80}"
            )
        if brick_name in names:
            raise PatternError(f"{source}: duplicate brick name {brick_name!r}")
        names.append(brick_name)
        starts[brick_name] = _pose(entry["from"], f"{where}: from")
        goals[brick_name] = _pose(entry["to"], f"{where}: to")

    _check_world_size(names, source)  # before the replay, which is quadratic in bricks
    depends = _replay(names, starts, goals, size, source)
    top = max(p[2] for p in (*starts.values(), *goals.values())) + 0.5 * size
    travel = top + size + CLEARANCE_MARGIN
    for brick_name in names:
        for label, pose in (("start", starts[brick_name]), ("goal", goals[brick_name])):
            _check_reach(arm, brick_name, label, pose, size, travel, source)
    bricks = tuple(BrickTask(n, starts[n], goals[n], tuple(sorted(depends[n]))) for n in names)
    return Pattern(name, size, bricks, travel, source)


def _check_world_size(names: list[str], source: str) -> None:
    """Refuse a pattern whose world could not travel in one message: the demo would fail
    only after its set-up."""
    problem = world_size_problem(names)
    if problem is not None:
        raise PatternError(f"{source}: {problem}")


def _start_world(
    names: Sequence[str], starts: Mapping[str, tuple[float, ...]], size: float, source: str
) -> dict[str, Brick]:
    """The bricks at their starts, by name; raise if two overlap or one does not rest."""
    world = {n: _brick(n, starts[n], size) for n in names}
    for a, b in itertools.combinations(names, 2):
        if boxes_overlap(world[a], world[b]):
            raise PatternError(f"{source}: bricks {a!r} and {b!r} overlap at the start")
    for a in names:
        brick = world[a]
        if brick.position[2] - 0.5 * size < -SUPPORT_TOLERANCE:
            raise PatternError(f"{source}: brick {a!r}: start is below the table")
        if _supports(brick, [world[o] for o in names if o != a]) is None:
            raise PatternError(f"{source}: brick {a!r}: start has no support (table or brick)")
    return world


def _check_nothing_on_top(
    here: Brick, others: Mapping[str, Brick], size: float, source: str
) -> None:
    """Raise if another brick still sits on `here` when its turn comes."""
    for other in others.values():
        resting = abs(other.position[2] - 0.5 * size - (here.position[2] + 0.5 * size))
        if resting < SUPPORT_TOLERANCE and footprints_overlap(other, here):
            raise PatternError(
                f"{source}: brick {here.name!r}: {other.name!r} still sits on top of it when "
                "its turn comes"
            )


def _goal_supports(
    goal: Brick, others: Mapping[str, Brick], moved: set[str], size: float, source: str
) -> list[str]:
    """The names `goal` rests on ([] for the table); raise if it is below the table,
    overlaps another brick or floats."""
    if goal.position[2] - 0.5 * size < -SUPPORT_TOLERANCE:
        raise PatternError(f"{source}: brick {goal.name!r}: goal is below the table")
    for other in others.values():
        if boxes_overlap(goal, other):
            why = "has not moved yet" if other.name not in moved else "is already there"
            raise PatternError(
                f"{source}: brick {goal.name!r}: goal overlaps {other.name!r}, which {why}"
            )
    supports = _supports(goal, list(others.values()))
    if supports is None:
        raise PatternError(f"{source}: brick {goal.name!r}: goal has no support (table or brick)")
    return supports


def _brick(name: str, pose: tuple[float, ...], size: float) -> Brick:
    return Brick(name, size, pose[3], tuple(pose[:3]))


def _supports(brick: Brick, others: list[Brick]) -> list[str] | None:
    """Names of the bricks it rests on ([] for the table), or None when it floats."""
    bottom = brick.position[2] - 0.5 * brick.size
    if abs(bottom) < SUPPORT_TOLERANCE:
        return []
    below = [
        other.name
        for other in others
        if abs(bottom - other.position[2] - 0.5 * other.size) < SUPPORT_TOLERANCE
        and footprints_overlap(brick, other)
    ]
    return below or None


def _replay(
    names: Sequence[str],
    starts: Mapping[str, tuple[float, ...]],  # by brick name
    goals: Mapping[str, tuple[float, ...]],
    size: float,
    source: str,
) -> dict[str, set[str]]:
    """Run the pattern's order on paper; raise on the first impossible step.

    Returns, for each brick, the bricks it depends on: the brick its goal rests on, and
    bricks whose start its goal overlaps (they must have moved away first).
    """
    world = _start_world(names, starts, size, source)
    moved: set[str] = set()
    depends: dict[str, set[str]] = {n: set() for n in names}
    for a in names:
        here = world.pop(a)
        _check_nothing_on_top(here, world, size, source)
        goal = _brick(a, goals[a], size)
        depends[a].update(_goal_supports(goal, world, moved, size, source))
        for b in moved:
            if boxes_overlap(goal, _brick(b, starts[b], size)):
                depends[a].add(b)
        world[a] = goal
        moved.add(a)
    for a in names:  # a brick also waits for whatever its supports wait for
        stack = list(depends[a])
        while stack:
            b = stack.pop()
            for c in depends[b] - depends[a]:
                depends[a].add(c)
                stack.append(c)
    return depends


def _check_reach(
    arm: Arm,
    name: str,
    label: str,
    pose: tuple[float, ...],
    size: float,
    travel: float,
    source: str,
) -> None:
    grasp = grasp_position(pose, size)
    above = np.array([grasp[0], grasp[1], travel])
    for what, point in (("grasp point", grasp), ("approach point above it", above)):
        try:
            arm.ik_nearest(tool_down_pose(point, pose[3]), arm.description.rest_q)
        except UnreachableError as exc:
            raise PatternError(
                f"{source}: brick {name!r}: {label} out of reach: {what}: {exc}"
            ) from None
