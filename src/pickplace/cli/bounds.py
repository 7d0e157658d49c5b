"""Bounds of every numeric command-line flag, checked by argparse when the flag is parsed.

A value outside its bound is a usage error (one line, exit 2) before anything runs. The
bounds are wide: they exist so that 1e-300 or 1e300 never reaches a sleep, a Zenoh timeout or
a simulation, where such values overflow, hang or exhaust memory. Each says why below.
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable
from dataclasses import dataclass

from pickplace.comm.endpoint import EndpointRole, check_endpoint, check_scheduler
from pickplace.comm.messages import MAX_TEXT
from pickplace.errors import ConfigError


@dataclass(frozen=True)
class Bound:
    """Allowed values [low, high] of a flag, (low, high] when `low_open`."""

    low: float
    high: float
    unit: str
    low_open: bool = False

    def text(self) -> str:
        """The bound as help text shows it, e.g. `0.1 to 1000` or `> 0 and <= 600 s`."""
        unit = f" {self.unit}" if self.unit else ""
        low, high = _shown(self.low), _shown(self.high)
        if self.low_open:
            return f"> {low} and <= {high}{unit}"
        return f"{low} to {high}{unit}"

    def contains(self, value: float) -> bool:
        """True for a finite value inside the bound."""
        if not math.isfinite(value):
            return False
        above = value > self.low if self.low_open else value >= self.low
        return above and value <= self.high


def _shown(value: float) -> str:
    """An integer bound in full (2**63 - 1 is not 9.22337e+18), a float one as %g."""
    return str(value) if isinstance(value, int) else f"{value:g}"


# [s] simulated: a step run or a single move longer than 10 min only fills memory (the log
# keeps every tick) and no goal needs it.
DURATION = Bound(0.0, 600.0, "s", low_open=True)
# the plant's masses relative to the controller's model: beyond 100x either way it is not
# model error any more (and 0.1 already makes the seed's loop diverge, which is reported).
MASS_SCALE = Bound(0.01, 100.0, "")
UNKNOWN_PAYLOAD = Bound(0.0, 100.0, "kg")  # the description's payload range
MOTOR_LAG = Bound(0.0, 1.0, "s")  # a motor's torque time constant is milliseconds, not seconds
# simulated / wall time. At 0.1 and the slowest control rate (10 Hz) a tick still comes every
# second, inside the clients' 2 s liveness timeout; 1000x is far beyond what the loop runs
# (about 300x), so above it nothing changes.
SPEED = Bound(0.1, 1000.0, "x real time")
POSITION = Bound(-10.0, 10.0, "m")  # twice the longest link allowed, beyond any reach
YAW = Bound(-2 * math.pi, 2 * math.pi, "rad")  # one turn either way
TOLERANCE = Bound(1e-4, 1.0, "m")  # 0.1 mm (finer than any arm repeats) to a metre
# [s] wall: waits longer than an hour are a typo; Zenoh and threading refuse absurd ones
WAIT = Bound(0.0, 3600.0, "s", low_open=True)
VIEW_FOR = Bound(0.0, 86400.0, "s")  # [s] wall: serving the view after the task, at most a day
RECONNECT = Bound(0.0, 600.0, "s")  # [s] wall: 10 min covers a robot's reboot
RETRIES = Bound(0, 100, "")  # each retry re-runs a phase; 100 is already hours of motion
RUNS = Bound(1, 100_000, "")  # a sweep keeps every run's row in memory: ~100 MB at most
JOBS = Bound(1, 256, "")  # worker processes on this machine
CHUNK = Bound(1, 1000, "")  # runs a worker takes at once
SEED = Bound(0, 2**63 - 1, "")  # numpy's seed range, non-negative
PORT = Bound(1, 65535, "")  # a TCP port to listen on
DAYS = Bound(1, 3650, "days")  # a certificate's validity: ten years is a typo more than a plan
REASON_CHARS = MAX_TEXT  # the longest string a message carries


def number(bound: Bound) -> Callable[[str], float]:
    """An argparse `type` that reads a float inside `bound`."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text[:40]!r}") from None
        if not bound.contains(value):
            raise argparse.ArgumentTypeError(f"must be {bound.text()}, got {text[:40]}")
        return value

    parse.__name__ = "number"
    return parse


_INTEGER = re.compile(r"[+-]?[0-9]+")
MAX_DIGITS = 100  # past every bound here (2**63 has 19 digits); more are not even converted


def integer(bound: Bound) -> Callable[[str], int]:
    """An argparse `type` that reads an integer inside `bound`.

    A number too large for the bound is out of range, however many digits it has; only
    text that is not a whole number at all is "not an integer".
    """

    def parse(text: str) -> int:
        digits = text.strip()
        if not _INTEGER.fullmatch(digits):
            raise argparse.ArgumentTypeError(f"not an integer: {text[:40]!r}")
        shown = digits if len(digits) <= 40 else f"{digits[:20]}... ({len(digits)} digits)"
        if len(digits.lstrip("+-").lstrip("0")) > MAX_DIGITS:
            raise argparse.ArgumentTypeError(f"must be {bound.text()}, got {shown}")
        value = int(digits)
        if not bound.contains(value):
            raise argparse.ArgumentTypeError(f"must be {bound.text()}, got {shown}")
        return value

    parse.__name__ = "integer"
    return parse


def reason(text: str) -> str:
    """An argparse `type` for a note that travels in a message: at most REASON_CHARS."""
    if len(text) > REASON_CHARS:
        raise argparse.ArgumentTypeError(
            f"at most {REASON_CHARS} characters (one message field), got {len(text)}"
        )
    return text


def _endpoint(role: EndpointRole) -> Callable[[str], str]:
    def parse(text: str) -> str:
        try:
            return check_endpoint(text, role)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = "endpoint"
    return parse


listen_endpoint = _endpoint(EndpointRole.LISTEN)
connect_endpoint = _endpoint(EndpointRole.CONNECT)


def scheduler(text: str) -> str:
    """An argparse `type` for `sweep --scheduler`: tcp:// or tls://HOST:PORT, port 1-65535."""
    try:
        return check_scheduler(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
