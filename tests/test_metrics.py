"""Step metrics on synthetic logs whose rise time, overshoot and settling time are known
analytically (first- and second-order step responses)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pickplace.sim.log import SimulationLog
from pickplace.sim.metrics import SETTLING_BAND, step_metrics

DT = 0.01  # [s] sample period of the synthetic logs
NAMES = ("a", "b", "c", "d", "e", "f")

TAU_1 = 0.5  # [s] first-order time constant (joint a)
TAU_3 = 0.8  # [s] first-order time constant, negative step (joint c)
ZETA, WN = 0.5, 4.0  # second-order damping ratio and natural frequency [rad/s] (joint b)
WD = WN * math.sqrt(1 - ZETA**2)  # [rad/s] damped frequency
START = np.array([0.1, -0.3, 0.7, 0.25, 0.0, 1.0])  # [rad]
DELTA = np.array([1.2, 0.5, -0.9, 0.0, 0.4, 0.6])  # [rad] step sizes; joint d does not move


def _second_order(t: np.ndarray) -> np.ndarray:
    """Unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2)."""
    phase = math.acos(ZETA)
    return 1.0 - np.exp(-ZETA * WN * t) / math.sqrt(1 - ZETA**2) * np.sin(WD * t + phase)


def _progress(t: np.ndarray) -> np.ndarray:
    """(N, 6) fraction of each joint's step done at times t [s]."""
    return np.stack(
        [
            1.0 - np.exp(-t / TAU_1),  # a: first order
            _second_order(t),  # b: underdamped second order
            1.0 - np.exp(-t / TAU_3),  # c: first order, negative step
            np.zeros_like(t),  # d: no step
            1.0 - np.cos(2.0 * t),  # e: undamped: 100 % overshoot, never settles
            0.5 * (1.0 - np.exp(-t)),  # f: stalls halfway: never rises to 90 %
        ],
        axis=1,
    )


def _log(t_block2: np.ndarray | None = None) -> SimulationLog:
    """One step (target 0) over 10 s; optionally a second, first-order one (target 1)."""
    t = np.arange(0, 1001) * DT
    q = START + _progress(t) * DELTA
    q_ref = np.broadcast_to(START + DELTA, q.shape).copy()
    index = np.zeros(len(t), dtype=np.int64)
    targets = [START + DELTA]
    reached = [1.5]
    if t_block2 is not None:  # every joint first-order from where block 1 left it
        goal2 = q[-1] - 0.5
        t2 = t[-1] + DT + t_block2
        q2 = q[-1] + (1.0 - np.exp(-t_block2[:, None] / TAU_1)) * (goal2 - q[-1])
        t, q = np.concatenate([t, t2]), np.vstack([q, q2])
        q_ref = np.vstack([q_ref, np.broadcast_to(goal2, q2.shape)])
        index = np.concatenate([index, np.ones(len(t2), dtype=np.int64)])
        targets.append(goal2)
        reached.append(math.nan)
    n = len(t)
    tau = np.sin(np.outer(t, np.arange(1, 7)))  # |tau| <= 1 ...
    tau[37] = [-3.0, 2.0, 4.5, -7.0, 0.5, -1.5]  # ... with known peaks (or 1 where below)
    return SimulationLog(
        t=t,
        q=q,
        qd=np.gradient(q, DT, axis=0),
        q_ref=q_ref,
        tau=tau,
        saturated=np.zeros((n, 6), dtype=bool),
        ee=np.zeros((n, 3)),
        target_index=index,
        targets=np.array(targets),
        reached_t=np.array(reached),
    )


def _settling_exact(progress, t_max: float = 4.0) -> float:
    """Last time before t_max the curve is outside the 2 % band, on a 1 us grid."""
    t = np.arange(0.0, t_max, 1e-6)
    outside = np.flatnonzero(np.abs(progress(t) - 1.0) > SETTLING_BAND)
    return float(t[outside[-1]])


def _crossing(progress, level: float, hi: float) -> float:
    """First time a rising curve reaches `level` on [0, hi], by bisection to 1e-12 s."""
    lo = 0.0
    while hi - lo > 1e-12:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if progress(np.array([mid]))[0] < level else (lo, mid)
    return hi


