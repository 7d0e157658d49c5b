"""The outcome of one task run: a frozen `Report`, and its JSON form (report.json).

`Report.to_json()` is the document described by the published schema
(`pickplace/run/data/report.schema.json`); the fields marked `in_json=False` are kept in
memory only, for figures and for library users (the joint log, the final bricks, ...).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pickplace.errors import ExitCode
from pickplace.model.arm import Arm
from pickplace.model.brick import Brick
from pickplace.model.description import RobotDescription
from pickplace.model.reference_kind import ReferenceKind
from pickplace.recording.outcome import RecordingOutcome
from pickplace.run.state_recorder import Recorder
from pickplace.sim.log import SimulationLog
from pickplace.task.clearance import Violation, clearance_violations, joint_limit_violations
from pickplace.task.pattern import Pattern
from pickplace.task.runner import BrickStatus, TaskRunner, Transition
from pickplace.version import __version__

REPORT_SCHEMA_VERSION = 2  # 2: `recording`


MEMORY_ONLY = {"in_json": False}  # field metadata: kept in the Report, not in report.json


@dataclass(frozen=True)
class BrickResult:
    """How one brick ended."""

    name: str
    status: BrickStatus  # PLACED, FAILED or SKIPPED (never PENDING in a finished report)
    placement_error_m: float | None  # [m] brick centre to its goal; None unless placed
    attempts: int  # 1 when selected, plus one per retry of its PICK or PLACE
    reason: str  # why it failed or was skipped; "" when placed

    def to_json(self) -> dict[str, Any]:
        """This brick's entry in report.json."""
        return {
            "name": self.name,
            "status": self.status.value,
            "placement_error_m": self.placement_error_m,
            "attempts": self.attempts,
            "reason": self.reason,
        }


@dataclass(frozen=True)
class Report:
    """One task run; see the module docstring."""

    schema_version: int
    pickplace_version: str
    pattern: str
    reference: ReferenceKind
    task_time_s: float  # [s] simulated, first SELECT to the end of REST
    wall_time_s: float  # [s] wall, set-up included
    bricks: tuple[BrickResult, ...]
    peak_torque_nm: tuple[float, ...]  # [N m] (6,) max |tau| per joint
    saturated_ticks: int
    joint_limit_violations: int  # samples with any joint outside its limits
    clearance_violations: int  # samples with the ee below the table or inside a brick
    canceled: bool
    rest_error: str  # why the final REST failed; "" when it succeeded
    transitions: tuple[Transition, ...]
    # what the planner went through, as it printed it: the robot lost and back, the lease
    # lost and taken again (empty for an undisturbed run)
    interruptions: tuple[str, ...]
    reach_threshold_m: float = field(
        metadata=MEMORY_ONLY, repr=False, compare=False
    )  # [m] a brick counts as placed within this
    log: SimulationLog = field(
        metadata=MEMORY_ONLY, repr=False, compare=False
    )  # the joint states the planner received
    final_bricks: tuple[Brick, ...] = field(
        metadata=MEMORY_ONLY, repr=False, compare=False
    )  # where the robot says they ended
    goal_bricks: tuple[Brick, ...] = field(
        metadata=MEMORY_ONLY, repr=False, compare=False
    )  # where the pattern wanted them
    violations: tuple[Violation, ...] = field(
        metadata=MEMORY_ONLY, repr=False, compare=False
    )  # the clearance violations
    description: RobotDescription = field(
        metadata=MEMORY_ONLY, repr=False, compare=False
    )  # the robot the task ran on
    # the --record file: which file holds it, finished or partial, what failed; None
    # without --record
    recording: RecordingOutcome | None = None

    @property
    def all_placed(self) -> bool:
        """Every brick placed within the reach threshold."""
        return all(
            b.status is BrickStatus.PLACED
            and b.placement_error_m is not None
            and b.placement_error_m < self.reach_threshold_m
            for b in self.bricks
        )

    @property
    def exit_code(self) -> ExitCode:
        """OK when every brick was placed within the reach threshold and the recording (if
        any) did not fail, else FAILED."""
        recorded = self.recording is None or not self.recording.failed
        return ExitCode.OK if self.all_placed and recorded else ExitCode.FAILED

    def to_json(self) -> dict[str, Any]:
        """The report.json document (plain JSON values; finite numbers only)."""
        document: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            if f.metadata.get("in_json", True):
                document[f.name] = getattr(self, f.name)
        document["reference"] = self.reference.value
        document["bricks"] = [b.to_json() for b in self.bricks]
        document["peak_torque_nm"] = list(self.peak_torque_nm)
        document["interruptions"] = list(self.interruptions)
        document["recording"] = None if self.recording is None else self.recording.to_json()
        document["transitions"] = [
            {"t": tr.t, "from": tr.source.value, "to": tr.target.value} for tr in self.transitions
        ]
        return document

    def summary(self) -> str:
        """A few human lines about the run."""
        lines = [
            f"task {self.pattern!r}: {self.task_time_s:.2f} s simulated, "
            f"{self.wall_time_s:.2f} s wall"
        ]
        for b in self.bricks:
            error = b.placement_error_m
            shown = f"{error * 1000:.1f} mm" if error is not None and math.isfinite(error) else "-"
            lines.append(
                f"  {b.name:<14} {b.status.value:<8} error {shown:>8}  attempts "
                f"{b.attempts}  {b.reason}"
            )
        lines.append(
            f"  saturated ticks {self.saturated_ticks}, joint-limit violations "
            f"{self.joint_limit_violations}, clearance violations {self.clearance_violations}"
        )
        return "\n".join(lines)


