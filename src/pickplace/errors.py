"""The project's exceptions: one root, a few specific kinds the CLI turns into one line."""

from __future__ import annotations

import enum


class PickPlaceError(Exception):
    """Root of every error this package raises on purpose (bad input, unreachable goal, ...)."""


class DescriptionError(PickPlaceError):
    """A robot description file is missing, malformed or physically impossible."""


class ConfigError(PickPlaceError):
    """A command-line value, pattern or other user input is invalid."""


class SimulationDivergedError(PickPlaceError):
    """The simulated state became non-finite or a joint spun beyond a physical bound.

    Not bad input: a run that was valid to start (e.g. a plant much lighter than the
    controller's model) went unstable. `t` [s] is the simulated time of the first bad state,
    `joint` the 1-based joint that showed it first.
    """

    def __init__(self, t: float, joint: int, detail: str) -> None:
        super().__init__(f"simulation diverged at t = {t:.2f} s (joint {joint}): {detail}")
        self.t = t
        self.joint = joint
        self.detail = detail


class OutputError(PickPlaceError):
    """An output file (report, figure, table) could not be written once the run had started:
    a fault of the machine (a full disk, a folder removed), not bad input (exit code 1). A bad
    output folder is refused before the run as `ConfigError`."""


class RobotInUseError(PickPlaceError):
    """Another planner holds the robot's lease; the message names it (exit code 1)."""


class UnreachableReason(enum.Enum):
    """Why the inverse kinematics found no solution within the joint limits."""

    NON_FINITE = "non-finite input"
    NOT_A_ROTATION = "not a rotation matrix"
    TOO_FAR = "beyond radial reach"
    TOO_CLOSE = "too close to the base axis"
    TOO_HIGH = "too high"
    TOO_LOW = "too low"
    JOINT_LIMITS = "needs a joint outside its limits"

    @property
    def predicate(self) -> str:
        """The reason said of the target: "position (2, 0, 0.2) m" + " is beyond radial reach"."""
        return _PREDICATES[self]


_PREDICATES = {
    UnreachableReason.NON_FINITE: "is not finite",
    UnreachableReason.NOT_A_ROTATION: "is not a rigid pose",
    UnreachableReason.TOO_FAR: "is beyond radial reach",
    UnreachableReason.TOO_CLOSE: "is too close to the base axis",
    UnreachableReason.TOO_HIGH: "is too high",
    UnreachableReason.TOO_LOW: "is too low",
    UnreachableReason.JOINT_LIMITS: "needs a joint outside its limits",
}


class UnreachableError(PickPlaceError):
    """No joint configuration within the limits reaches the target; `reason` says why.

    One line in the project's `what: value and bound` form: `subject` names the target
    ("position (2, 0, 0.2) m"), `detail` the quantity that is out and the bound it passes
    ("shoulder distance 2.152 m exceeds the reach radius a2 + a3 = 0.8 m").
    """

    def __init__(self, reason: UnreachableReason, subject: str, detail: str) -> None:
        super().__init__(f"{subject} {reason.predicate}: {detail}")
        self.reason = reason
        self.subject = subject
        self.detail = detail


class ExitCode(enum.IntEnum):
    """The exit codes of every `pickplace` command."""

    OK = 0  # done; for a task: every brick placed within the reach threshold
    FAILED = 1  # ran, but the outcome was not what was asked (a brick not placed, a goal lost)
    BAD_INPUT = 2  # a mistake in the command line or an input file; nothing was run
    INTERRUPTED = 130  # Ctrl-C (128 + SIGINT), as shells report it
