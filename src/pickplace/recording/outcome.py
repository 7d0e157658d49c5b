"""What became of a run's MCAP recording: which file holds it, whether that file is finished,
up to when it holds the run, and what failed (a write on a full disk, the final rename).

A recording that fails once the run has started is a fault of the run, not bad input: the
run goes on unrecorded, and its report says this (report.json's `recording`, exit code 1).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class RecordingOutcome:
    """One `--record` file after (or while) the run: see the module docstring."""

    path: str  # the file asked for (--record)
    # the file that holds the recording: `path`, or the partial file beside an existing
    # `path` when the run could not finish it or rename it; "" when no file holds it (none
    # was written, or it was removed or replaced during the run)
    file: str
    finished: bool  # summary, footer and end magic written: replay reads it whole
    recorded_until_s: float | None  # [s] simulated, its last message read whole; None: none
    error: str  # what failed, e.g. "cannot write run.mcap: File too large"; "" if nothing
    failed_at_s: float | None = None  # [s] simulated time of the failure; None if none

    @property
    def failed(self) -> bool:
        """True if a write or the rename failed: the recording is not all that was asked."""
        return bool(self.error)

    def held(self) -> str:
        """Where the data is and in what state, as a clause: "run.mcap is finished: it
        holds the whole recording, to t = 25.46 s" or "run.mcap is partial: ...\""""
        until = self.recorded_until_s
        if not self.file:
            return "no file holds it"
        if self.finished:
            to = "" if until is None else f", to t = {until:.2f} s"
            return f"{self.file} is finished: it holds the whole recording{to}"
        if until is None:
            return f"{self.file} is partial and holds no complete chunk (nothing to replay)"
        return (
            f"{self.file} is partial: it holds the run to t = {until:.2f} s (its last complete "
            "chunk) and replays that far"
        )

    def line(self) -> str:
        """One line: what failed and where the data is (the run's stderr line)."""
        when = "" if self.failed_at_s is None else f" at t = {self.failed_at_s:.2f} s"
        line = f"recording failed{when}: {self.error}; {self.held()}"
        if self.file != self.path and not self.finished:
            line += f"; {self.path} was not touched"
        return line

    def to_json(self) -> dict[str, Any]:
        """report.json's `recording`."""
        return {
            "path": self.path,
            "file": self.file,
            "finished": self.finished,
            "recorded_until_s": self.recorded_until_s,
            "error": self.error,
            "failed_at_s": self.failed_at_s,
        }
