"""The `pickplace` command line: one subcommand per job, errors as one line and exit code 2."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

import numpy as np

from pickplace import __version__
from pickplace.arm import Arm
from pickplace.errors import ConfigError, PickPlaceError
from pickplace.reference import ReferenceKind

EXIT_OK = 0
EXIT_BAD_INPUT = 2


def _add_robot_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--robot",
        metavar="FILE",
        help="robot description TOML (default: the shipped seed arm, crane.toml)",
    )


def _load_arm(path: str | None) -> Arm:
    return Arm.default() if path is None else Arm.from_file(path)


def _limit(value: float) -> str:
    return "-" if not math.isfinite(value) else f"{value:+.4f}"


def cmd_arm(args: argparse.Namespace) -> int:
    """Print the DH table with limits, masses and the rest pose."""
    arm = _load_arm(args.robot)
    desc = arm.description
    print(f"robot {desc.name!r} from {desc.source}")
    print(
        f"control {desc.rate_hz:g} Hz, reach threshold {desc.reach_threshold * 100:g} cm, "
        f"payload {desc.payload_mass:g} kg"
    )
    header = (
        f"{'joint':<6}{'d [m]':>8}{'a [m]':>8}{'alpha [rad]':>13}{'lower':>10}{'upper':>10}"
        f"{'mass [kg]':>11}{'kp':>7}{'kd':>7}{'|tau| [Nm]':>12}"
    )
    print(header)
    print("-" * len(header))
    for j in desc.joints:
        print(
            f"{j.name:<6}{j.d:>8.3f}{j.a:>8.3f}{j.alpha:>13.4f}{_limit(j.lower):>10}"
            f"{_limit(j.upper):>10}{j.mass:>11.3f}{j.kp:>7.2f}{j.kd:>7.2f}{j.torque_limit:>12.1f}"
        )
    q = desc.rest_q
    x, y, z = arm.ee_position(q)
    print("rest q [rad] = " + ", ".join(f"{v:+.4f}" for v in q))
    print(f"rest end effector [m] = ({x:.4f}, {y:.4f}, {z:.4f})")
    return EXIT_OK


def cmd_urdf(args: argparse.Namespace) -> int:
    """Write the arm as URDF to standard output."""
    from pickplace.urdf import to_urdf

    sys.stdout.write(to_urdf(_load_arm(args.robot).description))
    return EXIT_OK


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
    return values


def _check_limits(arm: Arm, q: np.ndarray, option: str) -> None:
    for i, joint in enumerate(arm.description.joints):
        if not joint.lower <= q[i] <= joint.upper:
            raise ConfigError(
                f"{option}: {joint.name} = {q[i]:g} rad is outside its limits "
                f"[{joint.lower:.4f}, {joint.upper:.4f}]"
            )


def _positive(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def _non_negative(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text}")
    return value


def cmd_step(args: argparse.Namespace) -> int:
    """Simulate one step of all joints; write figures and metrics; print the metrics."""
    from pickplace.figures import joint_figure, torque_figure
    from pickplace.metrics import step_metrics
    from pickplace.output import prepare_dir, write_json, write_png
    from pickplace.plant import PlantOptions
    from pickplace.simulation import ClosedLoop, simulate

    arm = _load_arm(args.robot)
    desc = arm.description
    start = desc.rest_q.copy() if args.start is None else _joint_vector(args.start, "--from")
    target = _joint_vector(args.to, "--to")
    _check_limits(arm, start, "--from")
    _check_limits(arm, target, "--to")
    out = prepare_dir(args.out)
    options = PlantOptions(
        mass_scale=args.mass_scale,
        unknown_payload=args.unknown_payload,
        motor_time_constant=args.motor_lag,
    )
    loop = ClosedLoop(desc, start, plant_options=options)
    reference = ReferenceKind(args.reference)
    log = simulate(loop, [target], reference=reference, hold=math.inf, timeout=args.duration)
    metrics = step_metrics(log, tuple(j.name for j in desc.joints))

    title = f"{reference.value} reference, {desc.name}"
    write_png(out / "joints.png", joint_figure(log, title=f"Joint angles ({title})"))
    write_png(out / "torques.png", torque_figure(log, title=f"Joint torques ({title})"))
    document = {
        "robot": desc.source,
        "reference": reference.value,
        "from": start.tolist(),
        "to": target.tolist(),
        "duration_s": args.duration,
        **metrics.to_json(),
    }
    write_json(out / "step.json", document)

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
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="pickplace",
        description="Simulate and command a 6-DOF crane-like arm doing pick-and-place.",
    )
    parser.add_argument("--version", action="version", version=f"pickplace {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    arm = sub.add_parser("arm", help="print the DH table, limits, masses and rest pose")
    _add_robot_option(arm)
    arm.set_defaults(run=cmd_arm)

    urdf = sub.add_parser("urdf", help="write the arm as URDF to standard output")
    _add_robot_option(urdf)
    urdf.set_defaults(run=cmd_urdf)

    step = sub.add_parser(
        "step",
        help="simulate a step of all joints; write joints.png, torques.png, step.json",
    )
    _add_robot_option(step)
    step.add_argument(
        "--from",
        dest="start",
        metavar="Q1,...,Q6",
        help="start configuration [rad] (default: the rest pose)",
    )
    step.add_argument("--to", required=True, metavar="Q1,...,Q6", help="target [rad]")
    step.add_argument(
        "--reference",
        choices=[k.value for k in ReferenceKind],
        default=ReferenceKind.STEP.value,
        help="step: q* jumps to the target (the seed's); smooth: quintic, "
        "all joints arriving together (default: step)",
    )
    step.add_argument(
        "--duration",
        type=_positive,
        default=5.0,
        metavar="S",
        help="simulated seconds after the step (default: 5)",
    )
    step.add_argument("--out", default="out", metavar="DIR", help="output folder (default: out)")
    step.add_argument(
        "--mass-scale",
        type=_positive,
        default=1.0,
        metavar="S",
        help="plant masses = description's x S, unknown to the controller",
    )
    step.add_argument(
        "--unknown-payload",
        type=_non_negative,
        default=0.0,
        metavar="KG",
        help="mass at the ee that the controller does not know about",
    )
    step.add_argument(
        "--motor-lag",
        type=_non_negative,
        default=0.0,
        metavar="S",
        help="first-order motor torque time constant (default: 0, ideal)",
    )
    step.set_defaults(run=cmd_step)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: parse, run, and turn a `PickPlaceError` into one line and exit code 2."""
    args = build_parser().parse_args(argv)
    np.set_printoptions(precision=4, suppress=True)
    try:
        return args.run(args)
    except PickPlaceError as exc:
        print(f"pickplace: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("pickplace: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