def test_first_order_responses() -> None:
    m = step_metrics(_log(), NAMES)
    for j, tau in ((0, TAU_1), (2, TAU_3)):
        joint = m.joints[j]
        assert joint.joint == NAMES[j]
        assert joint.start == START[j]
        assert joint.target == START[j] + DELTA[j]
        # 10 % at tau ln(10/9), 90 % at tau ln 10: rise tau ln 9. Both crossings are rounded
        # up to the next sample, so the difference is within one sample.
        assert abs(joint.rise_time - tau * math.log(9.0)) < DT
        assert joint.overshoot == 0.0  # monotone: never passes the target
        # enters the 2 % band for good at tau ln 50; the first sample inside is within DT
        assert 0.0 <= joint.settling_time - tau * math.log(50.0) < DT


def test_underdamped_second_order_response() -> None:
    joint = step_metrics(_log(), NAMES).joints[1]
    # overshoot exp(-zeta pi / sqrt(1 - zeta^2)) = 16.3 %; the sampled peak is at most
    # max|y''| dt^2 / 2 <= wn^2 / sqrt(1 - zeta^2) dt^2 / 2 = 9.2e-4 (0.092 %) below it
    exact = 100.0 * math.exp(-ZETA * math.pi / math.sqrt(1 - ZETA**2))
    bound = 100.0 * WN**2 / math.sqrt(1 - ZETA**2) * DT**2 / 2.0
    assert exact - bound <= joint.overshoot <= exact
    # rise: crossings of 10 % and 90 % before the first peak (at pi / wd), by bisection
    peak = math.pi / WD
    rise = _crossing(_second_order, 0.9, peak) - _crossing(_second_order, 0.1, peak)
    assert abs(joint.rise_time - rise) < DT
    assert 0.0 <= joint.settling_time - _settling_exact(_second_order) < DT + 1e-6


def test_degenerate_responses() -> None:
    m = step_metrics(_log(), NAMES)
    still, ringing, stalled = m.joints[3], m.joints[4], m.joints[5]
    # no step: no response metrics, but the torque peak is still reported
    assert math.isnan(still.rise_time) and math.isnan(still.overshoot)
    assert math.isnan(still.settling_time)
    # undamped 1 - cos: peaks at 2 (100 % overshoot, sampled within 1 - cos(dt)) and never
    # stays in the band
    assert ringing.overshoot == pytest.approx(100.0, abs=100 * (1 - math.cos(2 * DT)))
    assert math.isnan(ringing.settling_time)
    rise = (math.acos(0.1) - math.acos(0.9)) / 2.0  # 1 - cos 2t from 0.1 to 0.9
    assert abs(ringing.rise_time - rise) < DT
    # stalls at 50 %: never rises to 90 %, never settles
    assert math.isnan(stalled.rise_time) and math.isnan(stalled.settling_time)
    assert stalled.overshoot == 0.0


def test_peak_torque_and_reached_time() -> None:
    m = step_metrics(_log(), NAMES)
    peaks = [j.peak_torque for j in m.joints]
    # |sin| <= 1 elsewhere; at tick 37 the planted values, 0.5 being below that bound
    np.testing.assert_allclose(peaks[:4], [3.0, 2.0, 4.5, 7.0])
    assert peaks[5] == 1.5
    assert 0.99 < peaks[4] <= 1.0  # the sine of joint e reaches ~1 over 10 s
    assert m.reached_time == 1.5


def test_second_target_is_measured_from_its_own_start() -> None:
    log = _log(np.arange(0, 501) * DT)
    m = step_metrics(log, NAMES, target=1)
    for joint in m.joints:
        assert abs(joint.rise_time - TAU_1 * math.log(9.0)) < DT
        assert joint.overshoot == 0.0
    assert math.isnan(m.reached_time)


def test_to_json_writes_nan_as_null() -> None:
    document = step_metrics(_log(), NAMES).to_json()
    text = json.dumps(document, allow_nan=False)  # strict JSON: raises on NaN
    back = json.loads(text)
    assert back["reached_time_s"] == 1.5
    assert [j["joint"] for j in back["joints"]] == list(NAMES)
    assert back["joints"][3]["rise_time"] is None
    assert set(back["joints"][0]) == {
        "joint",
        "start",
        "target",
        "rise_time",
        "overshoot",
        "settling_time",
        "peak_torque",
    }
