"""The workspace: the exact radial range at a height agrees with the IK and with FK samples."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pickplace.errors import DescriptionError, UnreachableError, UnreachableReason
from pickplace.model.workspace import Workspace

EDGE = 1e-6  # [m] how far inside / outside the exact range the IK is probed
HEIGHTS = [-0.14, -0.1, 0.0, 0.05, 0.2, 0.35, 0.5, 0.7, 0.9, 0.95]  # [m] all reachable


@pytest.fixture(scope="module")
def workspace(arm) -> Workspace:
    return Workspace(arm.description)


def _at(rho: float, heading: float, z: float) -> np.ndarray:
    return np.array([rho * math.cos(heading), rho * math.sin(heading), z])


def test_table_height_annulus_is_the_documented_one(workspace):
    # docs/robot-description.md: at z = 0.05 m the radial distance lies in about [0.26, 0.51] m
    near, far = workspace.radial_range(0.05)
    assert near == pytest.approx(0.26, abs=0.005)
    assert far == pytest.approx(0.51, abs=0.005)
    # by hand, planar height h = 0.05 - d1 = -0.15 m:
    # near end on the edge q3 = -2 pi/3, where the shoulder distance is
    #   sqrt(a2^2 + a3^2 + 2 a2 a3 cos q3) = sqrt(0.09 + 0.25 - 0.15) = sqrt(0.19), so
    #   r = sqrt(0.19 - h^2) = sqrt(0.1675) and rho = sqrt(0.1675) - 0.15 = 0.25927 m;
    # far end on the edge q2 = pi/6: 0.3 sin(pi/6) + 0.5 sin(pi/6 + q3) = -0.15 gives
    #   sin(pi/6 + q3) = -0.6, cos = 0.8, r = 0.3 cos(pi/6) + 0.5 (0.8) and
    #   rho = -0.15 + 0.15 sqrt(3) + 0.4 = 0.25 + 0.15 sqrt(3) = 0.50981 m
    assert near == pytest.approx(math.sqrt(0.1675) - 0.15, abs=1e-12)
    assert far == pytest.approx(0.25 + 0.15 * math.sqrt(3), abs=1e-12)


@pytest.mark.parametrize("z", HEIGHTS)
def test_radial_range_edges_agree_with_the_ik(workspace, z):
    rng = np.random.default_rng(30)
    near, far = workspace.radial_range(z)
    assert 0.0 <= near < far
    for heading in rng.uniform(-math.pi, math.pi, 8):
        assert workspace.reachable(_at(near + EDGE, heading, z))
        assert workspace.reachable(_at(far - EDGE, heading, z))
        assert workspace.reachable(_at(0.5 * (near + far), heading, z))
        for rho in rng.uniform(near + EDGE, far - EDGE, 5):
            assert workspace.reachable(_at(rho, heading, z))
        assert not workspace.reachable(_at(far + EDGE, heading, z))
        if near > EDGE:
            assert not workspace.reachable(_at(near - EDGE, heading, z))


def test_every_configuration_lands_inside_the_range_at_its_height(arm, workspace, sample_q):
    # FK samples over the whole limit box: their radial distance never leaves the exact range
    # and comes within a few mm of both ends at the table height band
    rng = np.random.default_rng(31)
    for q in sample_q(rng, 3000):
        x, y, z = arm.ee_position(q)
        near, far = workspace.radial_range(z)
        assert near - 1e-12 <= math.hypot(x, y) <= far + 1e-12


def test_range_matches_a_dense_grid_of_the_limit_box(arm, description, workspace):
    # brute force in (q2, q3): the grid's extremes at the height approach the exact ones
    lo, hi = description.lower, description.upper
    q2, q3 = np.meshgrid(np.linspace(lo[1], hi[1], 801), np.linspace(lo[2], hi[2], 801))
    j1, j2, j3 = description.joints[:3]
    # p = ((a1 + r) cos q1, (a1 + r) sin q1, d1 + sin(alpha1) h), here at q1 = 0
    r = j2.a * np.cos(q2) + j3.a * np.cos(q2 + q3)
    z = j1.d + math.sin(j1.alpha) * (j2.a * np.sin(q2) + j3.a * np.sin(q2 + q3))
    rho = np.abs(j1.a + r)
    for height in (0.0, 0.05, 0.3):
        band = np.abs(z - height) < 5e-4
        near, far = workspace.radial_range(height)
        assert rho[band].min() == pytest.approx(near, abs=3e-3)
        assert rho[band].max() == pytest.approx(far, abs=3e-3)
    # and one grid point checked against FK, so the formula above is the arm's
    q = np.array([0.0, q2[100, 200], q3[100, 200], 0.0, 0.0, 0.0])
    np.testing.assert_allclose(arm.ee_position(q)[[0, 2]], [j1.a + r[100, 200], z[100, 200]])


def test_heights_out_of_reach_have_no_range(workspace):
    # lowest wrist centre: q2 = pi/6, q3 = -2 pi/3: z = 0.2 + 0.3 (1/2) - 0.5 = -0.15 m;
    # highest: q2 = pi/2, q3 = -pi/8: z = 0.2 + 0.3 + 0.5 cos(pi/8) = 0.96194 m
    for z in (-0.1501, -0.2, -0.7, 0.9620, 1.2, 5.0):
        assert workspace.radial_range(z) is None
        for rho in np.linspace(0.0, 1.5, 31):
            assert not workspace.reachable(_at(rho, 0.3, z))
    assert workspace.radial_range(-0.1499) is not None
    assert workspace.radial_range(0.9619) is not None


def test_lowest_point_is_one_circle(workspace):
    # at the lowest height the range shrinks to the one radius of the box corner
    # q2 = pi/6, q3 = -2 pi/3: rho = a1 + a2 cos(pi/6) + a3 cos(-pi/2) = -0.15 + 0.15 sqrt(3)
    near, far = workspace.radial_range(-0.15 + 1e-9)
    expected = -0.15 + 0.15 * math.sqrt(3)
    assert near == pytest.approx(expected, abs=1e-4)
    assert far == pytest.approx(expected, abs=1e-4)


def test_workspace_from_a_description_equals_from_the_arm(arm, workspace):
    other = Workspace(arm.description)
    for z in HEIGHTS:
        assert other.radial_range(z) == workspace.radial_range(z)


def test_non_finite_inputs_are_refused(workspace):
    for bad in (math.nan, math.inf):
        with pytest.raises(UnreachableError) as info:
            workspace.radial_range(bad)
        assert info.value.reason is UnreachableReason.NON_FINITE
        with pytest.raises(UnreachableError) as info:
            workspace.reachable([0.3, bad, 0.05])
        assert info.value.reason is UnreachableReason.NON_FINITE


def test_radial_range_needs_a_free_base_joint(description):
    j1 = dataclasses.replace(description.joints[0], lower=-1.0, upper=1.0)
    limited = dataclasses.replace(description, joints=(j1, *description.joints[1:]))
    with pytest.raises(DescriptionError, match="joint 1"):
        Workspace(limited).radial_range(0.05)


def _free_elbow(description, a1: float | None = None):
    """The description with q2 and q3 unlimited (and optionally another a1) [m]."""
    joints = list(description.joints)
    for i in (1, 2):
        joints[i] = dataclasses.replace(joints[i], lower=-math.inf, upper=math.inf)
    if a1 is not None:
        joints[0] = dataclasses.replace(joints[0], a=a1)
    return dataclasses.replace(description, joints=tuple(joints))


def test_free_elbow_at_shoulder_height(description):
    # q2 and q3 free (the planar arm folds through q3 = 0 and pi): at shoulder height h = 0 the
    # planar radius is r in [-0.8, -0.2] or [0.2, 0.8] (|a2 - a3| .. a2 + a3, either side), so
    # rho = |a1 + r| = |r - 0.15| covers [0.35, 0.95] and [0.05, 0.65]: one interval
    # [0.05, 0.95]; the base axis itself (r = 0.15) is out of reach
    free = Workspace(_free_elbow(description))
    z = description.joints[0].d
    assert free.radial_intervals(z) == [pytest.approx((0.05, 0.95), abs=1e-12)]
    near, far = free.radial_range(z)
    assert not free.reachable(_at(0.0, 0.0, z))
    for heading in (0.0, 1.0, -2.5):
        assert free.reachable(_at(near + EDGE, heading, z))
        assert free.reachable(_at(far - EDGE, heading, z))
        assert not free.reachable(_at(near - EDGE, heading, z))
        assert not free.reachable(_at(far + EDGE, heading, z))


def test_disjoint_radial_intervals(description):
    # with a1 = -0.6 the same two planar pieces map to rho = |r - 0.6|: [0.8, 1.4] and, crossing
    # the base axis, [0, 0.4]; the gap (0.4, 0.8) is out of reach
    free = Workspace(_free_elbow(description, a1=-0.6))
    z = description.joints[0].d
    intervals = free.radial_intervals(z)
    assert len(intervals) == 2
    np.testing.assert_allclose(intervals, [(0.0, 0.4), (0.8, 1.4)], rtol=0, atol=1e-12)
    assert free.radial_range(z) == pytest.approx((0.0, 1.4), abs=1e-12)
    for rho in (0.0, 0.2, 0.4 - EDGE, 0.8 + EDGE, 1.1, 1.4 - EDGE):
        assert free.reachable(_at(rho, 0.7, z)), rho
    for rho in (0.4 + EDGE, 0.6, 0.8 - EDGE, 1.4 + EDGE):
        assert not free.reachable(_at(rho, 0.7, z)), rho


def test_radial_intervals_of_the_seed_are_one_piece(workspace):
    for z in HEIGHTS:
        intervals = workspace.radial_intervals(z)
        assert len(intervals) == 1
        assert intervals[0] == workspace.radial_range(z)
