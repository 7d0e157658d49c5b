"""What the benchmark scripts share (they import it as a sibling module)."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable


def timed(what: str, run: Callable[[], object]) -> object:
    """Run `run()`, print how long it took, and return its value."""
    t0 = time.perf_counter()
    value = run()
    print(f"  {what}: {time.perf_counter() - t0:.1f} s", flush=True)
    return value


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bound to port 0, then closed)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]
