"""The `pickplace` command line: one subcommand per job, errors as one line and exit code 2."""

from __future__ import annotations

import argparse
import math
import re
import sys
from collections.abc import Sequence
from typing import NoReturn

import numpy as np

from pickplace import __version__
from pickplace.arm import Arm
from pickplace.errors import ConfigError, PickPlaceError, RobotInUseError
from pickplace.reference import ReferenceKind

EXIT_OK = 0
EXIT_BAD_INPUT = 2
MAX_STEP_DURATION = 600.0  # [s] simulated: longer step runs only fill memory


def _add_robot_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--robot",
        metavar="FILE",
        help="robot description TOML (default: the shipped seed arm, crane.toml)",
    )


def _add_reference_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--reference",
        choices=[k.value for k in ReferenceKind],
        default=ReferenceKind.STEP.value,
        help="step: q* jumps to the target (the seed's); smooth: quintic, all joints "
        "arriving together (default: step)",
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
    if args.duration > MAX_STEP_DURATION:
        raise ConfigError(f"--duration is at most {MAX_STEP_DURATION:g} s, got {args.duration:g}")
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


def _add_bus_options(parser: argparse.ArgumentParser, title: str = "", client: bool = True) -> None:
    from pickplace.cli_security import add_tls_options

    group = parser.add_argument_group(
        title or "network (Zenoh; without these, everything runs in process)"
    )
    group.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)",
    )
    group.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint of a peer, e.g. tcp/HOST:7447 (repeatable)",
    )
    group.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="Zenoh JSON5 config file for everything else (TLS, ...)",
    )
    group.add_argument(
        "--multicast", action="store_true", help="enable Zenoh multicast scouting (off by default)"
    )
    group.add_argument(
        "--name",
        default="crane",
        help="robot name in the key expressions pickplace/<name>/... (default: crane)",
    )
    add_tls_options(group, client)


def _networked(args: argparse.Namespace) -> bool:
    return bool(args.listen or args.connect or args.zenoh_config)


def _open_zenoh(args: argparse.Namespace):
    from pickplace.cli_security import tls_from_args
    from pickplace.zenoh_bus import ZenohBus, ZenohOptions

    return ZenohBus(
        ZenohOptions(
            listen=tuple(args.listen),
            connect=tuple(args.connect),
            config_file=args.zenoh_config,
            multicast_scouting=args.multicast,
            tls=tls_from_args(args),
            robot_name=args.name,
        )
    )


def _unreached(args: argparse.Namespace, bus, wait: float) -> ConfigError:
    """The one-line error of a client whose robot never showed up (TLS failures named)."""
    from pickplace.cli_security import tls_from_args, unreached_message

    if bus.peer_count() > 0:
        return ConfigError(
            f"no robot {args.name!r} answered within {wait:g} s (a session is up, but no motion "
            "server of that name is visible to this identity)"
        )
    return ConfigError(unreached_message(args.name, args.connect, tls_from_args(args), wait))


def cmd_robot(args: argparse.Namespace) -> int:
    """Run the robot node and the motion server on Zenoh until Ctrl-C or SIGTERM."""
    import signal
    import threading

    from pickplace.bus import Keys
    from pickplace.cli_security import check_listen
    from pickplace.runtime import run_paced, start_robot_side

    arm = _load_arm(args.robot)
    keys = Keys(args.name)
    if not _networked(args):
        raise ConfigError("pickplace robot needs --listen, --connect or --zenoh-config")
    check_listen(args.listen, args.tls is not None, args.insecure)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):  # Ctrl-C too, even if started in background
        signal.signal(signum, lambda *_: stop.set())
    with _open_zenoh(args) as bus:
        side = start_robot_side(bus, keys, arm.description)
        where = ", ".join(args.listen + args.connect) or args.zenoh_config
        print(
            f"robot {keys.robot!r} on {where} at {args.speed:g}x real time; Ctrl-C stops",
            flush=True,
        )
        try:
            run_paced(side.robot, args.speed, stop)
        finally:
            side.close()
    print("robot stopped", flush=True)
    return EXIT_OK


