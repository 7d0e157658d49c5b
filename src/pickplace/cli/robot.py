"""`pickplace robot`: the robot node and its motion server on Zenoh."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from pickplace.cli import bounds
from pickplace.cli.options import (
    add_bus_options,
    add_controller_option,
    add_record_option,
    add_robot_option,
    add_view_options,
    controller_of,
    networked,
    open_zenoh,
    zenoh_options,
)
from pickplace.cli.security import check_listen
from pickplace.cli.text import one_line
from pickplace.comm.bus import Keys
from pickplace.errors import ConfigError, ExitCode
from pickplace.model.loader import load_arm

if TYPE_CHECKING:
    from pickplace.comm.messages import JointState
    from pickplace.comm.zenoh_bus import ZenohBus
    from pickplace.recording.mcap_recording import McapRecording
    from pickplace.recording.outcome import RecordingOutcome

DUPLICATE_WAIT = 2.0  # [s] wall: time to link with the configured peers and ask for a robot


def refuse_duplicate(network: ZenohBus, keys: Keys, has_peers: bool) -> None:
    """Refuse to start when a robot of the same name already answers on this network.

    Only peers this session links with can be asked: with connect endpoints (or a config
    file), wait up to DUPLICATE_WAIT for a link first; a robot that only listens has nobody
    to ask yet (the one that later connects to it will refuse).
    """
    if has_peers:
        deadline = time.monotonic() + DUPLICATE_WAIT
        while network.peer_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.02)  # polling Zenoh's session info, which has no event to wait on
    if network.peer_count() and network.live_tokens(keys.server_alive, DUPLICATE_WAIT):
        raise ConfigError(
            f"a robot named {keys.robot!r} already runs on this network; "
            "give this one another --name"
        )


def _recording_failed(outcome: RecordingOutcome) -> None:
    """A write of `--record` failed: the robot keeps serving, unrecorded; say so now."""
    line = f"{outcome.line()}; the robot keeps serving, unrecorded"
    print(f"pickplace robot: {one_line(line)}", file=sys.stderr, flush=True)


def cmd_robot(args: argparse.Namespace) -> int:
    """Run the robot node and the motion server on Zenoh until Ctrl-C or SIGTERM.

    A `--record` file that fails once the robot runs (a full disk) does not stop it: it keeps
    serving, unrecorded, says so on stderr at once and when it stops, and exits 1.
    """
    import signal
    import threading
    from contextlib import ExitStack
    from pathlib import Path

    from pickplace.comm.bus import Keys
    from pickplace.comm.local_bus import LocalBus
    from pickplace.nodes.boundary import NetworkBoundary
    from pickplace.nodes.system import run_paced, start_robot_side

    arm = load_arm(args.robot)
    controller = controller_of(args, arm.description)
    keys = Keys(args.name)
    if not networked(args):
        raise ConfigError("pickplace robot needs --listen, --connect or --zenoh-config")
    from pickplace.comm.zenoh_bus import listen_endpoints

    # the config file's endpoints count too: the rule holds however they were given
    check_listen(list(listen_endpoints(zenoh_options(args))), args.tls is not None, args.insecure)
    stop = threading.Event()
    stop_signals = (signal.SIGINT, signal.SIGTERM)  # Ctrl-C too, even if started in background

    def on_stop(signum: int, frame: object) -> None:
        # the first one stops the robot; the shutdown then runs to its end (the recording
        # closed, the line printed, the exit code): later ones are ignored, since once the
        # interpreter's exit has put back the default handlers one would kill it half-way
        for other in stop_signals:
            signal.signal(other, signal.SIG_IGN)
        stop.set()

    for signum in stop_signals:
        signal.signal(signum, on_stop)
    recording: McapRecording | None = None
    with ExitStack() as stack:
        on_tick: Callable[[JointState], None] | None = None
        if args.record is not None:
            from pickplace.recording.mcap_recording import McapRecording, RobotRecorder

            # entered first, left last: the file is finished after the robot stops
            recording = stack.enter_context(
                McapRecording(Path(args.record), arm.description, _recording_failed)
            )
        network = open_zenoh(args)
        stack.enter_context(network)
        refuse_duplicate(network, keys, bool(args.connect or args.zenoh_config))
        # the nodes talk in process; only the action interface crosses the boundary
        local = LocalBus()
        stack.callback(local.close)
        side = start_robot_side(local, keys, arm.description, controller=controller)
        boundary = NetworkBoundary(local, network, keys)
        sinks: list[Callable[[JointState], None]] = []
        if recording is not None:
            sinks.append(RobotRecorder(recording, lambda: side.robot.world.snapshot()).tick)
        if args.view:
            from pickplace.view.live import LiveView, ViewOptions

            view = LiveView(arm.description, ViewOptions(args.view_host, args.view_port))
            stack.callback(view.close)
            sinks.append(lambda state: view.robot_tick(state, side.robot.world.snapshot()))
            print(f"live view at {view.url}", flush=True)
        if sinks:

            def on_tick(state: JointState) -> None:
                for sink in sinks:
                    sink(state)

        where = ", ".join(args.listen + args.connect) or args.zenoh_config
        print(
            f"robot {keys.robot!r} on {where} at {args.speed:g}x real time; Ctrl-C stops",
            flush=True,
        )
        try:
            run_paced(side.robot, args.speed, stop, on_tick)
        finally:
            boundary.close()
            side.close()
    if recording is None:
        print("robot stopped", flush=True)
        return ExitCode.OK
    outcome = recording.outcome()  # closed now: final
    if outcome.failed:
        print("robot stopped", flush=True)
        print(f"pickplace robot: {one_line(outcome.line())}", file=sys.stderr, flush=True)
        return ExitCode.FAILED
    print(f"robot stopped; recorded {outcome.file or 'nothing'}", flush=True)
    return ExitCode.OK


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand(s) of this module."""
    robot = sub.add_parser("robot", help="run the robot and motion server as a Zenoh node")
    add_robot_option(robot)
    add_bus_options(robot, client=False)
    robot.add_argument(
        "--insecure",
        action="store_true",
        help="allow listening beyond loopback without --tls (prints a warning)",
    )
    robot.add_argument(
        "--speed",
        type=bounds.number(bounds.SPEED),
        default=1.0,
        metavar="N",
        help=f"simulate at N times real time, {bounds.SPEED.text()} (default: 1)",
    )
    add_controller_option(robot)
    add_record_option(robot)
    add_view_options(robot)
    robot.set_defaults(run=cmd_robot)
