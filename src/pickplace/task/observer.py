"""What a run tells those who watch it (the MCAP recorder, the live view): one small protocol.

The demo calls every observer from its planner side only, with what the client received, so
the same observers work for a robot in process and for one behind Zenoh.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Protocol

from pickplace.comm.messages import JointState
from pickplace.model.brick import Brick


class RunObserver(Protocol):
    """Hooks called while a demo runs; each must return quickly (it runs on the tick path)."""

    def start(self, t: float, bricks: Sequence[Brick], goals: Sequence[Brick]) -> None:
        """At simulated `t` [s], the bricks where the task starts and the goal of each (same
        names, same order)."""

    def joint_state(self, state: JointState) -> None:
        """Every joint state the client receives (from the bus's thread)."""

    def task_state(self, t: float, state: str, brick: str, statuses: Mapping[str, str]) -> None:
        """A transition to `state` at simulated `t` [s], the brick being handled ("" for
        none) and each brick's status (BrickStatus values) after it."""

    def finish(self, t: float, bricks: Sequence[Brick]) -> None:
        """The task ended at simulated `t` [s]; the bricks where the robot says they are."""
