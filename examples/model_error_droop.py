"""Model error: the plant carries a mass the controller does not know, and the arm droops.

    python examples/model_error_droop.py [--payload 0.5] [--duration 4]

The seed's controller has no integral action, so an unknown payload m at the end effector
leaves a steady error e with Kp e = M(q)^-1 (G_true(q) - G_model(q)) on each joint. This
script measures the droop and compares it with that prediction.
"""

import argparse

import numpy as np

from pickplace import Arm, ClosedLoop, PlantOptions, simulate
from pickplace.model.loader import load_arm

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--payload", type=float, default=0.5, help="unknown payload [kg]")
parser.add_argument("--duration", type=float, default=4.0, help="simulated seconds [s]")
args = parser.parse_args()

arm = load_arm()
target = np.array([0.0, 1.0, -1.2, 0.0, 0.0, 0.0])  # [rad] an outstretched pose: large lever arm
options = PlantOptions(
    unknown_payload=args.payload
)  # the plant's truth, hidden from the controller
loop = ClosedLoop(arm.description, target, plant_options=options)
log = simulate(loop, [target], hold=np.inf, timeout=args.duration)
droop = log.q[-1] - target  # [rad] (6,) steady-state error after settling

# The prediction: the controller commands M_model Phi + G_model, the plant needs G_true at rest,
# so M_true qdd = M_model Kp e - (G_true - G_model) = 0 at steady state.
truth = Arm(arm.description)
truth.set_payload(args.payload)
gravity_error = truth.gravity(log.q[-1]) - arm.gravity(log.q[-1])  # [N m] (6,)
kp = np.array([j.kp for j in arm.description.joints])  # [1/s^2] (6,)
predicted = -np.linalg.solve(arm.mass_matrix(log.q[-1]), gravity_error) / kp  # [rad] (6,)

print(f"unknown payload {args.payload:g} kg")
for i in range(6):
    print(f"  joint {i + 1}: droop {droop[i]:+.5f} rad, predicted {predicted[i]:+.5f} rad")
ee_error = np.linalg.norm(arm.ee_position(log.q[-1]) - arm.ee_position(target))
print(f"  end effector {ee_error * 1000:.1f} mm from its target")
