"""The world of bricks: grasp the nearest within reach, carry with the ee, drop onto a support;
square footprints tested for overlap with the separating-axis test."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pickplace.model.brick import Brick
from pickplace.model.loader import load_description
from pickplace.sim.world import World, boxes_overlap, footprints_overlap, grasp_point

SIZE = 0.04  # [m]
THRESHOLD = 0.01  # [m] the shipped reach threshold
HALF_DIAGONAL = 0.5 * SIZE * math.sqrt(2.0)  # [m] centre to corner


def brick(name: str, x: float, y: float, z: float = 0.5 * SIZE, yaw: float = 0.0, size=SIZE):
    return Brick(name, size, yaw, (x, y, z))


def test_grasp_point_is_the_top_face_centre() -> None:
    np.testing.assert_array_equal(grasp_point(brick("a", 0.3, 0.1)), [0.3, 0.1, SIZE])


def test_grasp_takes_the_nearest_brick_within_the_threshold() -> None:
    ee = np.array([0.3, 0.0, SIZE])
    world = World.of(
        [
            brick("farther", 0.3 + 0.006, 0.0),  # 6 mm from the ee
            brick("nearest", 0.3, 0.003),  # 3 mm
            brick("out_of_reach", 0.3, -0.015),  # 15 mm: beyond the 1 cm threshold
        ]
    )
    assert world.grasp(ee, THRESHOLD) == "nearest"
    assert world.held == "nearest"
    assert world.grasp(ee, THRESHOLD) == ""  # already holding one
    assert world.held == "nearest"


def test_grasp_finds_nothing_beyond_the_threshold() -> None:
    world = World.of([brick("a", 0.3, 0.0), brick("b", 0.3, 0.05)])
    ee = np.array([0.3, 0.0, SIZE + 0.0105])  # 1.05 cm above a's grasp point
    assert world.grasp(ee, THRESHOLD) == ""
    assert world.held == ""
    ee = np.array([0.3, 0.0, SIZE + 0.0095])
    assert world.grasp(ee, THRESHOLD) == "a"


def test_grasp_measures_to_the_top_face_not_the_centre() -> None:
    """A tall brick's centre is far from the ee, its top face is not."""
    tall = brick("tall", 0.3, 0.0, z=0.05, size=0.1)
    world = World.of([tall])
    assert world.grasp(np.array([0.3, 0.0, 0.1]), THRESHOLD) == "tall"


def test_carry_moves_the_held_brick_with_the_ee() -> None:
    other = brick("other", 0.35, 0.1)
    world = World.of([brick("a", 0.3, 0.0), other])
    assert world.grasp(np.array([0.3, 0.0, SIZE]), THRESHOLD) == "a"
    ee = np.array([0.25, -0.1, 0.3])
    world.carry(ee, 0.7)
    held = world.bricks["a"]
    assert held.position == pytest.approx((0.25, -0.1, 0.3 - 0.5 * SIZE), abs=1e-15)
    assert held.yaw == 0.7
    assert world.bricks["other"] == other
    ee2 = np.array([0.4, 0.2, 0.15])
    world.carry(ee2, -0.2)
    assert world.bricks["a"].position == pytest.approx((0.4, 0.2, 0.15 - 0.5 * SIZE), abs=1e-15)


def test_carry_with_nothing_held_changes_nothing() -> None:
    world = World.of([brick("a", 0.3, 0.0)])
    before = world.snapshot()
    world.carry(np.array([0.1, 0.1, 0.3]), 1.0)
    assert world.snapshot() == before


def held_at(world: World, name: str, x: float, y: float, z: float, yaw: float = 0.0) -> None:
    """Grasp `name` where it lies and carry it to (x, y, z) (its centre) turned by yaw."""
    assert world.grasp(grasp_point(world.bricks[name]), THRESHOLD) == name
    world.carry(np.array([x, y, z + 0.5 * world.bricks[name].size]), yaw)


def test_release_drops_onto_the_table() -> None:
    world = World.of([brick("a", 0.3, 0.0), brick("b", 0.4, 0.2)])
    held_at(world, "a", 0.3, -0.2, 0.25, yaw=0.4)
    assert world.release() == "a"
    assert world.held == ""
    dropped = world.bricks["a"]
    assert dropped.position == (0.3, -0.2, 0.5 * SIZE)  # x, y kept, on the table
    assert dropped.yaw == 0.4
    assert world.release() == ""  # nothing held any more


def test_release_drops_onto_the_brick_below() -> None:
    small = 0.03
    world = World.of([brick("base", 0.3, 0.0), brick("top", 0.4, 0.2, z=0.5 * small, size=small)])
    held_at(world, "top", 0.305, 0.004, 0.3)  # over the base, a little off centre
    world.release()
    assert world.bricks["top"].position[2] == pytest.approx(SIZE + 0.5 * small, abs=1e-12)
    assert world.bricks["top"].position[:2] == pytest.approx((0.305, 0.004), abs=1e-12)


def test_release_drops_onto_the_highest_support_under_the_footprint() -> None:
    world = World.of(
        [
            brick("low", 0.30, 0.0),
            brick("stack1", 0.34, 0.0),
            brick("stack2", 0.34, 0.0, z=1.5 * SIZE),  # on stack1: top at 2 SIZE
            brick("beside", 0.40, 0.2),
            brick("held", 0.2, -0.2),
        ]
    )
    # straddling 'low' and the stack: it lands on the stack's top
    held_at(world, "held", 0.32, 0.0, 0.4)
    world.release()
    assert world.bricks["held"].position[2] == pytest.approx(2 * SIZE + 0.5 * SIZE, abs=1e-12)


