"""Small recordings written in process, for the tests of recording names, faults and damage."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pickplace.comm.messages import JointState
from pickplace.model.loader import load_arm
from pickplace.recording.mcap_recording import McapRecording

TICK = 0.02  # [s] the recording's tick


def record_joint_states(path: Path, ticks: int) -> McapRecording:
    """A recording of `ticks` joint states (seeded), left open."""
    arm = load_arm()
    rng = np.random.default_rng(3)
    rest = np.array(arm.description.rest_q)
    recording = McapRecording(path, arm.description)
    for k in range(ticks):
        q = tuple(rest + rng.normal(scale=0.05, size=6))
        zeros = (0.0,) * 6
        recording.write_joint_state(
            JointState(t=(k + 1) * TICK, q=q, qd=zeros, q_ref=q, tau=zeros, saturated=(False,) * 6)
        )
    return recording
