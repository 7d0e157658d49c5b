"""The robot's last line of defence: every joint command is checked in the robot process.

Whatever reaches the controller, from the motion server or anyone else, must be finite, inside
the joint limits, and keep every joint origin and the end effector above the table at the
target and along the reference that would take the arm there (ros2_control's rule: the
hardware side enforces its own limits whatever it is sent). A HOLD is always safe.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from pickplace.comm.messages import JointCommand, ReferenceMode
from pickplace.model.angles import nearest_equivalent
from pickplace.model.arm import Arm
from pickplace.model.description import RobotDescription
from pickplace.model.ik import LIMIT_TOLERANCE
from pickplace.model.reference_kind import ReferenceKind

TABLE_MARGIN = 1e-6  # [m] a point this far below z = 0 counts as below the table
PATH_SAMPLES = 20  # configurations checked along a smooth reference (straight in joint space)


@dataclass(frozen=True)
class Verdict:
    """Whether a command may reach the controller; `reason` says why not."""

    allowed: bool
    reason: str = ""


ALLOWED = Verdict(True)


class CommandGuard:
    """Checks joint commands against one description; owns its Pinocchio model, behind a lock
    (commands arrive on the bus's threads)."""

    def __init__(self, description: RobotDescription) -> None:
        self.description = description
        self.arm = Arm(description)
        self._lock = threading.Lock()
        self._lower = description.lower
        self._upper = description.upper
        self._unlimited = ~description.limited

    def heights(self, q: np.ndarray) -> np.ndarray:
        """[m] (7,) z of joint origins 1-6 and of the end effector at `q`."""
        ee = self.arm.ee_position(q)  # also updates the joint placements
        origins = [self.arm.data.oMi[j].translation[2] for j in range(1, self.arm.model.njoints)]
        return np.array([*origins, ee[2]])

    def _pose_problem(self, q: np.ndarray) -> str:
        heights = self.heights(q)
        low = np.flatnonzero(heights < -TABLE_MARGIN)
        if low.size == 0:
            return ""
        # name the end effector when it is among them (the wrist joints sit on it)
        i = int(low[-1])
        what = "the end effector" if i == len(heights) - 1 else f"the origin of joint {i + 1}"
        return f"{what} would be {-heights[i] * 100:.1f} cm below the table"

    def check(self, command: JointCommand, q_now: np.ndarray) -> Verdict:
        """Verdict on `command` for an arm now at `q_now` [rad] (6,)."""
        with self._lock:
            return self._check(command, q_now)

    def _check(self, command: JointCommand, q_now: np.ndarray) -> Verdict:
        if command.mode is ReferenceMode.HOLD:
            return ALLOWED
        q = np.asarray(command.q, dtype=float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            return Verdict(False, "target is not 6 finite angles")
        outside = np.flatnonzero(
            (q < self._lower - LIMIT_TOLERANCE) | (q > self._upper + LIMIT_TOLERANCE)
        )
        if outside.size:
            j = int(outside[0])
            return Verdict(
                False,
                f"joint {j + 1} target {q[j]:+.4f} rad is outside its limits "
                f"[{self._lower[j]:+.4f}, {self._upper[j]:+.4f}]",
            )
        problem = self._pose_problem(q)
        if problem:
            return Verdict(False, f"at the target {problem}")
        if command.reference is ReferenceKind.SMOOTH:
            # the smooth reference moves all joints together: a straight line in joint space
            goal = nearest_equivalent(q, np.asarray(q_now, float), self._unlimited)
            for s in np.linspace(0.0, 1.0, PATH_SAMPLES)[1:-1]:
                problem = self._pose_problem((1.0 - s) * np.asarray(q_now) + s * goal)
                if problem:
                    return Verdict(False, f"along the reference ({s:.0%} of the way) {problem}")
        return ALLOWED
