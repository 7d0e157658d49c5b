"""`pickplace step`: one step of all joints, its metrics and figures."""

from __future__ import annotations

import argparse
import math

import numpy as np

from pickplace.cli import bounds
from pickplace.cli.options import (
    add_reference_option,
    add_robot_option,
)
from pickplace.errors import ConfigError, ExitCode
from pickplace.model.arm import Arm
from pickplace.model.loader import load_arm
from pickplace.model.reference_kind import ReferenceKind

MAX_ANGLE = 2 * math.pi  # [rad] what a joint vector on the command line may say


def _joint_vector(text: str, option: str) -> np.ndarray:
    """Six comma-separated finite angles [rad], or a ConfigError naming the option."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 6:
        raise ConfigError(f"{option} needs 6 comma-separated angles in rad, got {len(parts)}")
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        raise ConfigError(f"{option}: not a number in {text!r}") from None
    if not np.all(np.isfinite(values)):
        raise ConfigError(f"{option}: angles must be finite, got {text!r}")
    if np.any(np.abs(values) > MAX_ANGLE):
        # an unlimited joint too: beyond a turn either way the angle says nothing more, and
        # at 1e15 rad float resolution turns the step into another one
        raise ConfigError(f"{option}: angles must lie within +-2 pi rad, got {text!r}")
    return values


def _check_limits(arm: Arm, q: np.ndarray, option: str) -> None:
    for i, joint in enumerate(arm.description.joints):
        if not joint.lower <= q[i] <= joint.upper:
            # full precision: rounded, a value just outside would look inside
            raise ConfigError(
                f"{option}: {joint.name} = {float(q[i])!r} rad is outside its limits "
                f"[{joint.lower!r}, {joint.upper!r}]"
            )


def cmd_step(args: argparse.Namespace) -> int:
    """Simulate one step of all joints; write figures and metrics; print the metrics."""
    from pickplace.output import output_folder, png_bytes, write_atomic, write_json
    from pickplace.sim.closed_loop import ClosedLoop, simulate
    from pickplace.sim.metrics import step_metrics
    from pickplace.sim.plant import PlantOptions
    from pickplace.view.figures import joint_figure, torque_figure

    arm = load_arm(args.robot)
    desc = arm.description
    start = desc.rest_q.copy() if args.start is None else _joint_vector(args.start, "--from")
    target = _joint_vector(args.to, "--to")
    _check_limits(arm, start, "--from")
    _check_limits(arm, target, "--to")
    options = PlantOptions(
        mass_scale=args.mass_scale,
        unknown_payload=args.unknown_payload,
        motor_time_constant=args.motor_lag,
    )
    # made before the run, so a bad folder is refused at once; a step that fails (it
    # diverges, Ctrl-C) leaves no folder of its own behind
    with output_folder(args.out) as out:
        loop = ClosedLoop(desc, start, plant_options=options)
        reference = ReferenceKind(args.reference)
        log = simulate(loop, [target], reference=reference, hold=math.inf, timeout=args.duration)
        metrics = step_metrics(log, tuple(j.name for j in desc.joints))
        title = f"{reference.value} reference, {desc.name}"
        # every file drawn before the first is written: a failure while drawing writes none
        joints = png_bytes(joint_figure(log, title=f"Joint angles ({title})"))
        torques = png_bytes(torque_figure(log, title=f"Joint torques ({title})"))
        document = {
            "robot": desc.source,
            "reference": reference.value,
            "from": start.tolist(),
            "to": target.tolist(),
            "duration_s": args.duration,
            **metrics.to_json(),
        }
        write_atomic(out / "joints.png", joints)
        write_atomic(out / "torques.png", torques)
        write_json(out / "step.json", document)  # last: its presence means a complete step

    def show(value: float, fmt: str) -> str:
        return "-" if math.isnan(value) else format(value, fmt)

    print(
        f"{'joint':<6}{'start':>9}{'target':>9}{'rise [s]':>10}{'overshoot [%]':>15}"
        f"{'settle [s]':>12}{'peak |tau| [Nm]':>17}"
    )
    for j in metrics.joints:
        print(
            f"{j.joint:<6}{j.start:>9.4f}{j.target:>9.4f}{show(j.rise_time, '.3f'):>10}"
            f"{show(j.overshoot, '.2f'):>15}{show(j.settling_time, '.3f'):>12}"
            f"{j.peak_torque:>17.2f}"
        )
    print(
        f"reached (ee within {desc.reach_threshold * 100:g} cm): "
        + (f"{metrics.reached_time:.2f} s" if not math.isnan(metrics.reached_time) else "never")
    )
    print(f"wrote {out / 'joints.png'}, {out / 'torques.png'}, {out / 'step.json'}")
    return ExitCode.OK


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand(s) of this module."""
    step = sub.add_parser(
        "step",
        help="simulate a step of all joints; write joints.png, torques.png, step.json",
    )
    add_robot_option(step)
    step.add_argument(
        "--from",
        dest="start",
        metavar="Q1,...,Q6",
        help="start configuration [rad] (default: the rest pose)",
    )
    step.add_argument("--to", required=True, metavar="Q1,...,Q6", help="target [rad]")
    add_reference_option(step)
    step.add_argument(
        "--duration",
        type=bounds.number(bounds.DURATION),
        default=5.0,
        metavar="S",
        help=f"simulated seconds after the step, {bounds.DURATION.text()} (default: 5)",
    )
    step.add_argument("--out", default="out", metavar="DIR", help="output folder (default: out)")
    step.add_argument(
        "--mass-scale",
        type=bounds.number(bounds.MASS_SCALE),
        default=1.0,
        metavar="S",
        help="plant masses = description's x S, unknown to the controller, "
        f"{bounds.MASS_SCALE.text()} (default: 1)",
    )
    step.add_argument(
        "--unknown-payload",
        type=bounds.number(bounds.UNKNOWN_PAYLOAD),
        default=0.0,
        metavar="KG",
        help="mass at the ee that the controller does not know about, "
        f"{bounds.UNKNOWN_PAYLOAD.text()} (default: 0)",
    )
    step.add_argument(
        "--motor-lag",
        type=bounds.number(bounds.MOTOR_LAG),
        default=0.0,
        metavar="S",
        help=f"first-order motor torque time constant, {bounds.MOTOR_LAG.text()} "
        "(default: 0, ideal)",
    )
    step.set_defaults(run=cmd_step)