def cmd_move(args: argparse.Namespace) -> int:
    """Send one MoveTo goal, print feedback and the result; exit 0 only on SUCCEEDED."""
    from contextlib import ExitStack

    from pickplace.bus import Keys
    from pickplace.client import MotionClient, planner_id
    from pickplace.messages import ActionName, ErrorCode, GoalStatus, MoveToGoal, as_vector
    from pickplace.runtime import InProcessSystem

    arm = _load_arm(args.robot)
    keys = Keys(args.name)
    position = np.array([args.x, args.y, args.z])
    if not (np.all(np.isfinite(position)) and math.isfinite(args.yaw)):
        raise ConfigError("X, Y, Z and --yaw must be finite numbers")
    goal = MoveToGoal(
        tolerance=args.tolerance if args.tolerance is not None else arm.description.reach_threshold,
        timeout=args.timeout,
        reference=ReferenceKind(args.reference),
        position=as_vector(position, 3),
        yaw=args.yaw,
    )
    with ExitStack() as stack:
        if _networked(args):
            bus = stack.enter_context(_open_zenoh(args))
        else:
            bus = stack.enter_context(InProcessSystem(arm.description, args.name)).bus
        shown = {"last": -math.inf}

        def show(handle, feedback) -> None:
            if feedback.t - shown["last"] >= 0.2:
                shown["last"] = feedback.t
                print(
                    f"  t = {feedback.t:7.2f} s   distance = {feedback.distance:.4f} m", flush=True
                )

        client = stack.enter_context(
            MotionClient(bus, keys, on_feedback=show, client_id=planner_id("move"))
        )
        if not client.wait_for_server(args.wait):
            if _networked(args):
                raise _unreached(args, bus, args.wait)
            raise ConfigError(f"no robot {keys.robot!r} answered within {args.wait:g} s")
        if not (args.tls and args.identity == "observer"):  # an observer may not ask
            client.acquire_lease()  # RobotInUseError (exit 1) names the planner holding it
        handle = client.send(ActionName.MOVE_TO, goal)
        if not handle.accepted and handle.code is ErrorCode.SERVER_LOST and args.tls:
            # the robot is there (its token and state arrived) but the goal got no answer:
            # its access control drops requests this identity may not make
            raise ConfigError(
                f"robot {keys.robot!r} refused the goal from identity {args.identity!r} "
                "(its access control allows this identity no goals)"
            )
        if not handle.accepted:
            print(
                f"pickplace: goal rejected ({handle.code.value}): {handle.reason}", file=sys.stderr
            )
            bad_goal = handle.code in (ErrorCode.UNREACHABLE, ErrorCode.INVALID_GOAL)
            return EXIT_BAD_INPUT if bad_goal else 1
        print(
            f"goal {handle.goal_id} accepted: move to ({args.x}, {args.y}, {args.z}) m, "
            f"yaw {args.yaw} rad",
            flush=True,
        )
        try:
            # the server ends the goal by its own (simulated) timeout; this is a safety net
            result = client.wait(handle, args.timeout * 10 + 10)
        except KeyboardInterrupt:
            code = client.cancel(handle)
            print(
                f"interrupted: cancel answered {code.value if code else 'nothing'}", file=sys.stderr
            )
            client.wait(handle, 2.0)
            return 130
        if result is None:
            print("pickplace: no result before the deadline", file=sys.stderr)
            return 1
        print(
            f"result: {result.status.value} ({result.code.value}) {result.message}; "
            f"final error {result.final_error:.4f} m after {result.duration:.2f} s"
        )
        return EXIT_OK if result.status is GoalStatus.SUCCEEDED else 1


def cmd_check(args: argparse.Namespace) -> int:
    """Validate a pattern for the arm without moving anything."""
    from pickplace.pattern import load_pattern

    arm = _load_arm(args.robot)
    pattern = load_pattern(args.pattern, arm)
    print(
        f"pattern {pattern.name!r} ({pattern.source}) is valid: {len(pattern.bricks)} bricks, "
        f"travel height {pattern.travel_height:.3f} m"
    )
    for brick in pattern.bricks:
        after = f" after {', '.join(brick.depends_on)}" if brick.depends_on else ""
        print(f"  {brick.name:<14} from {brick.start[:3]} to {brick.goal[:3]}{after}")
    return EXIT_OK


def cmd_demo(args: argparse.Namespace) -> int:
    """Run a pattern through the task; write report.json and the figures."""
    from pickplace.demo import DemoOptions, exit_code, run_demo, summary
    from pickplace.output import prepare_dir
    from pickplace.pattern import load_pattern

    arm = _load_arm(args.robot)
    pattern = load_pattern(args.pattern, arm)
    if _networked(args) and args.speed is not None:
        raise ConfigError(
            "--speed applies in process; a remote robot runs at the speed "
            "`pickplace robot --speed N` was started with"
        )
    if args.retries < 0:
        raise ConfigError(f"--retries must be >= 0, got {args.retries}")
    options = DemoOptions(
        pattern=pattern,
        arm=arm,
        out=prepare_dir(args.out),
        reference=ReferenceKind(args.reference),
        figures=not args.no_figures,
        max_retries=args.retries,
        robot_name=args.name,
        speed=args.speed,
    )
    factory = (lambda: _open_zenoh(args)) if _networked(args) else None
    report = run_demo(options, factory)
    print(summary(report))
    written = ["report.json"] + (
        [] if args.no_figures else ["joints.png", "torques.png", "scene.png", "statechart.png"]
    )
    print(f"wrote {', '.join(str(options.out / w) for w in written)}")
    return exit_code(report, arm.description.reach_threshold)


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage mistake is one line (no usage dump) and exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see --help)\n")


