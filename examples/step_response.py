"""A step of all six joints: the seed's Figs. 5-6 and their metrics, in a dozen lines.

    python examples/step_response.py [--duration 5] [--out out/step]

Prints rise time, overshoot and settling time per joint and writes joints.png.
"""

import argparse
from pathlib import Path

import numpy as np

from pickplace import ClosedLoop, simulate, step_metrics
from pickplace.model.loader import load_arm
from pickplace.output import prepare_dir, write_png
from pickplace.view.figures import joint_figure

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--duration", type=float, default=5.0, help="simulated seconds [s]")
parser.add_argument("--out", type=Path, default=Path("out/step"), help="output folder")
args = parser.parse_args()

arm = load_arm()  # the seed's crane arm, from the shipped robot description
start = arm.description.rest_q  # [rad] (6,)
target = np.array([0.5, 1.2, -1.2, 0.3, -0.3, 0.2])  # [rad] (6,), inside the joint limits

loop = ClosedLoop(arm.description, start)  # plant + 50 Hz computed-torque controller
log = simulate(loop, [target], hold=np.inf, timeout=args.duration)  # one sample per tick
metrics = step_metrics(log, tuple(j.name for j in arm.description.joints))

for j in metrics.joints:
    print(
        f"{j.joint}: rise {j.rise_time:.3f} s, overshoot {j.overshoot:.2f} %, "
        f"settled after {j.settling_time:.3f} s, peak |tau| {j.peak_torque:.1f} N m"
    )
print(f"end effector within the reach threshold after {metrics.reached_time:.2f} s")
path = write_png(prepare_dir(args.out) / "joints.png", joint_figure(log, title="Step response"))
print(f"wrote {path}")
