"""Closed-form inverse kinematics of the crane-like arm with its wrist centre at the ee.

With d4 = d5 = d6 = a4 = a5 = a6 = 0 the end-effector origin is the wrist centre: its position
fixes q1..q3 (a base turn and a planar two-link arm), its orientation then fixes q4..q6 (a ZYZ
wrist). Geometry derived from the DH table, for alpha1 = +-pi/2, alpha2 = alpha3 = 0,
d2 = d3 = 0 and alpha5 = -alpha4 = +-pi/2 (the seed's structure, checked at construction):

    p = ((a1 + r) cos q1, (a1 + r) sin q1, d1 + s1 h),  s1 = sin(alpha1)
    r = a2 cos q2 + a3 cos(q2 + q3),  h = a2 sin q2 + a3 sin(q2 + q3)
    R = R03(q1, q2, q3) Rz(q4) Ry(s4 q5) Rz(q6) Rx(alpha6),  s4 = -sin(alpha4)
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pickplace.errors import DescriptionError, UnreachableError, UnreachableReason
from pickplace.model.angles import nearest_equivalent
from pickplace.model.description import RobotDescription

LIMIT_TOLERANCE = 1e-9  # [rad] a solution this far past a limit is clamped onto it
ROTATION_TOLERANCE = 1e-6  # largest |R^T R - I| entry still accepted as a rotation
SINGULAR = 1e-9  # below this, sin(q5) or the radial distance counts as exactly zero


def _rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _digits(value: float, *bounds: float) -> int:
    """Significant digits that tell `value` from each of `bounds` apart: 4, or more where
    rounded alike a value just past its bound would read as on it."""
    for digits in range(4, 17):
        if all(f"{value:.{digits}g}" != f"{bound:.{digits}g}" for bound in bounds):
            return digits
    return 17  # distinct floats always differ in 17 digits


def _position(p: np.ndarray) -> str:
    """The target position as an error line names it."""
    return f"position ({p[0]:.4g}, {p[1]:.4g}, {p[2]:.4g}) m"


def validate_pose(T: np.ndarray) -> np.ndarray:
    """`T` as a (4, 4) float array, or `UnreachableError` if it is not a finite rigid pose.

    The checks run on plain floats: on a 3x3 matrix numpy's per-call cost dominates, and
    this check sits on every goal's path.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise UnreachableError(
            UnreachableReason.NOT_A_ROTATION, "pose", f"shape {T.shape} is not (4, 4)"
        )
    rows = T.tolist()
    if not all(math.isfinite(v) for row in rows for v in row):
        raise UnreachableError(UnreachableReason.NON_FINITE, "pose", "it holds NaN or inf")
    cols = [[rows[i][j] for i in range(3)] for j in range(3)]  # columns of R
    orthogonality = max(
        abs(sum(a * b for a, b in zip(cols[i], cols[j], strict=True)) - (i == j))
        for i in range(3)
        for j in range(i, 3)
    )
    (a, b, c), (d, e, f), (g, h, k) = (row[:3] for row in rows[:3])
    determinant = a * (e * k - f * h) - b * (d * k - f * g) + c * (d * h - e * g)
    if orthogonality > ROTATION_TOLERANCE or determinant < 0:
        raise UnreachableError(
            UnreachableReason.NOT_A_ROTATION,
            "pose",
            f"R^T R differs from I by {orthogonality:.2g} (at most {ROTATION_TOLERANCE:g}), "
            f"det R = {determinant:.3g} (must be positive)",
        )
    if max(abs(v - w) for v, w in zip(rows[3], (0.0, 0.0, 0.0, 1.0), strict=True)) > (
        ROTATION_TOLERANCE
    ):
        raise UnreachableError(
            UnreachableReason.NOT_A_ROTATION, "pose", "its last row is not [0, 0, 0, 1]"
        )
    return T


def tool_down_pose(position: np.ndarray, yaw: float) -> np.ndarray:
    """(4, 4) pose at `position` [m] with the tool z axis pointing down, turned by `yaw`."""
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])  # Rz(yaw) Rx(pi)
    T[:3, 3] = position
    return T


