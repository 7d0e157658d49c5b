"""Where the wrist centre can go: a reachability test and the exact radial range at a height.

The end-effector origin is the wrist centre, so reachability is a question about positions
only (the spherical wrist then sets any orientation). In the notation of `pickplace.model.ik`, a
position is p = ((a1 + r) cos q1, (a1 + r) sin q1, d1 + s1 h) with the planar two-link arm
r = a2 cos q2 + a3 cos(q2 + q3), h = a2 sin q2 + a3 sin(q2 + q3), and (q2, q3) confined to the
box of joint limits. At a fixed height the reachable radial distances from the base axis,
rho = hypot(x, y) = |a1 + r|, follow from the radii r on the level set
{(q2, q3) in the box : h(q2, q3) = h}. Inside the box the planar map is a local
diffeomorphism except where its Jacobian determinant a2 a3 sin q3 vanishes, so the ends of the
reachable r-intervals lie on the box's edges or on the lines q3 = k pi; each of those meets the
level set in closed form (one sine equation), with no sampling. Every geometric number is read
from the description through `CraneIK`.
"""

from __future__ import annotations

import math

import numpy as np

from pickplace.errors import DescriptionError, UnreachableError, UnreachableReason
from pickplace.model.description import RobotDescription
from pickplace.model.ik import CraneIK

EDGE_TOLERANCE = 1e-12  # [rad] an edge crossing this far outside the box still counts
TWO_PI = 2.0 * math.pi


def _turn_interval(lower: float, upper: float) -> tuple[float, float]:
    """[rad] the interval a joint covers, at most one full turn (the geometry is 2 pi periodic)."""
    if upper - lower < TWO_PI:  # both limits finite and less than a turn apart
        return lower, upper
    start = (
        lower if math.isfinite(lower) else (upper - TWO_PI if math.isfinite(upper) else -math.pi)
    )
    return start, start + TWO_PI


def _angles_in(base: float, lo: float, hi: float) -> list[float]:
    """[rad] every base + 2 pi k inside [lo, hi] (within EDGE_TOLERANCE, clamped onto it)."""
    k_first = math.ceil((lo - EDGE_TOLERANCE - base) / TWO_PI)
    k_last = math.floor((hi + EDGE_TOLERANCE - base) / TWO_PI)
    return [min(max(base + TWO_PI * k, lo), hi) for k in range(k_first, k_last + 1)]


def _sine_roots(s: float) -> tuple[float, ...]:
    """[rad] the angles x in (-pi, pi] with sin x = s, none when |s| > 1 (beyond rounding)."""
    if abs(s) > 1.0 + 1e-12:
        return ()
    x = math.asin(max(-1.0, min(1.0, s)))
    return (x, math.pi - x)


