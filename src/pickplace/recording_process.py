"""The planner's end of `--record`: a pipe to the MCAP writer process (pickplace.mcap_writer).

Why a process: rosbags' writer, its ROS 2 type store and the file work cost more than the
15 % a recording may add to a run; in a second process, started first, they run beside the
simulation on another core. This side only queues the serialized messages (a fraction of a
microsecond each); a thread frames them into the writer's stdin. The writer has its own
session, so Ctrl-C reaches only the run, and it finishes the file when its stdin ends, which
happens on every way this process ends, a kill included: the file is complete, with what
arrived, whatever happens to the run.
"""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import IO

from pickplace import mcap_writer
from pickplace.errors import ConfigError

CLOSE_TIMEOUT = 60.0  # [s] wall: for the writer to finish the file after the run
_END = b""  # queue sentinel: no more messages


def check_record_path(path: Path) -> Path:
    """`path` if an MCAP file can be written there; ConfigError naming the problem if not."""
    if path.is_dir():
        raise ConfigError(f"--record {path}: is a folder, not a file")
    if not path.parent.is_dir():
        raise ConfigError(f"--record {path}: folder {path.parent} does not exist")
    return path


class WriterProcess:
    """The running writer of one MCAP file with these (name, ROS 2 type) topics.

    A context manager: leaving it ends the stream and waits for the finished file; a writer
    that failed is reported then as a ConfigError with its one-line reason.
    """

    def __init__(self, path: str | Path, topics: Sequence[tuple[str, str]]) -> None:
        self.path = check_record_path(Path(path))
        self._child = subprocess.Popen(
            [sys.executable, mcap_writer.__file__, str(self.path)],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            start_new_session=True,  # Ctrl-C is for the run; the writer ends with its stdin
        )
        assert self._child.stdin is not None
        self._stdin: IO[bytes] = self._child.stdin
        self._queue: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self._closed = False
        self._thread = threading.Thread(target=self._pump, name="mcap-feed", daemon=True)
        self._thread.start()
        self._frame(json.dumps({"topics": [list(t) for t in topics]}).encode())

    def _frame(self, payload: bytes) -> None:
        self._queue.put(mcap_writer.FRAME.pack(len(payload)) + payload)

    def write(self, index: int, ns: int, data: bytes) -> None:
        """Queue one message of topic `index` at log time `ns` [ns]; never blocks."""
        self._queue.put(
            mcap_writer.FRAME.pack(mcap_writer.RECORD.size + len(data))
            + mcap_writer.RECORD.pack(index, ns)
            + data
        )

    def _pump(self) -> None:
        try:
            while frame := self._queue.get():  # _END is the only empty one
                self._stdin.write(frame)
            self._stdin.close()
        except OSError:
            pass  # the writer died: close() reports its stderr

    def __enter__(self) -> WriterProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """End the stream and wait for the writer to finish the file; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(_END)
        self._thread.join(CLOSE_TIMEOUT)
        try:
            self._child.wait(CLOSE_TIMEOUT)
        except subprocess.TimeoutExpired:
            self._child.kill()
            self._child.wait()
            raise ConfigError(
                f"the MCAP writer did not finish {self.path} within {CLOSE_TIMEOUT:g} s"
            ) from None
        assert self._child.stderr is not None
        errors = self._child.stderr.read().decode("utf-8", "replace").strip().splitlines()
        self._child.stderr.close()
        if self._child.returncode != 0:
            why = errors[-1] if errors else f"exit code {self._child.returncode}"
            raise ConfigError(f"recording {self.path} failed: {why}")
