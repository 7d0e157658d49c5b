"""A pattern of your own, run through the whole task with `run_demo`, and its report read.

    python examples/custom_pattern.py [--out out/custom]

Two bricks are stacked into a little tower. The report says how each brick ended and how
far from its goal; with --out, report.json and the four figures are written there too.
"""

import argparse
from pathlib import Path

from pickplace import BrickStatus, OutputOptions, run_demo
from pickplace.task.pattern import parse_pattern

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", type=Path, default=None, help="also write the outputs here")
args = parser.parse_args()

pattern = parse_pattern(  # the same fields as a pattern TOML file
    {
        "name": "two-high",
        "brick_size": 0.05,  # [m] cube edge
        "brick": [  # from / to: brick centre [x, y, z] [m] and yaw [rad] in the base frame
            {"name": "bottom", "from": [0.32, -0.20, 0.025, 0.3], "to": [0.38, 0.15, 0.025, 0.0]},
            {"name": "top", "from": [0.42, -0.15, 0.025, 0.0], "to": [0.38, 0.15, 0.075, 0.0]},
        ],
    }
)
report = run_demo(pattern, outputs=OutputOptions(out=args.out))  # in process, deterministic

print(f"{report.pattern}: {report.task_time_s:.2f} s simulated, exit code {report.exit_code}")
for brick in report.bricks:
    error = f"{brick.placement_error_m * 1000:.1f} mm" if brick.placement_error_m else "-"
    print(f"  {brick.name:<7} {brick.status.value:<7} error {error}  attempts {brick.attempts}")
assert all(b.status is BrickStatus.PLACED for b in report.bricks), report.summary()
print("transitions:", " -> ".join(t.target.label for t in report.transitions))