def build_report(
    pattern: Pattern,
    description: RobotDescription,
    reference: ReferenceKind,
    runner: TaskRunner,
    recorder: Recorder,
    final: tuple[Brick, ...] | None,  # where the robot says they ended; None: no world
    task_time: float,
    wall: float,
    interruptions: tuple[str, ...] = (),
) -> Report:
    """The report of a finished task from its runner and recording; `final` is where the
    bricks ended (the bus path and the direct port both build it here)."""
    arm = Arm(description)
    log = recorder.log(arm)
    # without any world from the robot, placed bricks have no measured error
    final_bricks = {b.name: b for b in final} if final is not None else {}
    bricks = []
    for task in pattern.bricks:
        record = runner.records[task.name]
        error = None
        if record.status is BrickStatus.PLACED and task.name in final_bricks:
            where = np.array(final_bricks[task.name].position)
            error = float(np.linalg.norm(where - np.array(task.goal[:3])))
        bricks.append(BrickResult(task.name, record.status, error, record.attempts, record.reason))
    violations = clearance_violations(
        log, recorder.held(), pattern.start_bricks(), runner.handling, arm
    )
    peak = np.abs(log.tau).max(axis=0) if len(log.t) else np.zeros(6)
    return Report(
        schema_version=REPORT_SCHEMA_VERSION,
        pickplace_version=__version__,
        pattern=pattern.name,
        reference=reference,
        task_time_s=float(task_time),
        wall_time_s=float(wall),
        bricks=tuple(bricks),
        peak_torque_nm=tuple(float(v) for v in peak),
        saturated_ticks=int(np.count_nonzero(log.saturated.any(axis=1))),
        joint_limit_violations=joint_limit_violations(log, description),
        clearance_violations=len(violations),
        canceled=runner.canceled,
        rest_error=runner.rest_failed,
        transitions=tuple(runner.transitions),
        interruptions=interruptions,
        reach_threshold_m=description.reach_threshold,
        log=log,
        final_bricks=tuple(final) if final is not None else (),
        goal_bricks=tuple(task.brick_at(task.goal, pattern.brick_size) for task in pattern.bricks),
        violations=tuple(violations),
        description=description,
    )
