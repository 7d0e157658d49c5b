"""Recording the robot's joint-state stream into arrays (in process or over the network)."""

from __future__ import annotations

import threading

import numpy as np

from pickplace.comm.messages import JointState
from pickplace.model.arm import Arm
from pickplace.sim.log import SimulationLog


class Recorder:
    """Collects every JointState it is given; `log()` turns them into a SimulationLog."""

    def __init__(self) -> None:
        self._states: list[JointState] = []
        self._lock = threading.Lock()
        self.recording = False

    def add(self, state: JointState) -> None:
        """Keep `state` while recording (a MotionClient state listener)."""
        self.keep(state)

    def keep(self, state: JointState) -> bool:
        """Keep `state` while recording; True if it was kept."""
        if self.recording:
            with self._lock:
                self._states.append(state)
            return True
        return False

    @property
    def states(self) -> list[JointState]:
        """A copy of what was recorded, in arrival order."""
        with self._lock:
            return list(self._states)

    def log(self, arm: Arm) -> SimulationLog:
        """The recording as arrays; ee positions computed with `arm`'s kinematics."""
        states = self.states
        q = np.array([s.q for s in states], dtype=np.float64).reshape(-1, 6)
        return SimulationLog(
            t=np.array([s.t for s in states], dtype=np.float64),
            q=q,
            qd=np.array([s.qd for s in states], dtype=np.float64).reshape(-1, 6),
            q_ref=np.array([s.q_ref for s in states], dtype=np.float64).reshape(-1, 6),
            tau=np.array([s.tau for s in states], dtype=np.float64).reshape(-1, 6),
            saturated=np.array([s.saturated for s in states], dtype=bool).reshape(-1, 6),
            ee=np.array([arm.ee_position(row) for row in q]).reshape(-1, 3),
            target_index=np.full(len(states), -1, dtype=np.int64),
            targets=np.zeros((0, 6)),
            reached_t=np.zeros(0),
        )

    def held(self) -> list[str]:
        """The held brick's name at each recorded sample ("" for none)."""
        return [s.held for s in self.states]
