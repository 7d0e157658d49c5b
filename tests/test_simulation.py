"""References (step, smooth quintic, unwrapping) and `simulate`: the log, reach detection,
target switching, callback mode and argument checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pickplace.errors import ConfigError
from pickplace.model.arm import Arm
from pickplace.model.loader import load_description
from pickplace.sim.closed_loop import ClosedLoop, simulate
from pickplace.sim.reference import (
    ReferenceKind,
    SmoothReference,
    StepReference,
    make_reference,
)

DESC = load_description()  # immutable: safe to share between tests
DT = DESC.dt
VLIM = DESC.column("velocity_limit")
ALIM = DESC.column("acceleration_limit")
LOWER = np.where(DESC.limited, DESC.lower, -np.pi)
UPPER = np.where(DESC.limited, DESC.upper, np.pi)
REST = np.array(DESC.rest_q)


# -- references ------------------------------------------------------------------------------


def _random_smooth(rng: np.random.Generator) -> SmoothReference:
    start = rng.uniform(LOWER, UPPER)
    target = rng.uniform(LOWER, UPPER)
    t0 = float(rng.uniform(0.0, 10.0))
    ref = make_reference(ReferenceKind.SMOOTH, DESC, start, target, t0)
    assert isinstance(ref, SmoothReference)
    return ref


def _dense_times(ref: SmoothReference) -> np.ndarray:
    """4001 instants over the move, plus the analytic peaks of the quintic's velocity
    (u = 1/2, on the grid) and acceleration (u = 1/2 -+ sqrt(3)/6); the last instant sits
    1e-12 of the duration before the end, so that it samples the quintic itself."""
    u = np.concatenate(
        [np.linspace(0.0, 1.0, 4001), [0.5 - math.sqrt(3) / 6, 0.5 + math.sqrt(3) / 6]]
    )
    return ref.t0 + np.minimum(u, 1.0 - 1e-12) * ref.duration


def test_smooth_reference_starts_and_ends_at_rest() -> None:
    rng = np.random.default_rng(1)
    for _ in range(10):
        ref = _random_smooth(rng)
        begin, end = ref.sample(ref.t0), ref.sample(ref.t0 + ref.duration)
        np.testing.assert_array_equal(begin.q, ref.start)
        np.testing.assert_array_equal(begin.qd, np.zeros(6))
        np.testing.assert_array_equal(begin.qdd, np.zeros(6))
        np.testing.assert_array_equal(end.q, ref.target)
        np.testing.assert_array_equal(end.qd, np.zeros(6))
        np.testing.assert_array_equal(end.qdd, np.zeros(6))
        # before the start and after the end it rests too
        np.testing.assert_array_equal(ref.sample(ref.t0 - 1.0).q, ref.start)
        np.testing.assert_array_equal(ref.sample(ref.t0 + ref.duration + 1.0).q, ref.target)
        # and it is continuous into the end: 1e-9 of the duration before, within ~1e-18 rad
        # (the quintic is flat to third order there); 1e-12 rad tolerance
        almost = ref.sample(ref.t0 + ref.duration * (1.0 - 1e-9))
        np.testing.assert_allclose(almost.q, ref.target, rtol=0, atol=1e-12)
        np.testing.assert_allclose(almost.qd, 0.0, rtol=0, atol=1e-12)


def test_smooth_reference_joints_arrive_together() -> None:
    rng = np.random.default_rng(2)
    for _ in range(10):
        ref = _random_smooth(rng)
        times = _dense_times(ref)
        q = np.array([ref.sample(t).q for t in times])  # (T, 6)
        progress = (q - ref.start) / ref.delta  # every joint moves: deltas are nonzero
        # one common time scaling s(t) for all joints, up to rounding (1e-12)
        np.testing.assert_allclose(progress, progress[:, :1].repeat(6, axis=1), rtol=0, atol=1e-12)
        # nobody arrives early: up to 99 % of the duration every joint is still short of its
        # target by 1 - s(0.99) = 9.85e-6 of its step or more (1 - s(u) ~ 10 (1 - u)^3)
        early = times <= ref.t0 + 0.99 * ref.duration
        assert np.all(progress[early] < 1.0 - 9e-6)


def test_smooth_reference_respects_velocity_and_acceleration_limits() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        ref = _random_smooth(rng)
        samples = [ref.sample(t) for t in _dense_times(ref)]
        peak_v = np.abs([s.qd for s in samples]).max(axis=0)
        peak_a = np.abs([s.qdd for s in samples]).max(axis=0)
        # limits hold up to rounding (relative 1e-9)
        assert np.all(peak_v <= VLIM * (1 + 1e-9)), (peak_v, VLIM)
        assert np.all(peak_a <= ALIM * (1 + 1e-9)), (peak_a, ALIM)
        # the duration is the shortest possible: the slowest joint touches one of its limits
        # (sampled at the analytic peaks, so within rounding; 1e-6 relative)
        touching = max(np.max(peak_v / VLIM), np.max(peak_a / ALIM))
        assert touching >= 1.0 - 1e-6, f"no joint reaches a limit: {touching:.9f}"


def test_smooth_reference_tick_sample_feeds_the_mean_acceleration() -> None:
    ref = _random_smooth(np.random.default_rng(4))
    for t in np.linspace(ref.t0 - DT, ref.t0 + ref.duration, 37):
        tick = ref.sample_tick(t, DT)
        point, later = ref.sample(t), ref.sample(t + DT)
        np.testing.assert_array_equal(tick.q, point.q)
        np.testing.assert_array_equal(tick.qd, point.qd)
        np.testing.assert_allclose(tick.qdd, (later.qd - point.qd) / DT, rtol=0, atol=1e-12)


def test_zero_length_smooth_reference_rests_at_the_target() -> None:
    ref = make_reference(ReferenceKind.SMOOTH, DESC, REST, REST, 1.0)
    assert ref.duration == 0.0
    sample = ref.sample(1.0)
    np.testing.assert_array_equal(sample.q, REST)
    np.testing.assert_array_equal(sample.qd, np.zeros(6))


def test_step_reference_is_constant() -> None:
    target = np.array([0.3, 1.0, -1.0, 0.1, 0.2, 0.3])
    ref = StepReference(target, t0=2.0)
    assert ref.duration == 0.0
    for t in (-5.0, 0.0, 2.0, 2.01, 1e6):
        for sample in (ref.sample(t), ref.sample_tick(t, DT)):
            np.testing.assert_array_equal(sample.q, target)
            np.testing.assert_array_equal(sample.qd, np.zeros(6))
            np.testing.assert_array_equal(sample.qdd, np.zeros(6))


@pytest.mark.parametrize("kind", list(ReferenceKind))
def test_make_reference_unwraps_unlimited_joints_the_short_way(kind: ReferenceKind) -> None:
    q_now = np.array([3.0, 1.0, -1.0, 3.0, -3.0, 0.5])
    # j2 is limited: it is never shifted by 2 pi, even where the shift would be shorter
    target = np.array([-3.0, 1.0 + 2 * np.pi, -1.2, -3.0, 3.0, 0.5 + 4 * np.pi])
    ref = make_reference(kind, DESC, q_now, target, 0.0)
    expected = np.array(
        [2 * np.pi - 3.0, 1.0 + 2 * np.pi, -1.2, 2 * np.pi - 3.0, 3.0 - 2 * np.pi, 0.5]
    )
    # 1e-12: a couple of 2 pi shifts at ~10 rad round to ~1e-15
    np.testing.assert_allclose(ref.target, expected, rtol=0, atol=1e-12)
    assert np.all(np.abs(ref.target - q_now)[~DESC.limited] <= np.pi)


# -- the closed loop over joint 1's wrap -----------------------------------------------------


@pytest.mark.parametrize("kind", list(ReferenceKind))
def test_joint_1_from_plus_3_to_minus_3_turns_through_pi(kind: ReferenceKind) -> None:
    start, target = REST.copy(), REST.copy()
    start[0], target[0] = 3.0, -3.0
    loop = ClosedLoop(DESC, start)
    log = simulate(loop, [target], reference=kind, hold=math.inf, timeout=5.0)
    q1 = log.q[:, 0]
    goal = 2 * np.pi - 3.0  # -3.0 reached the short way, through pi
    # it only moves up, from 3.0 towards 3.283: no dip below the start (measured none at
    # all) and at most 5 % overshoot of the 0.283 rad turn (measured 6e-7 % with the step
    # reference, 7e-3 % with the smooth one)
    assert q1.min() >= 3.0 - 1e-9
    assert q1.max() <= goal + 0.05 * (goal - 3.0)
    assert np.all(q1 > 0.0)  # never through 0
    # settled at the end (measured 1.3e-9 rad after 5 s), on the pose of the target as given
    assert abs(q1[-1] - goal) < 1e-4
    arm = Arm(DESC)
    np.testing.assert_allclose(arm.fk(log.q[-1]), arm.fk(target), atol=1e-4)


def test_smooth_reference_in_the_closed_loop_tracks_and_arrives() -> None:
    qa = np.array([-1.0, 0.8, -1.6, -1.0, -0.8, -1.0])
    qb = np.array([1.0, 1.3, -0.9, 1.0, 0.8, 1.0])
    loop = ClosedLoop(DESC, qa)
    log = simulate(loop, [qb], reference=ReferenceKind.SMOOTH, hold=math.inf, timeout=5.0)
    duration = loop.reference.duration
    assert duration == pytest.approx(2.5)  # 15/8 * 2 rad / 1.5 rad/s: j1's speed limit
    assert not log.saturated.any()
    # Tracking error with a perfect model, measured 0.028 rad (j3), 0.012 (j4), 0.009 (j2):
    # the torque is held for a tick while G changes with q, so a moving arm lags a little.
    # Tolerance 0.05 rad.
    assert np.abs(log.q_ref - log.q).max() < 0.05
    # at rest on the target 1.5 s after the reference arrives (measured 2.9e-4 rad)
    after = log.t >= duration + 1.5
    assert np.abs(log.q[after] - qb).max() < 2e-3


# -- simulate ------------------------------------------------------------------------------

TARGETS = np.array(
    [
        [0.5, 1.1, -1.2, 0.3, -0.2, 0.1],
        [-0.4, 1.3, -0.9, -0.3, 0.4, -0.2],
    ]
)


@pytest.fixture(scope="module")
def two_target_log():
    loop = ClosedLoop(DESC, REST)
    return simulate(loop, TARGETS, hold=0.5, timeout=5.0)


def test_simulate_log_shapes_and_timing(two_target_log) -> None:
    log = two_target_log
    n = len(log.t)
    assert n > 0
    for name in ("q", "qd", "q_ref", "tau", "saturated"):
        assert getattr(log, name).shape == (n, 6), name
    assert log.ee.shape == (n, 3)
    assert log.target_index.shape == (n,)
    assert log.saturated.dtype == bool
    assert log.targets.shape == (2, 6)
    assert log.reached_t.shape == (2,)
    np.testing.assert_array_equal(log.targets, TARGETS)
    # one sample per tick from t = 0, logged before the tick's torque is applied
    np.testing.assert_allclose(np.diff(log.t), DT, rtol=1e-9)
    assert log.t[0] == 0.0
    np.testing.assert_array_equal(log.q[0], REST)
    np.testing.assert_array_equal(log.qd[0], np.zeros(6))
    # targets in order, each run for a contiguous block of ticks
    assert log.target_index[0] == 0 and log.target_index[-1] == 1
    assert np.all(np.diff(log.target_index) >= 0)
    # (unlimited joints' targets pass through the short-way unwrapping: equal up to 1 ulp)
    np.testing.assert_allclose(
        log.q_ref[log.target_index == 1],
        np.broadcast_to(TARGETS[1], (np.sum(log.target_index == 1), 6)),
        rtol=0,
        atol=1e-15,
    )
    # ee is the forward kinematics of the logged q
    arm = Arm(DESC)
    for k in range(0, n, 17):
        np.testing.assert_allclose(log.ee[k], arm.ee_position(log.q[k]), rtol=0, atol=1e-12)


def test_reached_t_is_the_first_sample_within_the_threshold(two_target_log) -> None:
    log = two_target_log
    arm = Arm(DESC)
    for k, target in enumerate(TARGETS):
        rows = np.flatnonzero(log.target_index == k)
        distance = np.linalg.norm(log.ee[rows] - arm.fk(target)[:3, 3], axis=1)
        inside = np.flatnonzero(distance < DESC.reach_threshold)
        assert inside.size, f"target {k} never reached"
        assert log.reached_t[k] == log.t[rows[inside[0]]]
        assert distance[: inside[0]].min() >= DESC.reach_threshold
        # the next target (or the end of the run) comes `hold` = 0.5 s after reaching
        t_next = log.t[rows[-1]] + DT
        assert t_next == pytest.approx(log.reached_t[k] + 0.5, abs=1e-9)


def test_unreached_target_times_out() -> None:
    loop = ClosedLoop(DESC, REST)
    # 0.3 s is far too short for a 1 rad turn of joint 1 to bring the ee within 1 cm
    far = REST + np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    log = simulate(loop, [far, REST], hold=0.2, timeout=0.3)
    assert math.isnan(log.reached_t[0])
    first_of_next = log.t[np.flatnonzero(log.target_index == 1)[0]]
    assert first_of_next == pytest.approx(0.3, abs=1e-9)


def test_callback_mode() -> None:
    goal = REST + np.array([0.2, 0.05, -0.1, 0.1, 0.1, 0.1])
    calls: list[tuple[float, np.ndarray, np.ndarray]] = []

    def callback(t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray | None:
        calls.append((t, q.copy(), qd.copy()))
        q += 100.0  # the callback gets copies: scribbling on them changes nothing
        return goal if abs(t - 1.0) < DT / 2 else None

    loop = ClosedLoop(DESC, REST)
    log = simulate(loop, callback=callback, duration=3.0)
    assert len(log.t) == len(calls) == 150
    assert log.targets.shape == (0, 6) and log.reached_t.shape == (0,)
    assert np.all(log.target_index == -1)
    for (t, q, qd), lt, lq, lqd in zip(calls, log.t, log.q, log.qd, strict=True):
        assert t == lt
        np.testing.assert_array_equal(q, lq)
        np.testing.assert_array_equal(qd, lqd)
    switch = np.flatnonzero(np.isclose(log.t, 1.0))[0]
    np.testing.assert_array_equal(log.q_ref[:switch], np.broadcast_to(REST, (switch, 6)))
    # (the unwrapped target of the unlimited joints is the given one up to 1 ulp)
    np.testing.assert_allclose(
        log.q_ref[switch:], np.broadcast_to(goal, (150 - switch, 6)), rtol=0, atol=1e-15
    )
    # held at rest until the switch, up to rounding of RNEA against ABA (measured 9e-17 rad)
    np.testing.assert_allclose(
        log.q[: switch + 1], np.broadcast_to(REST, (switch + 1, 6)), rtol=0, atol=1e-12
    )
    assert np.abs(log.q[-1] - goal).max() < 1e-2  # on its way: 2 s after the step


def test_callback_returning_a_bad_target_raises_config_error() -> None:
    loop = ClosedLoop(DESC, REST)
    with pytest.raises(ConfigError, match="6 finite"):
        simulate(loop, callback=lambda t, q, qd: np.full(6, np.nan), duration=1.0)
    with pytest.raises(ConfigError, match="6 finite"):
        simulate(loop, callback=lambda t, q, qd: np.zeros(3), duration=1.0)


def _noop(t: float, q: np.ndarray, qd: np.ndarray) -> None:
    return None


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({}, "exactly one"),
        ({"targets": [REST], "callback": _noop, "duration": 1.0}, "exactly one"),
        ({"callback": _noop}, "duration"),
        ({"callback": _noop, "duration": 0.0}, "duration"),
        ({"callback": _noop, "duration": -1.0}, "duration"),
        ({"callback": _noop, "duration": math.nan}, "duration"),
        ({"callback": _noop, "duration": math.inf}, "duration"),
        ({"targets": [np.full(6, np.nan)]}, "finite"),
        ({"targets": [np.zeros(3), np.zeros(3)]}, "shape"),
        ({"targets": [np.zeros(7)]}, "shape"),
        ({"targets": []}, "shape"),
        ({"targets": [np.zeros(6), np.zeros(5)]}, "6-vectors"),
        ({"targets": [REST], "timeout": 0.0}, "timeout"),
        ({"targets": [REST], "timeout": math.inf}, "timeout"),
        ({"targets": [REST], "timeout": math.nan}, "timeout"),
        ({"targets": [REST], "hold": -1.0}, "hold"),
        ({"targets": [REST], "hold": math.nan}, "hold"),
    ],
)
def test_simulate_rejects_bad_arguments(kwargs: dict, match: str) -> None:
    loop = ClosedLoop(DESC, REST)
    with pytest.raises(ConfigError, match=match):
        simulate(loop, **kwargs)
    assert loop.t == 0.0  # rejected before running a single tick
