"""The one signal policy, in process: the library reads a `StopRequest` at its safe points
and never touches a signal handler; the command line's handler does what the run's phase
allows (the real processes are in test_demo_interrupt)."""

from __future__ import annotations

import signal
from collections.abc import Sequence
from pathlib import Path

import pytest

from pickplace.cli.signals import StopSignals
from pickplace.model.brick import Brick
from pickplace.run.demo import run_demo
from pickplace.run.options import OutputOptions, TaskOptions
from pickplace.stop_request import STOP_SIGNALS, Phase, Stopped, StopRequest
from pickplace.task.pattern import load_pattern
from pickplace.task.statechart import TaskState


class Asker:
    """An observer that makes a request of the run when the task reaches `state` (or, with
    `at_finish`, as it finishes), and notes the signal handlers it sees meanwhile."""

    def __init__(self, request: StopRequest, state: TaskState | None, stop: bool) -> None:
        self.request, self.state, self.stop = request, state, stop
        self.handlers: list[dict[int, object]] = []

    def _ask(self) -> None:
        self.handlers.append({s: signal.getsignal(s) for s in STOP_SIGNALS})
        if self.stop:
            self.request.request_stop("asked in the test")
        else:
            self.request.request_cancel("asked in the test")

    def start(self, t: float, bricks: Sequence[Brick], goals: Sequence[Brick]) -> None:
        pass

    def joint_state(self, state: object) -> None:
        pass

    def task_state(self, t: float, state: str, brick: str, statuses: dict[str, str]) -> None:
        if self.state is not None and state == self.state.value and not self.handlers:
            self._ask()

    def finish(self, t: float, bricks: Sequence[Brick]) -> None:
        if self.state is None:
            self._ask()


def test_a_cancel_asked_from_outside_sets_the_brick_down_and_rests(tmp_path: Path) -> None:
    """A cancel asked for with a brick in hand is seen at the task's next step: the brick
    set down, the arm rested, the report written (and the figures: a cancel is not a
    stop); no signal handler was set meanwhile."""
    before = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    request = StopRequest()
    asker = Asker(request, TaskState.PLACE, stop=False)
    report = run_demo(
        load_pattern("row"),
        task=TaskOptions(observers=[asker], stop=request),
        outputs=OutputOptions(out=tmp_path, figures=False),
    )
    steps = [(t.source, t.target) for t in report.transitions]
    assert (TaskState.PLACE, TaskState.SETDOWN) in steps
    assert steps[-1] == (TaskState.REST, TaskState.FINISHED)
    assert report.canceled and report.rest_error == ""
    assert {b.reason for b in report.bricks} == {"task canceled"}
    assert asker.handlers == [before]  # the library installs none
    assert {s: signal.getsignal(s) for s in STOP_SIGNALS} == before
    assert request.phase is Phase.AT_ONCE  # the caller's phase again


def test_a_stop_asked_once_the_task_ended_ends_the_outputs_after_report_json(
    tmp_path: Path,
) -> None:
    """A stop asked for as the task finishes is kept to the next safe point: report.json is
    written, whole, then `Stopped` comes before any figure; no temporary file is left."""
    request = StopRequest()
    asker = Asker(request, None, stop=True)
    with pytest.raises(Stopped, match="asked in the test"):
        run_demo(
            load_pattern("row"),
            task=TaskOptions(observers=[asker], stop=request),
            outputs=OutputOptions(out=tmp_path, figures=True),
        )
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]
    assert asker.handlers and request.phase is Phase.AT_ONCE


@pytest.mark.parametrize("signum", STOP_SIGNALS, ids=[s.name for s in STOP_SIGNALS])
def test_the_handler_does_what_the_phase_allows(signum: signal.Signals) -> None:
    """Ctrl-C, SIGTERM and SIGHUP alike: at once, KeyboardInterrupt; in the task loop, the
    first cancels and the second raises; where nothing may be cut, a stop is asked for and
    nothing is raised, however many come."""
    why = "interrupted" if signum is signal.SIGINT else f"{signum.name} received"
    at_once = StopSignals()
    with pytest.raises(KeyboardInterrupt, match=why):
        at_once.handle(signum, None)
    assert at_once.interrupted and at_once.received is signum

    task = StopSignals()
    task.request.phase = Phase.CANCELABLE
    task.handle(signum, None)
    assert task.request.cancel_event.is_set() and not task.request.stop_event.is_set()
    assert task.request.why == why
    with pytest.raises(KeyboardInterrupt):
        task.handle(signum, None)

    outputs = StopSignals()
    outputs.request.phase = Phase.SAFE_POINTS_ONLY
    for _ in range(3):
        outputs.handle(signum, None)
    assert outputs.request.stop_event.is_set()
    with pytest.raises(Stopped, match=why):
        outputs.request.check()


def test_the_handlers_are_put_back_as_they_were() -> None:
    """`installed` handles the three while inside, and leaves what was there before."""
    before = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    signals = StopSignals()
    with signals.installed():
        assert all(signal.getsignal(s) == signals.handle for s in STOP_SIGNALS)
    assert {s: signal.getsignal(s) for s in STOP_SIGNALS} == before


# the command's modules arrive here: a stop signal is sent to the process as they start to load
_SIGNAL_WHILE_LOADING = """
import os, signal, sys
from pickplace.cli.entry import entry

STOP = getattr(signal, sys.argv[1])

class SignalOnImport:
    def find_spec(self, name, path, target=None):
        if name == "pickplace.cli.main":
            os.kill(os.getpid(), STOP)
        return None

sys.meta_path.insert(0, SignalOnImport())
sys.argv = ["pickplace", "demo", "--no-figures", "--out", sys.argv[2]]
entry()
"""


@pytest.mark.parametrize("name", [s.name for s in STOP_SIGNALS])
def test_a_stop_signal_while_the_command_loads_ends_it_as_interrupted(
    name: str, tmp_path: Path
) -> None:
    """The handlers are in before numpy, Pinocchio and the commands load: a signal then is
    `pickplace: interrupted`, exit 130, nothing written (no traceback, no default death)."""
    import subprocess
    import sys

    out = tmp_path / "out"
    done = subprocess.run(
        [sys.executable, "-c", _SIGNAL_WHILE_LOADING, name, str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 130, done.stderr
    assert done.stderr == "pickplace: interrupted\n"
    assert not out.exists()