class Workspace:
    """Reachable positions of one arm's wrist centre, within its joint limits.

    Built from a `RobotDescription` (crane-like, as `CraneIK` requires). Holds no
    mutable state shared with the arm.
    """

    def __init__(self, description: RobotDescription) -> None:
        self.description = description
        self._ik = CraneIK(description)
        ik = self._ik
        self._q2_box = _turn_interval(float(ik.lower[1]), float(ik.upper[1]))  # [rad]
        self._q3_box = _turn_interval(float(ik.lower[2]), float(ik.upper[2]))  # [rad]
        self._q1_free = bool(ik.unlimited[0])

    def reachable(self, p: np.ndarray) -> bool:
        """Whether the wrist centre can be at position `p` [m] (3,) within the joint limits.

        The orientation is free (the spherical wrist decouples it). Raises `UnreachableError`
        with reason NON_FINITE when `p` is not three finite numbers, like `Arm.ik`.
        """
        try:
            self._ik.position_solutions(np.asarray(p, dtype=np.float64))
        except UnreachableError as exc:
            if exc.reason is UnreachableReason.NON_FINITE:
                raise
            return False
        return True

    def radial_range(self, z: float) -> tuple[float, float] | None:
        """[m] (min, max) radial distance hypot(x, y) of the wrist centre at height `z` [m].

        Exact (closed form, no sampling), see `radial_intervals`; None when no configuration
        within the limits reaches that height. For the seed's limits the reachable distances
        form one interval, so every distance between min and max is reachable; where they do
        not (wider limits, other link lengths) `radial_intervals` lists the pieces.
        """
        intervals = self.radial_intervals(z)
        if not intervals:
            return None
        return intervals[0][0], intervals[-1][1]

    def radial_intervals(self, z: float) -> list[tuple[float, float]]:
        """[m] the reachable radial distances at height `z` [m], as sorted disjoint intervals.

        At the planar height h the reachable radii r form closed intervals whose ends are
        images of the box's edges or of the singular lines q3 = k pi (elsewhere the planar map
        is a local diffeomorphism, so an end cannot be there). Those ends come in closed form;
        between two consecutive ones membership is all or nothing, decided by solving the
        planar arm at the midpoint. Each r-interval maps to rho = |a1 + r| (in front of the
        base axis, or behind it with q1 turned by pi). Needs joint 1 to turn freely (otherwise
        the reachable set is not symmetric about the base axis).
        """
        z = float(z)
        if not math.isfinite(z):
            raise UnreachableError(UnreachableReason.NON_FINITE, "height", f"got {z}")
        if not self._q1_free:
            raise DescriptionError(
                f"{self.description.source}: radial_range needs joint 1 without limits"
            )
        ik = self._ik
        h = ik.s1 * (z - ik.d1)  # [m] height of the wrist centre in the planar arm's plane
        ends = sorted(set(self._planar_radii(h)))  # [m] candidate ends of the r-intervals
        r_intervals: list[tuple[float, float]] = []
        for r in ends:
            if r_intervals and (
                r - r_intervals[-1][1] < 1e-12 or self._reaches(0.5 * (r_intervals[-1][1] + r), h)
            ):
                r_intervals[-1] = (r_intervals[-1][0], r)
            else:
                r_intervals.append((r, r))
        rho: list[tuple[float, float]] = []
        for low, high in r_intervals:
            near, far = ik.a1 + low, ik.a1 + high  # [m] signed a1 + r
            if near <= 0.0 <= far:  # crosses the base axis
                rho.append((0.0, max(-near, far)))
            else:
                rho.append((near, far) if near > 0.0 else (-far, -near))
        rho.sort()
        merged: list[tuple[float, float]] = []
        for low, high in rho:
            if merged and low <= merged[-1][1] + 1e-12:
                merged[-1] = (merged[-1][0], max(merged[-1][1], high))
            else:
                merged.append((low, high))
        return merged

    def _reaches(self, r: float, h: float) -> bool:
        """Whether some (q2, q3) in the limit box puts the planar arm at (r, h) [m]."""
        a2, a3 = self._ik.a2, self._ik.a3
        (lo2, hi2), (lo3, hi3) = self._q2_box, self._q3_box
        cos_q3 = (r * r + h * h - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
        if abs(cos_q3) > 1.0:
            return False
        for q3 in {math.acos(cos_q3), -math.acos(cos_q3)}:
            q2 = math.atan2(h, r) - math.atan2(a3 * math.sin(q3), a2 + a3 * math.cos(q3))
            if _angles_in(q2, lo2, hi2) and _angles_in(q3, lo3, hi3):
                return True
        return False

    def _planar_radii(self, h: float) -> list[float]:
        """[m] r at every point of the level set h(q2, q3) = h on the edges and singular lines."""
        a2, a3 = self._ik.a2, self._ik.a3
        (lo2, hi2), (lo3, hi3) = self._q2_box, self._q3_box
        points: list[tuple[float, float]] = []  # (q2, q3) [rad]
        # edges q2 = const: a3 sin(q2 + q3) = h - a2 sin q2
        for q2 in (lo2, hi2):
            for phi in _sine_roots((h - a2 * math.sin(q2)) / a3):
                points.extend((q2, q3) for q3 in _angles_in(phi - q2, lo3, hi3))
        # edges q3 = const and singular lines q3 = k pi inside the box:
        # h = (a2 + a3 cos q3) sin q2 + a3 sin q3 cos q2 = R sin(q2 + psi)
        singular = [
            k * math.pi for k in range(math.ceil(lo3 / math.pi), math.floor(hi3 / math.pi) + 1)
        ]
        for q3 in (lo3, hi3, *singular):
            A, B = a2 + a3 * math.cos(q3), a3 * math.sin(q3)
            R = math.hypot(A, B)
            if R < 1e-15:  # a2 = a3 folded flat: the whole edge is at h = 0 and r = 0
                if abs(h) < 1e-12:
                    points.append((lo2, q3))
                continue
            psi = math.atan2(B, A)
            for theta in _sine_roots(h / R):
                points.extend((q2, q3) for q2 in _angles_in(theta - psi, lo2, hi2))
        return [a2 * math.cos(q2) + a3 * math.cos(q2 + q3) for q2, q3 in points]