def cmd_cancel(args: argparse.Namespace) -> int:
    """Ask a running `pickplace demo` to cancel its task; exit 0 if one was canceled."""
    from pickplace.bus import BusError, Keys
    from pickplace.messages import (
        MessageError,
        TaskCancelRequest,
        TaskCancelResponse,
        decode,
        encode,
    )

    if not _networked(args):
        raise ConfigError("pickplace cancel needs --connect (or --listen) to reach the planner")
    keys = Keys(args.name)
    with _open_zenoh(args) as bus:
        try:
            reply = bus.request(keys.task_cancel, encode(TaskCancelRequest(args.reason)), args.wait)
            answer = decode(reply, TaskCancelResponse)
        except (BusError, MessageError) as exc:
            print(f"pickplace: no planner of robot {keys.robot!r} answered: {exc}", file=sys.stderr)
            return 1
    if answer.accepted:
        print(f"task of robot {keys.robot!r} canceled (it was in {answer.state.upper()})")
        return EXIT_OK
    print(f"no task of robot {keys.robot!r} to cancel (it is in {answer.state.upper()})")
    return 1


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    from pickplace.cli_security import add_keys_parser

    parser = _Parser(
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
    _add_reference_option(step)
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

    robot = sub.add_parser("robot", help="run the robot and motion server as a Zenoh node")
    _add_robot_option(robot)
    _add_bus_options(robot, client=False)
    robot.add_argument(
        "--insecure",
        action="store_true",
        help="allow listening beyond loopback without --tls (prints a warning)",
    )
    robot.add_argument(
        "--speed",
        type=_positive,
        default=1.0,
        metavar="N",
        help="simulate at N times real time (default: 1)",
    )
    robot.set_defaults(run=cmd_robot)

    move = sub.add_parser("move", help="move the end effector to X Y Z (tool down)")
    _add_robot_option(move)
    _add_bus_options(move)
    move.add_argument("x", type=float, help="target x [m]")
    move.add_argument("y", type=float, help="target y [m]")
    move.add_argument("z", type=float, help="target z [m]")
    move.add_argument("--yaw", type=float, default=0.0, help="tool yaw about z [rad]")
    move.add_argument(
        "--tolerance",
        type=_positive,
        default=None,
        metavar="M",
        help="success distance [m] (default: the robot's reach threshold)",
    )
    move.add_argument(
        "--timeout",
        type=_positive,
        default=10.0,
        metavar="S",
        help="simulated seconds before the goal aborts (default: 10)",
    )
    _add_reference_option(move)
    move.add_argument(
        "--wait",
        type=_positive,
        default=5.0,
        metavar="S",
        help="wall seconds to wait for the robot to appear (default: 5)",
    )
    move.set_defaults(run=cmd_move)

    check = sub.add_parser("check", help="validate a pattern (no motion)")
    _add_robot_option(check)
    check.add_argument("pattern", help="a shipped pattern (row, tower, pyramid) or a TOML file")
    check.set_defaults(run=cmd_check)

    demo = sub.add_parser("demo", help="pick and place a pattern; write report.json and figures")
    _add_robot_option(demo)
    _add_bus_options(demo)
    demo.add_argument(
        "--pattern",
        default="row",
        help="a shipped pattern (row, tower, pyramid) or a TOML file (default: row)",
    )
    demo.add_argument("--out", default="out", metavar="DIR", help="output folder (default: out)")
    _add_reference_option(demo)
    demo.add_argument(
        "--retries",
        type=int,
        default=2,
        metavar="N",
        help="retries of a failed PICK or PLACE before the brick fails (default: 2)",
    )
    demo.add_argument("--no-figures", action="store_true", help="write report.json only")
    demo.add_argument(
        "--speed",
        type=_positive,
        default=None,
        metavar="N",
        help="in process, simulate at most N times real time (default: as fast as possible)",
    )
    demo.set_defaults(run=cmd_demo)

    cancel = sub.add_parser(
        "cancel", help="cancel a running demo's task over Zenoh (it sets down, then rests)"
    )
    _add_bus_options(cancel, "network (Zenoh; required: where the planner can be reached)")
    cancel.add_argument("--reason", default="", help="a note for the planner's log")
    cancel.add_argument(
        "--wait",
        type=_positive,
        default=2.0,
        metavar="S",
        help="wall seconds to wait for the planner's answer (default: 2)",
    )
    cancel.set_defaults(run=cmd_cancel)
    add_keys_parser(sub)
    return parser


_NEGATIVE_LIST = re.compile(r"-[0-9.].*,")  # e.g. "-1.0,0.8,-1.6,..."


def _attach_negative_lists(argv: Sequence[str]) -> list[str]:
    """`--from -1,0.8,...` as `--from=-1,0.8,...`.

    argparse takes an argument that starts with "-" and is not a plain number for an option,
    so a joint vector whose first angle is negative would otherwise need the `=` form.
    """
    out: list[str] = []
    for arg in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and _NEGATIVE_LIST.match(arg):
            out[-1] = f"{out[-1]}={arg}"
        else:
            out.append(arg)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: parse, run, and turn a `PickPlaceError` into one line and exit code 2."""
    args = build_parser().parse_args(_attach_negative_lists(sys.argv[1:] if argv is None else argv))
    np.set_printoptions(precision=4, suppress=True)
    try:
        return args.run(args)
    except RobotInUseError as exc:  # not bad input: the robot is busy with another planner
        print(f"pickplace: {exc}", file=sys.stderr)
        return 1
    except PickPlaceError as exc:
        print(f"pickplace: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("pickplace: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
