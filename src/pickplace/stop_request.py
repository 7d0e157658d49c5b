"""How a caller asks a run to end early, from any thread, without the library touching
signal handlers.

A run (`run_demo`, the robot's loop) reads a `StopRequest` at its safe points: the task
loop's step, the gap between two output files. Whoever asks (a live view's Cancel button,
the command line's signal handler, a program of one's own) sets it. The run also says, in
`phase`, how the code running now may be stopped: a caller that can raise into the main
thread (the command line, on a second Ctrl-C) reads it first, so nothing is raised into
code that must not be cut (an exception raised inside a `__del__` is swallowed; one that
lands as a figure is being drawn breaks matplotlib's state).
"""

from __future__ import annotations

import signal
import threading
from enum import Enum

# all that a user stops a command with: Ctrl-C, `kill`, a closed terminal
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Phase(Enum):
    """How the code that runs now may be stopped by whoever holds its `StopRequest`."""

    AT_ONCE = "at once"  # an exception (KeyboardInterrupt) may land anywhere: the default
    CANCELABLE = "cancelable"  # a first request cancels at the next step; a later one may raise
    SAFE_POINTS_ONLY = "safe points only"  # raise nothing in: it checks `stop` between steps


class Stopped(KeyboardInterrupt):
    """Raised by a run at a safe point because a stop was requested; its text says why.
    A KeyboardInterrupt, so that what a caller does on Ctrl-C it does on this."""


class StopRequest:
    """A request to end a run early: `request_cancel` (the task sets any held brick down,
    rests and reports; the outputs are still written) or `request_stop` (the run ends at
    its next safe point: the task at once, the outputs between two files). Made from any
    thread; the run reads `cancel_event` and `stop_event`, and says `why` when it sees one
    (e.g. "interrupted", "SIGTERM received")."""

    def __init__(self) -> None:
        self.cancel_event = threading.Event()
        self.stop_event = threading.Event()
        self.why = ""
        # set by the run with plain attribute stores: a signal handler runs between two
        # bytecodes of the main thread, so it sees the phase before or after, never between
        self.phase = Phase.AT_ONCE

    def request_cancel(self, why: str) -> None:
        """Ask the task to cancel at its next step (set down, rest, report)."""
        self.why = self.why or why
        self.cancel_event.set()

    def request_stop(self, why: str) -> None:
        """Ask the run to end at its next safe point (the task at once, the outputs between
        two files); a stop is also a cancel."""
        self.why = self.why or why
        self.cancel_event.set()
        self.stop_event.set()

    def check(self) -> None:
        """At a safe point: raise `Stopped` if a stop was requested."""
        if self.stop_event.is_set():
            raise Stopped(self.why or "stopped")
