"""The parts of "losing the robot is an outcome" that need no processes: the bounded back-off,
the runner ending the task with the reason when the port says the robot is gone, and the
demo's `--reconnect` option. The real faults are in test_faults.py."""

from __future__ import annotations

import math

import pytest
from test_task import OK, PATTERN, FakePort, pick_labels, place_labels

from pickplace.cli.main import build_parser
from pickplace.comm.messages import ErrorCode
from pickplace.errors import ConfigError
from pickplace.model.loader import load_arm
from pickplace.run.options import TaskOptions
from pickplace.task.client_port import (
    FIRST_BACKOFF,
    MAX_BACKOFF,
    ROBOT_LOST,
    ROBOT_RESTARTED,
    backoff_delays,
)
from pickplace.task.pattern import parse_pattern
from pickplace.task.runner import BrickStatus, MotionSettings, Outcome, OutcomeStatus, TaskRunner

MAX_STEPS = 200


@pytest.mark.parametrize("window", [0.0, 0.01, 0.3, 5.0, 60.0])
def test_backoff_doubles_up_to_its_cap_and_fills_the_window(window: float) -> None:
    delays = backoff_delays(window)
    assert math.isclose(sum(delays), window, abs_tol=1e-9)
    full = delays[:-1]  # the last one may be cut short by the window
    expected = FIRST_BACKOFF
    for delay in full:
        assert delay == pytest.approx(expected)
        expected = min(2 * expected, MAX_BACKOFF)
    assert all(d > 0 for d in delays)
    # never a burst: at most log2(cap / first) + window / cap + 1 checks in the window
    assert len(delays) <= math.ceil(math.log2(MAX_BACKOFF / FIRST_BACKOFF)) + window + 1


def _runner(script: list[Outcome | None]) -> tuple[TaskRunner, FakePort]:
    arm = load_arm()
    pattern = parse_pattern(PATTERN, arm, "scripted")
    port = FakePort(script)
    settings = MotionSettings(travel_tolerance=arm.description.reach_threshold)
    return TaskRunner(pattern, port, settings, max_retries=2), port


@pytest.mark.parametrize("why", [ROBOT_LOST, ROBOT_RESTARTED])
def test_robot_gone_fails_the_brick_in_hand_and_skips_the_rest(why: str) -> None:
    gone = Outcome(OutcomeStatus.ROBOT_GONE, ErrorCode.SERVER_LOST, f"{why} (server vanished)")
    # b1: four pick and four place motions succeed; b2's second motion finds the robot gone
    runner, port = _runner([OK] * 8 + [OK, gone])
    for _ in range(MAX_STEPS):
        if runner.finished:
            break
        runner.step()
    assert runner.finished and runner.abandoned == f"{why} (server vanished)"
    records = runner.records
    assert records["b1"].status is BrickStatus.PLACED
    assert records["b2"].status is BrickStatus.FAILED
    assert records["b2"].reason.startswith(why)
    assert records["b3"].status is BrickStatus.SKIPPED and records["b3"].reason.startswith(why)
    # no motion after the robot was gone: no retry burst, no set-down, no rest
    assert port.labels == pick_labels("b1") + place_labels("b1") + pick_labels("b2")[:2]
    assert not runner.canceled


def test_robot_gone_during_rest_is_the_rest_error() -> None:
    gone = Outcome(OutcomeStatus.ROBOT_GONE, ErrorCode.SERVER_LOST, ROBOT_LOST)
    runner, port = _runner([OK] * 24 + [gone])  # three bricks of 8 motions, then REST
    for _ in range(MAX_STEPS):
        if runner.finished:
            break
        runner.step()
    assert runner.rest_failed == ROBOT_LOST
    assert all(r.status is BrickStatus.PLACED for r in runner.records.values())
    assert port.labels[-1] == "rest"


def test_reconnect_option_bounds() -> None:
    args = build_parser().parse_args(["demo", "--reconnect", "0.5"])
    assert args.reconnect == 0.5
    assert build_parser().parse_args(["demo"]).reconnect == 5.0
    for bad in ("-1", "601", "nan", "1e300"):
        with pytest.raises(SystemExit):
            build_parser().parse_args(["demo", f"--reconnect={bad}"])
    with pytest.raises(ConfigError, match="reconnect"):
        TaskOptions(reconnect=math.inf)
