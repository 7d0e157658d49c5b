"""The task's statechart driven by scripted action outcomes (no robot, no bus).

`FakePort` stands in for the motion server: it records every motion the runner starts and
answers each poll with the next scripted outcome (SUCCEEDED once the script is used up, or
None for "still running"). The tests step the runner and assert its state after every step,
py_trees style.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable

import numpy as np
import pytest
from statemachine import State, StateChart
from statemachine.exceptions import InvalidDefinition

from pickplace.comm.messages import ActionName, ErrorCode, GripAction, MoveToGoal
from pickplace.errors import ConfigError
from pickplace.model.arm import Arm
from pickplace.model.loader import load_arm
from pickplace.task.pattern import Pattern, grasp_position, parse_pattern
from pickplace.task.runner import (
    BrickStatus,
    Motion,
    MotionSettings,
    Outcome,
    OutcomeStatus,
    TaskRunner,
)
from pickplace.task.statechart import Event, TaskChart, TaskState, transitions

MAX_STEPS = 200  # no test here needs more steps; a runner that loops would fail, not hang

OK = Outcome(OutcomeStatus.SUCCEEDED, ErrorCode.NONE, "")
RUNNING = None  # a poll that finds the motion still running
ABORTED = Outcome(OutcomeStatus.ABORTED, ErrorCode.TIMEOUT, "not within 0.002 m after 10 s")
CANCELED = Outcome(OutcomeStatus.CANCELED, ErrorCode.CANCELED, "canceled by the client")

# b1 and b3 go onto the table; b2 is stacked on b1's goal, so it depends on b1.
PATTERN = {
    "name": "scripted",
    "brick_size": 0.05,
    "brick": [
        {"name": "b1", "from": [0.30, -0.25, 0.025, 0.0], "to": [0.38, 0.10, 0.025, 0.0]},
        {"name": "b2", "from": [0.40, -0.25, 0.025, 0.3], "to": [0.38, 0.10, 0.075, 0.0]},
        {"name": "b3", "from": [0.32, -0.13, 0.025, 0.0], "to": [0.38, 0.20, 0.025, 0.0]},
    ],
}


def pick_labels(name: str) -> list[str]:
    return [f"above {name}", f"descend to {name}", f"grip close on {name}", f"lift from {name}"]


def place_labels(name: str) -> list[str]:
    return [
        f"above goal of {name}",
        f"descend to goal of {name}",
        f"grip open on {name}",
        f"retreat from goal of {name}",
    ]


def setdown_labels(name: str) -> list[str]:
    return [f"above {name}", f"descend to {name}", f"grip open on {name}", f"retreat from {name}"]


class FakePort:
    """A scripted MotionPort: poll answers with the next outcome of `script`."""

    def __init__(self, script: Iterable[Outcome | None] = ()) -> None:
        self.script: deque[Outcome | None] = deque(script)
        self.started: list[Motion] = []
        self.polled: list[int] = []  # token of every poll
        self.canceled: list[int] = []  # token of every cancel
        self.cancel_outcome = CANCELED
        self.clock = 0

    def start(self, motion: Motion) -> object:
        self.started.append(motion)
        return len(self.started) - 1  # the token: index into `started`

    def poll(self, token: object, timeout: float) -> Outcome | None:
        assert isinstance(token, int) and 0 <= token < len(self.started)
        assert token not in self.canceled, "polled a canceled motion"
        self.polled.append(token)
        return self.script.popleft() if self.script else OK

    def cancel(self, token: object) -> Outcome:
        assert isinstance(token, int)
        self.canceled.append(token)
        return self.cancel_outcome

    def now(self) -> float:
        self.clock += 1
        return float(self.clock)

    @property
    def labels(self) -> list[str]:
        return [m.label for m in self.started]


@pytest.fixture(scope="module")
def arm() -> Arm:
    return load_arm()


@pytest.fixture(scope="module")
def pattern(arm: Arm) -> Pattern:
    return parse_pattern(PATTERN, arm, "scripted")


def make_runner(
    pattern: Pattern, arm: Arm, script: Iterable[Outcome | None] = (), max_retries: int = 2
) -> tuple[TaskRunner, FakePort]:
    port = FakePort(script)
    settings = MotionSettings(travel_tolerance=arm.description.reach_threshold)
    return TaskRunner(pattern, port, settings, max_retries=max_retries), port


def step(runner: TaskRunner, expected_state: str) -> None:
    runner.step()
    assert runner.state is TaskState(expected_state)


def steps(runner: TaskRunner, expected_states: Iterable[str]) -> None:
    """Step once per expected state, asserting the state after every step."""
    for k, expected in enumerate(expected_states):
        runner.step()
        state = runner.state.value
        assert state == expected, f"after step {k + 1}: {state} != {expected}"


def run_out(runner: TaskRunner) -> list[str]:
    """Step until finished (bounded); the state after every step."""
    seen = []
    for _ in range(MAX_STEPS):
        if runner.finished:
            return seen
        runner.step()
        seen.append(runner.state.value)
    raise AssertionError(f"not finished after {MAX_STEPS} steps: {seen[-10:]}")


def brick_states() -> list[str]:
    """States after each step of one brick handled without a failure (from SELECT)."""
    return ["pick"] * 4 + ["place"] * 4 + ["select"]


def move_position(motion: Motion) -> np.ndarray:
    assert motion.action is ActionName.MOVE_TO and isinstance(motion.goal, MoveToGoal)
    return np.array(motion.goal.position)


# -- the chart's definition -----------------------------------------------------------------


def test_transitions_list_every_event() -> None:
    rows = transitions()
    listed = {name for _, _, names in rows for name in names.split(", ")}
    assert {e.value for e in Event} <= listed
    # the only other event is the automatic one when PICKANDPLACE reaches its final state
    assert listed - {e.value for e in Event} == {"done_state_pickandplace"}
    assert len(rows) == len({(s, t) for s, t, _ in rows}), "one row per (source, target)"


def test_the_chart_is_valid_when_defined() -> None:
    chart = TaskChart()  # python-statemachine validates reachability when the class is created
    assert {s.id for s in chart.configuration} == {"select"}
    assert set(TaskChart.states_map) == {
        "select",
        "pickandplace",
        "pick",
        "place",
        "placed",
        "setdown",
        "rest",
        "finished",
    }


def test_an_unreachable_state_is_refused_at_class_creation() -> None:
    # so "TaskChart could be defined" above is a real check, not a formality
    with pytest.raises(InvalidDefinition):

        class Broken(StateChart):
            a = State(initial=True)
            b = State(final=True)
            orphan = State()
            go = a.to(b)
            leave = orphan.to(b)


# -- runs driven by scripted outcomes -------------------------------------------------------


def test_success_path_visits_every_state_with_the_exact_motions(pattern, arm) -> None:
    runner, port = make_runner(pattern, arm)
    assert runner.state is TaskState.SELECT
    steps(runner, brick_states() * 3 + ["rest", "finished"])
    assert runner.finished
    expected = []
    for name in ("b1", "b2", "b3"):
        expected += pick_labels(name) + place_labels(name)
    assert port.labels == [*expected, "rest"]
    grips = [m.goal.action for m in port.started if m.action is ActionName.GRIP]
    assert grips == [GripAction.CLOSE, GripAction.OPEN] * 3
    assert port.started[-1].action is ActionName.REST
    assert port.canceled == []
    for record in runner.records.values():
        assert (record.status, record.attempts, record.reason) == (BrickStatus.PLACED, 1, "")
    assert not runner.canceled and runner.rest_failed == ""
    hops = [(tr.source.value, tr.target.value) for tr in runner.transitions]
    one = [("select", "pick"), ("pick", "place"), ("place", "select")]
    assert hops == one * 3 + [("select", "rest"), ("rest", "finished")]
    times = [tr.t for tr in runner.transitions]
    assert times == sorted(times)
    assert [name for _, _, name in runner.handling] == ["b1", "b2", "b3"]


def test_the_moves_go_above_the_brick_then_to_its_grasp_point(pattern, arm) -> None:
    runner, port = make_runner(pattern, arm)
    steps(runner, brick_states())
    b1 = pattern.bricks[0]
    grasp = grasp_position(b1.start, pattern.brick_size)
    goal = grasp_position(b1.goal, pattern.brick_size)
    above, descend, _, lift, above_goal, place, _, retreat = port.started
    for motion, point in (
        (above, (*grasp[:2], pattern.travel_height)),
        (descend, grasp),
        (lift, (*grasp[:2], pattern.travel_height)),
        (above_goal, (*goal[:2], pattern.travel_height)),
        (place, goal),
        (retreat, (*goal[:2], pattern.travel_height)),
    ):
        np.testing.assert_allclose(move_position(motion), point, rtol=0, atol=1e-12)
    assert above.goal.yaw == b1.start[3] and place.goal.yaw == b1.goal[3]
    # grasp and place descents use the fine tolerance, the via points the travel one
    settings = runner.settings
    assert settings.fine_tolerance < settings.travel_tolerance
    assert descend.goal.tolerance == place.goal.tolerance == settings.fine_tolerance
    assert above.goal.tolerance == lift.goal.tolerance == settings.travel_tolerance


def test_a_running_motion_is_polled_again_not_restarted(pattern, arm) -> None:
    runner, port = make_runner(pattern, arm, [RUNNING, RUNNING, OK])
    step(runner, "pick")  # select -> pick
    step(runner, "pick")
    step(runner, "pick")
    assert port.labels == ["above b1"] and port.polled == [0, 0]
    step(runner, "pick")
    assert port.labels == ["above b1"] and port.polled == [0, 0, 0]
    step(runner, "pick")
    assert port.labels == ["above b1", "descend to b1"]


def test_one_abort_in_pick_restarts_the_phase_from_above(pattern, arm) -> None:
    # above succeeds, descend aborts; then everything succeeds
    runner, port = make_runner(pattern, arm, [OK, ABORTED])
    steps(runner, ["pick", "pick", "pick"])  # select; above ok; descend aborted
    assert runner.records["b1"].attempts == 2
    steps(runner, ["pick"] * 3 + ["place"] * 4 + ["select"])
    assert port.labels[:10] == [
        "above b1",
        "descend to b1",
        *pick_labels("b1"),
        *place_labels("b1"),
    ]
    assert run_out(runner)[-2:] == ["rest", "finished"]
    record = runner.records["b1"]
    assert (record.status, record.attempts) == (BrickStatus.PLACED, 2)
    assert all(r.status is BrickStatus.PLACED for r in runner.records.values())


def test_a_retry_while_holding_restarts_pick_at_the_lift(pattern, arm) -> None:
    # the brick is in the gripper: the phase restarts where the gripper state allows
    runner, port = make_runner(pattern, arm, [OK, OK, OK, ABORTED])
    steps(runner, ["pick"] * 5 + ["place"])
    assert port.labels == [*pick_labels("b1"), "lift from b1"]
    assert runner.holding and runner.records["b1"].attempts == 2


def test_retries_exhausted_fails_the_brick_and_skips_its_dependent(pattern, arm) -> None:
    runner, port = make_runner(pattern, arm, [OK, ABORTED, OK, ABORTED], max_retries=1)
    steps(runner, ["pick", "pick", "pick", "pick", "select"])
    b1 = runner.records["b1"]
    assert b1.status is BrickStatus.FAILED and b1.attempts == 2
    assert "descend to b1" in b1.reason and "aborted" in b1.reason and "timeout" in b1.reason
    assert not runner.holding
    # b2 rests on b1's goal: SKIPPED with the reason, no motion for it; the task goes on to b3
    step(runner, "pick")
    b2 = runner.records["b2"]
    assert b2.status is BrickStatus.SKIPPED and "b1" in b2.reason and "failed" in b2.reason
    assert runner.current is not None and runner.current.name == "b3"
    steps(runner, ["pick"] * 3 + ["place"] * 4 + ["select", "rest", "finished"])
    assert not any("b2" in label for label in port.labels)
    assert port.labels[4:] == [*pick_labels("b3"), *place_labels("b3"), "rest"]
    assert runner.records["b3"].status is BrickStatus.PLACED
    assert [name for _, _, name in runner.handling] == ["b1", "b3"]


def test_failure_while_holding_sets_the_brick_down_at_its_start(pattern, arm) -> None:
    # grip close succeeded, the lift aborts and no retry is left: SETDOWN puts b1 back
    runner, port = make_runner(pattern, arm, [OK, OK, OK, ABORTED], max_retries=0)
    steps(runner, ["pick"] * 4 + ["setdown"])
    assert runner.holding and runner.records["b1"].status is BrickStatus.FAILED
    assert "lift from b1" in runner.records["b1"].reason
    steps(runner, ["setdown"] * 3 + ["select"])
    assert not runner.holding
    setdown = port.started[4:8]
    assert [m.label for m in setdown] == setdown_labels("b1")
    b1 = pattern.bricks[0]
    grasp = grasp_position(b1.start, pattern.brick_size)
    np.testing.assert_allclose(move_position(setdown[1]), grasp, rtol=0, atol=1e-12)
    for motion in (setdown[0], setdown[3]):
        np.testing.assert_allclose(
            move_position(motion), (*grasp[:2], pattern.travel_height), rtol=0, atol=1e-12
        )
    assert setdown[1].goal.yaw == b1.start[3]
    assert setdown[2].goal.action is GripAction.OPEN
    run_out(runner)
    statuses = {name: r.status for name, r in runner.records.items()}
    assert statuses == {
        "b1": BrickStatus.FAILED,
        "b2": BrickStatus.SKIPPED,
        "b3": BrickStatus.PLACED,
    }


def test_cancel_in_pick_before_the_grip_rests(pattern, arm) -> None:
    runner, port = make_runner(pattern, arm, [OK, RUNNING])
    steps(runner, ["pick", "pick", "pick"])  # above done, descend running
    assert port.labels == ["above b1", "descend to b1"]
    runner.request_cancel()
    step(runner, "rest")
    assert port.canceled == [1]  # the running descent
    assert runner.canceled
    assert (runner.records["b1"].status, runner.records["b1"].reason) == (
        BrickStatus.FAILED,
        "task canceled",
    )
    for name in ("b2", "b3"):
        assert runner.records[name].status is BrickStatus.SKIPPED
        assert runner.records[name].reason == "task canceled"
    step(runner, "finished")
    assert port.labels[2:] == ["rest"]


def test_cancel_in_place_while_holding_sets_down_then_rests(pattern, arm) -> None:
    runner, port = make_runner(pattern, arm, [OK] * 4 + [RUNNING])
    steps(runner, ["pick"] * 4 + ["place", "place"])  # above goal of b1 running
    assert runner.holding
    runner.request_cancel()
    step(runner, "setdown")
    assert port.canceled == [4]
    assert runner.records["b1"].reason == "task canceled"
    assert [runner.records[n].status for n in ("b1", "b2", "b3")] == [
        BrickStatus.FAILED,
        BrickStatus.SKIPPED,
        BrickStatus.SKIPPED,
    ]
    steps(runner, ["setdown"] * 3 + ["rest", "finished"])
    assert port.labels[5:] == [*setdown_labels("b1"), "rest"]
    grasp = grasp_position(pattern.bricks[0].start, pattern.brick_size)
    np.testing.assert_allclose(move_position(port.started[6]), grasp, rtol=0, atol=1e-12)
    assert not runner.holding
    hops = [(tr.source.value, tr.target.value) for tr in runner.transitions]
    assert hops[-3:] == [("place", "setdown"), ("setdown", "rest"), ("rest", "finished")]


def test_cancel_in_select_rests_and_skips_everything(pattern, arm) -> None:
    runner, port = make_runner(pattern, arm)
    runner.request_cancel()
    step(runner, "rest")
    assert all(r.status is BrickStatus.SKIPPED for r in runner.records.values())
    step(runner, "finished")
    assert port.labels == ["rest"] and port.canceled == []


def test_cancel_during_setdown_finishes_it_and_leaves_nothing_pending(pattern, arm) -> None:
    # b1 fails while held; the cancel arrives while SETDOWN runs: the set-down completes, and
    # the bricks not yet handled end SKIPPED (a report has no "pending" status)
    runner, port = make_runner(pattern, arm, [OK, OK, OK, ABORTED, RUNNING], max_retries=0)
    steps(runner, ["pick"] * 4 + ["setdown", "setdown"])
    runner.request_cancel()
    step(runner, "setdown")
    assert port.canceled == []  # the set-down is not interrupted
    steps(runner, ["setdown"] * 3 + ["rest", "finished"])
    assert port.labels[4:] == [*setdown_labels("b1"), "rest"]
    assert runner.records["b1"].status is BrickStatus.FAILED
    for name in ("b2", "b3"):
        assert runner.records[name].status is BrickStatus.SKIPPED
        assert runner.records[name].reason == "task canceled"


def test_a_grip_close_that_succeeded_before_the_cancel_is_set_down(pattern, arm) -> None:
    # the cancel raced the grip's result: the port reports the grip SUCCEEDED, so the brick is
    # in the gripper and must not be carried to REST
    runner, port = make_runner(pattern, arm, [OK, OK, RUNNING])
    steps(runner, ["pick"] * 4)
    assert port.labels[-1] == "grip close on b1"
    port.cancel_outcome = OK
    runner.request_cancel()
    step(runner, "setdown")
    assert port.canceled == [2]
    steps(runner, ["setdown"] * 3 + ["rest", "finished"])
    assert port.labels[3:] == [*setdown_labels("b1"), "rest"]
    assert not runner.holding


def test_a_rejected_motion_counts_as_a_failure(pattern, arm) -> None:
    rejected = Outcome(OutcomeStatus.REJECTED, ErrorCode.UNREACHABLE, "unreachable: beyond reach")
    runner, _ = make_runner(pattern, arm, [rejected], max_retries=0)
    steps(runner, ["pick", "select"])
    reason = runner.records["b1"].reason
    assert reason.startswith("above b1: rejected (unreachable)")


def test_a_failed_rest_is_reported_and_the_task_still_finishes(pattern, arm) -> None:
    runner, _ = make_runner(pattern, arm, [OK] * 24 + [ABORTED], max_retries=0)
    states = run_out(runner)
    assert states[-2:] == ["rest", "finished"]
    assert runner.rest_failed.startswith("rest: aborted (timeout)")
    assert all(r.status is BrickStatus.PLACED for r in runner.records.values())


def test_negative_retries_are_refused(pattern, arm) -> None:
    with pytest.raises(ValueError, match="max_retries"):
        make_runner(pattern, arm, max_retries=-1)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"travel_tolerance": 0.03},  # not below the pattern's clearance margin
        {"travel_tolerance": 0.0},
        {"fine_tolerance": 0.0},
        {"timeout": -1.0},
    ],
)
def test_motion_settings_refuse_tolerances_that_break_clearance_or_make_no_sense(kwargs) -> None:
    with pytest.raises(ConfigError):
        MotionSettings(**kwargs)


def test_a_goal_canceled_at_the_motion_server_cancels_the_task_not_retried(pattern, arm) -> None:
    # someone canceled our descent at the motion server (not a failure to retry)
    runner, port = make_runner(pattern, arm, [OK, CANCELED])
    steps(runner, ["pick", "pick"])  # above done; descend started
    step(runner, "rest")
    assert port.labels == ["above b1", "descend to b1"]  # no retry of the phase
    assert port.canceled == []  # it was already canceled: nothing left to cancel
    assert runner.canceled and runner.records["b1"].reason == "task canceled"
    assert runner.records["b1"].attempts == 1
    step(runner, "finished")


def test_a_grip_canceled_at_the_motion_server_is_treated_as_holding(pattern, arm) -> None:
    # the gripper may have closed before the cancel reached it: set the brick down
    runner, port = make_runner(pattern, arm, [OK, OK, CANCELED])
    steps(runner, ["pick", "pick", "pick"])
    step(runner, "setdown")
    assert runner.holding
    steps(runner, ["setdown"] * 3 + ["rest", "finished"])
    assert port.labels[3:] == [*setdown_labels("b1"), "rest"]
    assert not runner.holding


def test_a_cancel_after_the_release_counts_the_brick_as_placed(pattern, arm) -> None:
    # PLACE: above goal, descend, grip open all done; the cancel lands during the retreat
    runner, port = make_runner(pattern, arm, [OK] * 7 + [RUNNING])
    steps(runner, ["pick"] * 4 + ["place"] * 5)
    assert port.labels[-1] == "retreat from goal of b1" and not runner.holding
    runner.request_cancel()
    step(runner, "rest")
    assert runner.records["b1"].status is BrickStatus.PLACED
    assert runner.records["b1"].reason == ""
    assert [runner.records[n].status for n in ("b2", "b3")] == [BrickStatus.SKIPPED] * 2


def test_each_phase_has_its_own_retries_rest_included(pattern, arm) -> None:
    # b1's PICK uses its one retry; PLACE still gets one, and so does the final REST
    script = [ABORTED, *[OK] * 4, ABORTED, *[OK] * 4]  # b1: pick retried, place retried
    script += [OK] * 16  # b2 and b3 without trouble
    script += [ABORTED, OK]  # rest: one failure, then success
    runner, port = make_runner(pattern, arm, script, max_retries=1)
    run_out(runner)
    assert runner.finished and runner.rest_failed == ""
    assert [runner.records[n].status for n in ("b1", "b2", "b3")] == [BrickStatus.PLACED] * 3
    assert runner.records["b1"].attempts == 3  # selected once, retried twice
    assert port.labels[-2:] == ["rest", "rest"]
