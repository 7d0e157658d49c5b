"""What the benchmark scripts share (they import it as a sibling module)."""

from __future__ import annotations

import time
from collections.abc import Callable


def timed(what: str, run: Callable[[], object]) -> object:
    """Run `run()`, print how long it took, and return its value."""
    t0 = time.perf_counter()
    value = run()
    print(f"  {what}: {time.perf_counter() - t0:.1f} s", flush=True)
    return value
