"""The command line's one way of handling Ctrl-C, SIGTERM and SIGHUP.

Only the `pickplace` command installs signal handlers: the library takes a `StopRequest`
and never does. By default a Python process dies of SIGTERM or SIGHUP on the spot (no
`finally` runs: workers left running, files half-made); here all three take the same path
as Ctrl-C. What a signal does depends on the `phase` the run has declared on the request:

- AT_ONCE (set-up, and every command but `demo` and `robot`): KeyboardInterrupt now; the
  command's clean-up runs and it ends `pickplace: interrupted`, exit 130;
- CANCELABLE (the demo's task loop): the first asks the task to cancel (set down, rest);
  a second raises KeyboardInterrupt, which the loop takes as "stop now";
- SAFE_POINTS_ONLY (the demo's report and outputs, the robot's loop): a stop is requested
  and nothing is raised; the run ends at its next safe point.

A handler stays installed until the command returns, so a second signal while the first
unwinds raises again (or is noted) rather than killing the process half-way through its
clean-up; once the command is done, `ignore_stop_signals` keeps its exit whole.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from pickplace.stop_request import STOP_SIGNALS, Phase, StopRequest


class StopSignals:
    """The handler of the stop signals for one command, and the `StopRequest` it sets."""

    def __init__(self) -> None:
        self.request = StopRequest()
        self.received: signal.Signals | None = None  # the first stop signal, if any

    @property
    def interrupted(self) -> bool:
        """Whether a stop signal came (the command then ends with exit 130)."""
        return self.received is not None

    def handle(self, signum: int, frame: object) -> None:
        """What a stop signal does, by the run's declared phase (see the module)."""
        received = signal.Signals(signum)
        self.received = self.received or received
        why = "interrupted" if received is signal.SIGINT else f"{received.name} received"
        request = self.request
        if request.phase is Phase.SAFE_POINTS_ONLY:
            request.request_stop(why)
        elif request.phase is Phase.CANCELABLE and not request.cancel_event.is_set():
            request.request_cancel(why)
        else:
            raise KeyboardInterrupt(why)

    def install(self) -> dict[int, Any]:
        """Handle the stop signals from now on; the handlers there were before. Off the main
        thread (where no handler can be set) nothing changes."""
        if threading.current_thread() is not threading.main_thread():
            return {}
        return {s: signal.signal(s, self.handle) for s in STOP_SIGNALS}

    @contextmanager
    def installed(self) -> Iterator[StopSignals]:
        """While inside, this handles the stop signals; the handlers before are put back on
        leaving."""
        previous = self.install()
        try:
            yield self
        finally:
            for signum, handler in previous.items():
                if handler is not None:  # (None: set outside Python, which cannot be put back)
                    signal.signal(signum, handler)


def ignore_stop_signals() -> None:
    """Ignore the stop signals from now on: for a command that has ended and only exits now,
    where one more would cut its exit short. Main thread only."""
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
