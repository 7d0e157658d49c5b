"""Model error that defeats the seed's controller, and the robust controller that survives it.

    python examples/robust_under_model_error.py [--mass-scale 1.2] [--payload 0.5]

Each controller runs the `row` task once on a direct, bus-free port (the same task runner,
motion logic and robot as `pickplace demo`, without a bus) with a plant heavier than the
controller's model and an unknown payload at the end effector.
"""

import argparse

from pickplace import (
    ControllerKind,
    PlantOptions,
    RunSpec,
    load_arm,
    load_pattern,
    run_direct,
)

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--mass-scale", type=float, default=1.2, help="plant masses x this")
parser.add_argument("--payload", type=float, default=0.5, help="unknown payload [kg]")
args = parser.parse_args()

arm = load_arm()  # the seed arm
pattern = load_pattern("row", arm)
plant = PlantOptions(mass_scale=args.mass_scale, unknown_payload=args.payload)
for controller in (ControllerKind.SEED, ControllerKind.ROBUST):
    report = run_direct(RunSpec(pattern, arm.description, plant, controller))
    placed = sum(b.status.value == "placed" for b in report.bricks)
    print(
        f"{controller.value:>6}: {placed} of {len(report.bricks)} bricks placed, "
        f"task {report.task_time_s:.1f} s simulated, exit code {int(report.exit_code)}"
    )
