"""Where a sweep's chunks of runs are computed: this process, a local process pool, or an
existing Dask distributed cluster (`--scheduler tcp://HOST:PORT`, extra `pickplace[cluster]`).

Every backend runs the same `run_chunk` on the same chunks; rows carry their run index and
are sorted afterwards, so the order in which chunks finish never shows in the results.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from pickplace.comm.endpoint import check_scheduler
from pickplace.errors import ConfigError, PickPlaceError
from pickplace.stop_request import STOP_SIGNALS
from pickplace.sweep.runs import Progress, SweepConfig, run_chunk

Rows = list[dict[str, Any]]


class SweepFailedError(PickPlaceError):
    """The sweep could not finish: a worker process died or the cluster failed."""


DASK_CONNECT_TIMEOUT = 10.0  # [s] wall to reach the scheduler


def serial(config: SweepConfig, chunks: list[tuple[int, ...]], progress: Progress) -> Rows:
    """Every chunk in this process, in order."""
    rows: Rows = []
    for chunk in chunks:
        rows += run_chunk(config, chunk)
        progress(len(chunk))
    return rows


class ProcessPool:
    """A local pool of `jobs` worker processes (spawned: no state shared with this one)."""

    def __init__(self, jobs: int) -> None:
        if jobs < 1:
            raise ConfigError(f"--jobs must be >= 1, got {jobs}")
        self.jobs = jobs

    def __call__(
        self, config: SweepConfig, chunks: list[tuple[int, ...]], progress: Progress
    ) -> Rows:
        if self.jobs == 1:
            return serial(config, chunks, progress)
        rows: Rows = []
        context = multiprocessing.get_context("spawn")
        pool: concurrent.futures.ProcessPoolExecutor | None = None
        try:
            # the pool starts its resource tracker and its workers here, with the signals a
            # user stops a sweep with held back until the workers ignore them (an interrupt
            # meanwhile comes on leaving, and stops them below)
            with _stop_signals_blocked():
                pool = concurrent.futures.ProcessPoolExecutor(
                    self.jobs, mp_context=context, initializer=_leave_stop_signals_to_parent
                )
                futures = {pool.submit(run_chunk, config, chunk): chunk for chunk in chunks}
            for future in concurrent.futures.as_completed(futures):
                rows += future.result()
                progress(len(futures[future]))
        except concurrent.futures.process.BrokenProcessPool as exc:
            raise SweepFailedError(f"a worker process died: {exc}") from None
        except BaseException:  # Ctrl-C, a kill, or anything else: stop now, not after the chunks
            if pool is not None:
                _stop(pool)
            raise
        pool.shutdown()
        return rows


class DaskCluster:
    """An existing Dask distributed scheduler at `address` (tcp:// or tls://HOST:PORT)."""

    def __init__(self, address: str) -> None:
        self.address = check_scheduler(address)

    def __call__(
        self, config: SweepConfig, chunks: list[tuple[int, ...]], progress: Progress
    ) -> Rows:
        try:
            from distributed import Client, as_completed
        except ImportError:
            raise ConfigError(
                "--scheduler needs Dask distributed: pip install 'pickplace[cluster]'"
            ) from None
        try:
            client = Client(self.address, timeout=DASK_CONNECT_TIMEOUT)
        except OSError as exc:
            raise ConfigError(f"cannot reach the Dask scheduler {self.address}: {exc}") from None
        rows: Rows = []
        with client:
            # pure=False: a chunk is computed once per sweep, never served from a cache
            futures = [client.submit(run_chunk, config, chunk, pure=False) for chunk in chunks]
            sizes = {future.key: len(chunk) for future, chunk in zip(futures, chunks, strict=True)}
            try:
                for future in as_completed(futures):
                    rows += future.result()
                    progress(sizes[future.key])
            except PickPlaceError:
                raise  # a run's own error (e.g. a jitter no draw satisfies): one clear line
            except Exception as exc:  # lost scheduler or workers, a cancelled chunk
                raise SweepFailedError(
                    f"the Dask cluster at {self.address} failed: {type(exc).__name__}: {exc}"
                ) from None
        return rows


def _stop(pool: concurrent.futures.ProcessPoolExecutor) -> None:
    """End the pool's workers now, mid-chunk, and wait for them to be gone.

    The executor has no public way to stop a running chunk. The workers ignore Ctrl-C,
    SIGTERM and SIGHUP (the parent's to handle, also when they reach the whole process
    group: a terminal's Ctrl-C or hang-up, a service manager's stop), so SIGKILL it is;
    they hold nothing that needs closing."""
    workers = list((getattr(pool, "_processes", None) or {}).values())
    for process in workers:
        process.kill()
    pool.shutdown(wait=True, cancel_futures=True)


@contextmanager
def _stop_signals_blocked() -> Iterator[None]:
    """While inside, this thread holds back (blocks) the stop signals; what arrives meanwhile
    is delivered on leaving, to whatever handler the caller has (none is set here).

    The processes the pool starts meanwhile are born with them blocked, so none dies of one
    that reaches the whole process group (a terminal's hang-up) before it has set its own
    dispositions: the workers, and multiprocessing's resource tracker, which ignores Ctrl-C
    and SIGTERM but not SIGHUP (killed by one, it is started again with warnings and
    tracebacks on stderr). Only this, a mask and not a handler, touches the caller's
    process, and only for the pool's start.
    """
    if not hasattr(signal, "pthread_sigmask"):  # not POSIX: nothing to hold back
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _leave_stop_signals_to_parent() -> None:
    """A worker's first act: ignore the stop signals, then let them through again. The
    parent stops its workers itself (`_stop`), also when a signal reaches the whole group;
    a worker that died of one would break the pool and print a traceback. This is the
    worker's own process, which the sweep started: the caller's handlers are not touched.
    Since no signal ends it, it watches its parent, and exits once the parent is gone."""
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
    parent = os.getppid()
    threading.Thread(target=_exit_when_orphaned, args=(parent,), daemon=True).start()


PARENT_CHECK = 0.5  # [s] wall between a worker's looks at its parent


def _exit_when_orphaned(parent: int) -> None:
    """End this worker once its parent has died (killed outright, SIGKILL: nobody stops
    the pool then): it is handed to another parent, and `getppid` changes. Polled, since a
    process gets no event of its parent's death on every platform."""
    while os.getppid() == parent:
        time.sleep(PARENT_CHECK)
    os._exit(1)