def tool_yaw(T: np.ndarray) -> float:
    """[rad] the yaw of pose `T` about z, as `tool_down_pose` defines it (its x axis)."""
    return math.atan2(T[1, 0], T[0, 0])


class CraneIK:
    """Closed-form IK for one description; see the module docstring for the geometry."""

    def __init__(self, description: RobotDescription) -> None:
        j = description.joints
        problems = []
        if abs(abs(math.sin(j[0].alpha)) - 1.0) > 1e-12:
            problems.append("alpha1 = +-pi/2")
        if any(abs(x) > 1e-12 for x in (j[1].alpha, j[2].alpha, j[1].d, j[2].d)):
            problems.append("alpha2 = alpha3 = d2 = d3 = 0")
        if any(abs(x) > 1e-12 for k in (3, 4, 5) for x in (j[k].a, j[k].d)):
            problems.append("a4..a6 = d4..d6 = 0")
        if abs(abs(math.sin(j[3].alpha)) - 1.0) > 1e-12 or abs(j[3].alpha + j[4].alpha) > 1e-12:
            problems.append("alpha5 = -alpha4 = +-pi/2")
        if j[1].a <= 0 or j[2].a <= 0:
            problems.append("a2 > 0 and a3 > 0")
        if problems:
            raise DescriptionError(
                f"{description.source}: closed-form IK needs a crane-like arm with "
                + ", ".join(problems)
            )
        self.d1, self.a1, self.s1 = j[0].d, j[0].a, math.sin(j[0].alpha)
        self.a2, self.a3 = j[1].a, j[2].a
        self.s4 = -math.sin(j[3].alpha)
        self.rx_alpha1 = _rot_x(j[0].alpha)
        self.rx_alpha6_t = _rot_x(j[5].alpha).T
        self.lower = description.lower
        self.upper = description.upper
        self.unlimited = ~description.limited
        # the same as plain Python values, for the per-angle code
        self._lower = tuple(float(v) for v in self.lower)
        self._upper = tuple(float(v) for v in self.upper)
        self._unlimited = tuple(bool(v) for v in self.unlimited)
        self._names = tuple(joint.name for joint in j)

    # -- position: q1, q2, q3 --------------------------------------------------------------

    def _planar(self, r: float, h: float) -> list[tuple[float, float]]:
        """(q2, q3) pairs of the two-link arm reaching (r, h), before limits."""
        cos_q3 = (r * r + h * h - self.a2**2 - self.a3**2) / (2.0 * self.a2 * self.a3)
        if abs(cos_q3) > 1.0 + 1e-12:
            return []
        base = math.acos(max(-1.0, min(1.0, cos_q3)))
        pairs = []
        for q3 in {base, -base}:
            q2 = math.atan2(h, r) - math.atan2(
                self.a3 * math.sin(q3), self.a2 + self.a3 * math.cos(q3)
            )
            pairs.append((q2, q3))
        return pairs

    def _fit(self, index: int, angle: float) -> float | None:
        """`angle` as joint `index` takes it (wrapped, or within its limits), else None."""
        if self._unlimited[index]:
            return (angle + math.pi) % (2.0 * math.pi) - math.pi  # plain floats: this is hot
        lo, hi = self._lower[index], self._upper[index]
        if not lo - LIMIT_TOLERANCE <= angle <= hi + LIMIT_TOLERANCE:
            # the one equivalent angle (angle + 2 pi k) that can fit: the first above lo, or
            # the last below hi when only hi is finite (limits may lie several turns from 0)
            if math.isfinite(lo):
                angle += 2 * math.pi * math.ceil((lo - LIMIT_TOLERANCE - angle) / (2 * math.pi))
            else:
                angle += 2 * math.pi * math.floor((hi + LIMIT_TOLERANCE - angle) / (2 * math.pi))
            if not lo - LIMIT_TOLERANCE <= angle <= hi + LIMIT_TOLERANCE:
                return None
        return min(max(angle, lo), hi)

    def _fit_joints(self, first: int, angles: Sequence[float]) -> list[float] | None:
        """`angles` as joints `first`, `first` + 1, ... take them (see `_fit`), else None
        when any of them is outside its limits."""
        fitted: list[float] = []
        for i, angle in enumerate(angles, first):
            f = self._fit(i, angle)
            if f is None:
                return None
            fitted.append(f)
        return fitted

    def position_solutions(self, p: np.ndarray, q1_hint: float = 0.0) -> list[np.ndarray]:
        """(q1, q2, q3) arrays within the limits that put the wrist centre at `p` [m] (3,).

        Raises `UnreachableError` (with the reason) when there is none. On the base axis q1
        is free and takes `q1_hint`.
        """
        p = np.asarray(p, dtype=np.float64)
        if p.shape != (3,) or not all(math.isfinite(v) for v in p.tolist()):
            raise UnreachableError(UnreachableReason.NON_FINITE, "position", f"got {p}")
        x, y, z = p.tolist()
        rho = math.hypot(x, y)
        h = self.s1 * (z - self.d1)
        heading = math.atan2(y, x) if rho > SINGULAR else q1_hint
        # ee in front of joint 1 (a1 + r = rho) or reaching behind it (a1 + r = -rho)
        front = [(heading, q2, q3) for q2, q3 in self._planar(rho - self.a1, h)]
        behind = [(heading + math.pi, q2, q3) for q2, q3 in self._planar(-rho - self.a1, h)]
        solutions = []
        for q in front + behind:
            fitted = self._fit_joints(0, q)
            if fitted is not None:
                solutions.append(np.array(fitted))
        if solutions:
            return solutions
        # explain through the front branch, the way a user pictures the arm reaching
        if not front:
            raise self._out_of_reach(p, rho, h)
        raise self._limits_error(_position(p), 0, front)

    def _out_of_reach(self, p: np.ndarray, rho: float, h: float) -> UnreachableError:
        """Why no planar (q2, q3) reaches `p` at all, with the bound it passes."""
        reach, inner = self.a2 + self.a3, abs(self.a2 - self.a3)  # [m] about the shoulder
        where = _position(p)
        z = float(p[2])
        top, bottom = self.d1 + reach, self.d1 - reach  # [m] whichever way alpha1 turns
        if z > top:
            n = _digits(z, top)
            return UnreachableError(
                UnreachableReason.TOO_HIGH,
                where,
                f"z = {z:.{n}g} m is above the highest reach d1 + a2 + a3 = {top:.{n}g} m",
            )
        if z < bottom:
            n = _digits(z, bottom)
            return UnreachableError(
                UnreachableReason.TOO_LOW,
                where,
                f"z = {z:.{n}g} m is below the lowest reach d1 - a2 - a3 = {bottom:.{n}g} m",
            )
        distance = math.hypot(rho - self.a1, h)  # [m] shoulder to wrist centre
        if distance > reach:
            n = _digits(distance, reach)
            return UnreachableError(
                UnreachableReason.TOO_FAR,
                where,
                f"shoulder distance {distance:.{n}g} m exceeds the reach radius "
                f"a2 + a3 = {reach:.{n}g} m",
            )
        n = _digits(distance, inner)
        return UnreachableError(
            UnreachableReason.TOO_CLOSE,
            where,
            f"shoulder distance {distance:.{n}g} m is below the inner reach radius "
            f"|a2 - a3| = {inner:.{n}g} m",
        )

    def _outside(self, index: int, angle: float) -> str:
        """`name = angle rad outside [lower, upper]` for a joint `angle` [rad] that `_fit`
        refuses."""
        lo, hi = self._lower[index], self._upper[index]
        n = _digits(angle, lo, hi)
        return f"{self._names[index]} = {angle:.{n}g} rad outside [{lo:.{n}g}, {hi:.{n}g}]"

    def _limits_error(
        self, subject: str, first: int, raw: Sequence[tuple[float, ...]]
    ) -> UnreachableError:
        """Every solution `raw` (angles of joints `first`, `first` + 1, ...) is refused:
        name, for each, the joints outside their limits and those limits."""
        needs = []
        for q in raw:
            outside = [
                self._outside(first + i, angle)
                for i, angle in enumerate(q)
                if self._fit(first + i, angle) is None
            ]
            needs.append(" and ".join(outside))
        return UnreachableError(
            UnreachableReason.JOINT_LIMITS, subject, "; or ".join(dict.fromkeys(needs))
        )

    # -- orientation: q4, q5, q6 -----------------------------------------------------------

    def r03(self, q1: float, q2: float, q3: float) -> np.ndarray:
        """(3, 3) orientation of DH frame 3."""
        return _rot_z(q1) @ self.rx_alpha1 @ _rot_z(q2 + q3)

    def _wrist(self, W: np.ndarray, q4_hint: float) -> list[tuple[float, float, float]]:
        """(q4, q5, q6) with Rz(q4) Ry(s4 q5) Rz(q6) = W; two, or one when singular."""
        sin_beta = math.hypot(W[0, 2], W[1, 2])
        if sin_beta < SINGULAR:
            # q4 and q6 turn about the same axis: only their sum (or difference) is fixed
            if W[2, 2] > 0:
                beta, q4 = 0.0, q4_hint
                q6 = math.atan2(W[1, 0], W[0, 0]) - q4
            else:
                beta, q4 = math.pi, q4_hint
                q6 = q4 - math.atan2(-W[0, 1], W[1, 1])
            return [(q4, self.s4 * beta, q6)]
        solutions = []
        for sign in (1.0, -1.0):
            beta = math.atan2(sign * sin_beta, W[2, 2])
            q4 = math.atan2(sign * W[1, 2], sign * W[0, 2])
            q6 = math.atan2(sign * W[2, 1], -sign * W[2, 0])
            solutions.append((q4, self.s4 * beta, q6))
        return solutions

    # -- whole pose ------------------------------------------------------------------------

    def solve(self, T: np.ndarray, q_hint: np.ndarray | None = None) -> list[np.ndarray]:
        """All solutions within the limits for pose `T` (see `Arm.ik`)."""
        return self._solve(validate_pose(T), np.zeros(6) if q_hint is None else q_hint)

    def _solve(self, T: np.ndarray, hint: np.ndarray) -> list[np.ndarray]:
        """`solve` for a pose already validated."""
        try:
            arms = self.position_solutions(T[:3, 3], float(hint[0]))
        except UnreachableError as exc:
            if exc.reason in (UnreachableReason.NON_FINITE, UnreachableReason.NOT_A_ROTATION):
                raise
            return []
        solutions: list[np.ndarray] = []
        seen: list[list[float]] = []
        for q123 in arms:
            W = self.r03(*q123).T @ T[:3, :3] @ self.rx_alpha6_t
            for wrist in self._wrist(W, float(hint[3])):
                fitted = self._fit_joints(3, wrist)
                if fitted is None:
                    continue
                q = [*q123.tolist(), *fitted]
                if not any(
                    max(abs(a - b) for a, b in zip(q, s, strict=True)) <= 1e-12 for s in seen
                ):
                    seen.append(q)
                    solutions.append(np.array(q))
        return solutions

    def _wrist_error(self, T: np.ndarray, hint: np.ndarray) -> UnreachableError:
        """Why pose `T`, which `_solve` found no solution for, is out: its position (raised
        from `position_solutions`), or else the wrist joints that every way of reaching it
        needs outside their limits."""
        wrists = []
        for q123 in self.position_solutions(T[:3, 3], float(hint[0])):
            W = self.r03(*q123).T @ T[:3, :3] @ self.rx_alpha6_t
            wrists += self._wrist(W, float(hint[3]))
        p = T[:3, 3]
        return self._limits_error(f"pose at ({p[0]:.4g}, {p[1]:.4g}, {p[2]:.4g}) m", 3, wrists)

    def nearest(self, T: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
        """The solution nearest `q_ref` (see `Arm.ik_nearest`)."""
        q_ref = np.asarray(q_ref, dtype=np.float64)
        if q_ref.shape != (6,) or not np.all(np.isfinite(q_ref)):
            raise UnreachableError(
                UnreachableReason.NON_FINITE,
                "reference configuration",
                f"expected 6 finite angles, got {q_ref.tolist()}",
            )
        T = validate_pose(T)
        solutions = self._solve(T, q_ref)
        if not solutions:
            raise self._wrist_error(T, q_ref)
        shifted = [nearest_equivalent(q, q_ref, self.unlimited) for q in solutions]
        return min(shifted, key=lambda q: float(np.dot(q - q_ref, q - q_ref)))
