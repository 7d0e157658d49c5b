"""Angle arithmetic for revolute joints that turn without limits."""

from __future__ import annotations

import numpy as np


def wrap_to_pi(angle: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) mapped into [-pi, pi) [rad]."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def nearest_equivalent(q: np.ndarray, q_ref: np.ndarray, unlimited: np.ndarray) -> np.ndarray:
    """`q` with each unlimited joint shifted by a multiple of 2 pi to lie nearest `q_ref`.

    Shapes (6,); `unlimited` is a (6,) bool mask. Moving from `q_ref` to the result turns each
    unlimited joint the shorter way round.
    """
    shifted = q_ref + wrap_to_pi(q - q_ref)
    return np.where(unlimited, shifted, q)
