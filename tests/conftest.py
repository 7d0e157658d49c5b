"""Shared fixtures: the shipped arm, a sampler of configurations, an independent DH chain."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from pickplace.model.arm import Arm
from pickplace.model.description import RobotDescription
from pickplace.model.loader import load_description


@pytest.fixture(scope="session")
def description() -> RobotDescription:
    """The shipped seed arm's description (immutable, safe to share)."""
    return load_description()


@pytest.fixture(scope="session")
def arm(description: RobotDescription) -> Arm:
    """One shared arm without payload. Tests that change the payload build their own."""
    return Arm(description)


@pytest.fixture(scope="session")
def sample_q(description: RobotDescription) -> Callable[[np.random.Generator, int], np.ndarray]:
    """sample_q(rng, n) -> (n, 6) configurations [rad] within the limits.

    Limited joints are uniform in [lower, upper]; unlimited ones uniform in [-pi, pi).
    """
    lower = np.where(description.limited, description.lower, -np.pi)
    upper = np.where(description.limited, description.upper, np.pi)

    def sample(rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.uniform(lower, upper, size=(n, len(lower)))

    return sample


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)


def _rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]], dtype=float)


def _trans(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


@pytest.fixture(scope="session")
def dh_frames(description: RobotDescription) -> Callable[[np.ndarray], list[np.ndarray]]:
    """dh_frames(q) -> [T_00, T_01, ..., T_06]: (4, 4) base-frame poses of DH frames 0..6.

    Written here independently of the product code: the standard DH product
    A_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i), reading only d, a, alpha from the description.
    """
    dh = [(j.d, j.a, j.alpha) for j in description.joints]

    def frames(q: np.ndarray) -> list[np.ndarray]:
        out = [np.eye(4)]
        for q_i, (d, a, alpha) in zip(q, dh, strict=True):
            A = _rot_z(q_i) @ _trans(0.0, 0.0, d) @ _trans(a, 0.0, 0.0) @ _rot_x(alpha)
            out.append(out[-1] @ A)
        return out

    return frames
