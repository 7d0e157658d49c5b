"""CLI subprocesses for the multi-process tests: output in files, waits with deadlines, and
every process ended when its test ends."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

START_TIMEOUT = 30.0  # [s] wall, for a subprocess to import and open its session


@dataclass
class Process:
    """A CLI subprocess with its output in files."""

    popen: subprocess.Popen
    stdout: Path
    stderr: Path

    def output(self) -> str:
        return self.stdout.read_text()

    def errors(self) -> str:
        return self.stderr.read_text()

    def wait_for_output(self, text: str, timeout: float = START_TIMEOUT) -> None:
        """Wait until `text` is on its stdout (fail at once if the process exits)."""
        deadline = time.monotonic() + timeout
        while text not in self.output():
            if self.popen.poll() is not None:
                pytest.fail(f"exited {self.popen.returncode}: {self.output()} {self.errors()}")
            assert time.monotonic() < deadline, f"no {text!r} within {timeout} s"
            # a bounded wait on the process itself between two reads of its output
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.popen.wait(timeout=0.05)


def as_from_a_terminal(then: Callable[[], None] | None = None) -> Callable[[], None]:
    """A child's preexec: Ctrl-C handled as a command started from a terminal would (then
    `then`, if given). A test run started in the background (`nohup`, `&`) has SIGINT
    ignored, every child inherits that, and Python then never turns it into
    KeyboardInterrupt: the tests of Ctrl-C would pass or fail by how pytest was started."""

    def preexec() -> None:
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        if then is not None:
            then()

    return preexec


@contextlib.contextmanager
def spawner(directory: Path) -> Iterator[Callable[..., Process]]:
    """start(name, *cli_args, preexec_fn=None) runs `python -m pickplace *cli_args`; all
    killed at exit."""
    started: list[Process] = []

    def start(name: str, *args: str, preexec_fn: Callable[[], None] | None = None) -> Process:
        out, err = directory / f"{name}.out", directory / f"{name}.err"
        with out.open("w") as stdout, err.open("w") as stderr:
            popen = subprocess.Popen(
                [sys.executable, "-m", "pickplace", *args],
                stdout=stdout,
                stderr=stderr,
                stdin=subprocess.DEVNULL,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
                # in the child before it runs (e.g. a file size limit)
                preexec_fn=as_from_a_terminal(preexec_fn),
            )
        process = Process(popen, out, err)
        started.append(process)
        return process

    try:
        yield start
    finally:
        for process in started:
            if process.popen.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(process.popen.pid, signal.SIGCONT)  # a stopped one cannot die
                process.popen.kill()
            process.popen.wait(timeout=10.0)


PICKPLACE = str(Path(sys.executable).parent / "pickplace")  # the installed command
CLI_DEADLINE = 60.0  # [s] wall: a hang (a FIFO, /dev/zero, rate_hz = 1e300) fails the test


def run_cli(
    *args: str,
    timeout: float = CLI_DEADLINE,
    cwd: Path | None = None,
    preexec_fn: Callable[[], None] | None = None,
) -> subprocess.CompletedProcess[str]:
    """The installed `pickplace` command run to completion (in `cwd`), with a deadline;
    `preexec_fn` runs in the child first (its output goes to pipes, which no file size
    limit set there touches)."""
    return subprocess.run(
        [PICKPLACE, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
        cwd=cwd,
        preexec_fn=preexec_fn,
    )