def test_a_brick_beside_or_above_is_no_support() -> None:
    world = World.of([brick("beside", 0.3, 0.0), brick("held", 0.2, -0.2)])
    # beside: footprints touch edge to edge at x = 0.32, which is no overlap
    held_at(world, "held", 0.3 + SIZE, 0.0, 0.3)
    world.release()
    assert world.bricks["held"].position[2] == pytest.approx(0.5 * SIZE, abs=1e-12)

    # a brick whose bottom is above the held brick's bottom does not hold it up
    world = World.of([brick("roof", 0.3, 0.0, z=0.3), brick("held", 0.2, -0.2)])
    held_at(world, "held", 0.3, 0.0, 0.1)
    world.release()
    assert world.bricks["held"].position[2] == pytest.approx(0.5 * SIZE, abs=1e-12)


def test_snapshot_is_in_name_order() -> None:
    world = World.of([brick("c", 0.3, 0.0), brick("a", 0.4, 0.0), brick("b", 0.5, 0.0)])
    assert [b.name for b in world.snapshot()] == ["a", "b", "c"]
    assert world.held == ""


# -- footprints ---------------------------------------------------------------------------


def square(x: float, y: float, yaw: float = 0.0, size: float = 0.1) -> Brick:
    return Brick("s", size, yaw, (x, y, 0.5 * size))


def test_axis_aligned_squares_touching_edges_do_not_overlap() -> None:
    a = square(0.0, 0.0)
    assert not footprints_overlap(a, square(0.1, 0.0))  # edge to edge
    assert not footprints_overlap(a, square(0.0, -0.1))
    assert not footprints_overlap(a, square(0.1, 0.1))  # corner to corner
    assert footprints_overlap(a, square(0.099, 0.0))
    assert footprints_overlap(a, square(0.05, 0.05))
    assert not footprints_overlap(a, square(0.1001, 0.0))


def test_squares_rotated_by_a_quarter_turn_are_the_same_squares() -> None:
    a = square(0.0, 0.0)
    assert not footprints_overlap(a, square(0.1, 0.0, yaw=math.pi / 2))
    assert footprints_overlap(a, square(0.099, 0.0, yaw=math.pi / 2))


def test_a_45_degree_square_overlaps_where_its_corner_enters() -> None:
    """Square b turned 45 degrees, its corner pointing at a's right edge (x = 0.05)."""
    a = square(0.0, 0.0)
    corner = 0.05 * math.sqrt(2.0)  # [m] b's centre to corner
    assert footprints_overlap(a, square(0.05 + corner - 0.002, 0.0, yaw=math.pi / 4))
    assert not footprints_overlap(a, square(0.05 + corner + 0.002, 0.0, yaw=math.pi / 4))


def test_a_45_degree_square_facing_a_corner_is_separated_on_the_diagonal() -> None:
    """b's edge faces a's corner along the diagonal: their bounding boxes overlap, yet the
    squares do not until b's centre is closer than a's half-diagonal plus b's half-side."""
    a = square(0.0, 0.0)
    gap = 0.05 * math.sqrt(2.0) + 0.05  # [m] along the diagonal, centre to centre
    unit = 1.0 / math.sqrt(2.0)
    for d, overlaps in ((gap + 0.01, False), (gap - 0.01, True)):
        b = square(d * unit, d * unit, yaw=math.pi / 4)
        assert footprints_overlap(a, b) is overlaps
        assert footprints_overlap(b, a) is overlaps  # symmetric


def test_footprint_margin_grows_both_squares() -> None:
    a, b = square(0.0, 0.0), square(0.11, 0.0)  # 1 cm apart
    assert not footprints_overlap(a, b)
    assert not footprints_overlap(a, b, margin=0.004)  # 8 mm of growth: still 2 mm apart
    assert footprints_overlap(a, b, margin=0.006)


def test_boxes_overlap_needs_both_footprint_and_height() -> None:
    a = brick("a", 0.3, 0.0)
    assert boxes_overlap(a, brick("b", 0.31, 0.0))
    assert not boxes_overlap(a, brick("b", 0.31, 0.0, z=1.5 * SIZE))  # stacked: faces touch
    assert boxes_overlap(a, brick("b", 0.31, 0.0, z=1.4 * SIZE))
    assert not boxes_overlap(a, brick("b", 0.3 + SIZE, 0.0))  # side by side


def test_the_robot_ignores_targets_outside_the_limits_and_unnamed_bricks() -> None:
    from pickplace.comm.bus import RequestRefusedError
    from pickplace.comm.messages import (
        JointCommand,
        ReferenceMode,
        WorldRequest,
        WorldState,
    )
    from pickplace.nodes.system import InProcessSystem
    from pickplace.sim.reference import ReferenceKind

    description = load_description()
    with InProcessSystem(description) as system:
        robot, keys = system.side.robot, system.keys
        before = robot.loop.reference.target.copy()
        outside = np.array(description.rest_q)
        outside[1] = description.upper[1] + 0.1  # q2 past its upper limit
        command = JointCommand(ReferenceMode.MOVE, ReferenceKind.STEP, tuple(outside.tolist()))
        system.bus.publish(keys.joint_command, command)
        robot.tick()
        np.testing.assert_array_equal(robot.loop.reference.target, before)
        unnamed = Brick("", 0.05, 0.0, (0.4, 0.0, 0.025))
        with pytest.raises(RequestRefusedError, match="non-empty"):
            system.bus.request(keys.world, WorldRequest(bricks=(unnamed,)), WorldState, 1.0)
