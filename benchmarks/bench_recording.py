"""What `--record` costs: `pickplace demo --pattern row --no-figures` with and without it.

Run it with `.venv/bin/python benchmarks/bench_recording.py` (about 30 s). The whole command
runs in a fresh interpreter each time (start-up and imports included), alternating between
plain and recorded runs so that a change in the machine's load hits both alike; one untimed
warm-up of each first. It prints the wall time of each, the medians, their ratio, and the
CPU seconds (user + system) of each. Target: median recorded / median plain <= 1.15, PASS
or FAIL.
Every recorded run's file is checked to be a finished MCAP file (its footer magic).
"""

from __future__ import annotations

import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPEATS = 9  # timed runs of each kind, alternating
TARGET = 1.15  # recorded / plain, medians of the wall time
TIMEOUT = 60.0  # [s] wall per run
MCAP_MAGIC = b"\x89MCAP0\r\n"


def run(out: Path, record: Path | None) -> tuple[float, float]:
    """(wall [s], CPU [s]) of one demo run."""
    argv = [sys.executable, "-m", "pickplace", "demo", "--pattern", "row", "--no-figures"]
    argv += ["--out", str(out)] + (["--record", str(record)] if record else [])
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True, timeout=TIMEOUT)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} exited {done.returncode}:\n{done.stderr}")
    if record is not None and not record.read_bytes().endswith(MCAP_MAGIC):
        raise RuntimeError(f"{record} is not a finished MCAP file")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> int:
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"bench_recording: {os.cpu_count()} CPUs, load average {load}", flush=True)
    plain: list[tuple[float, float]] = []
    recorded: list[tuple[float, float]] = []
    with tempfile.TemporaryDirectory(prefix="bench_recording-") as tmp:
        root = Path(tmp)
        run(root / "warm-plain", None)
        run(root / "warm-rec", root / "warm.mcap")
        for i in range(REPEATS):
            plain.append(run(root / f"plain-{i}", None))
            recorded.append(run(root / f"rec-{i}", root / f"rec-{i}.mcap"))
        size = (root / "rec-0.mcap").stat().st_size
    wall_plain = statistics.median(w for w, _ in plain)
    wall_rec = statistics.median(w for w, _ in recorded)
    cpu_plain = statistics.median(c for _, c in plain)
    cpu_rec = statistics.median(c for _, c in recorded)
    ratio = wall_rec / wall_plain
    print(f"  plain    wall: {', '.join(f'{w:.3f}' for w, _ in plain)} s")
    print(f"  --record wall: {', '.join(f'{w:.3f}' for w, _ in recorded)} s")
    print(f"  median wall: plain {wall_plain:.3f} s, --record {wall_rec:.3f} s")
    print(f"  median CPU: plain {cpu_plain:.3f} s, --record {cpu_rec:.3f} s")
    print(f"  recording size {size / 1e6:.2f} MB")
    verdict = "PASS" if ratio <= TARGET else "FAIL"
    print(f"  wall ratio --record / plain: {ratio:.3f} (target <= {TARGET}): {verdict}")
    return 0 if verdict == "PASS" else 1


if __name__ == "__main__":
    sys.exit(main())
