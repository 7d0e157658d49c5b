"""SIGTERM and SIGHUP (a `kill`, a closed terminal) handled as Ctrl-C, and worker processes
that leave all three to their parent.

By default either signal ends a Python process on the spot: no `finally` runs, so worker
processes are left running and files half-made. Inside `terminate_as_interrupt()` they
raise `Terminated`, a KeyboardInterrupt, in the main thread instead, so whatever a command
does on Ctrl-C (stop its workers, close its files, `pickplace: interrupted`, exit 130) it
does on these too; `stop_on_termination` does so for a whole command. `HeldSignals` holds
all three for a while (from a task's end until its outputs are written), to take effect at
safe points.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

TERMINATION_SIGNALS = (signal.SIGTERM, signal.SIGHUP)
STOP_SIGNALS = (signal.SIGINT, *TERMINATION_SIGNALS)  # all that a user stops a command with


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP (a `kill`, a closed terminal): stop at once, as a second Ctrl-C.
    Its text is the signal's name."""


def raise_stop(signum: int, frame: object) -> None:
    """A stop signal's handler: KeyboardInterrupt for Ctrl-C, `Terminated` for the others.
    It stays the handler, so a second signal while the first unwinds raises again rather
    than killing the process (the default handler's way) half-way through its clean-up."""
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Terminated(signal.Signals(signum).name)


def stop_on_termination() -> None:
    """For the rest of the process, SIGTERM and SIGHUP raise as Ctrl-C does (`raise_stop`):
    a command's clean-up runs (its workers stopped, no half-made file, no folder of its own
    left) and it ends as interrupted. Off the main thread nothing changes."""
    if threading.current_thread() is threading.main_thread():
        for signum in TERMINATION_SIGNALS:
            signal.signal(signum, raise_stop)


class HeldSignals:
    """From the end of the task until its outputs are written, Ctrl-C, SIGTERM and SIGHUP
    are held rather than lost to, or losing, the report of a task that ran: `check` (at a
    safe point, between two files) and `release` raise the first one held (KeyboardInterrupt,
    or `Terminated`). Raised from a handler, it could land anywhere, even in a `__del__`,
    which swallows it. Only the main thread can set handlers: elsewhere it does nothing."""

    def __init__(self) -> None:
        self._previous: dict[int, Any] = {}
        self._held: int | None = None

    def hold(self) -> None:
        """Hold the signals from now (the task loop has ended)."""
        if threading.current_thread() is threading.main_thread() and not self._previous:
            self._previous = {s: signal.signal(s, self._keep) for s in STOP_SIGNALS}

    def _keep(self, signum: int, frame: object) -> None:
        self._held = self._held or signum

    def check(self) -> None:
        """Raise the signal held, if any (the handlers keep holding)."""
        held, self._held = self._held, None
        if held is not None:
            raise_stop(held, None)

    def restore(self) -> None:
        """Put back the handlers there were before `hold` (a signal held is dropped)."""
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous = {}

    def release(self) -> None:
        """`restore`, then raise the signal held, if any."""
        held = self._held
        self.restore()
        self._held = held
        self.check()


@contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """While inside, SIGTERM and SIGHUP raise `Terminated` as Ctrl-C raises
    KeyboardInterrupt (`raise_stop`), so a file being written is cleaned up and workers are
    stopped rather than left by the default handler's exit; the handlers before are put
    back on leaving. Off the main thread (where no handler can be set) nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, raise_stop) for s in TERMINATION_SIGNALS}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@contextmanager
def stop_signals_held() -> Iterator[None]:
    """While inside, this thread holds back (blocks) Ctrl-C, SIGTERM and SIGHUP; what
    arrives meanwhile is delivered on leaving.

    Processes started meanwhile inherit them blocked, so none dies of one that reaches the
    whole process group (a terminal's hang-up) before it has set handlers of its own: the
    worker processes of a pool, and multiprocessing's resource tracker, which ignores
    Ctrl-C and SIGTERM but not SIGHUP (killed by one, it is started again with warnings
    and tracebacks on stderr).
    """
    if not hasattr(signal, "pthread_sigmask"):  # not POSIX: nothing to hold back
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def ignore_stop_signals() -> None:
    """Ignore Ctrl-C, SIGTERM and SIGHUP in this process from now on (and let them through
    again, if a parent held them back): for a worker whose parent stops it itself, and
    for a command that has stopped and only exits now. Main thread only."""
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
