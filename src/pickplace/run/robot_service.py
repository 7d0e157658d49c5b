"""A robot served on a network: the robot node and its motion server behind the boundary.

The nodes talk on an in-process bus; only the action interface, the state stream and the
task cancel cross `NetworkBoundary` to the network. `serve_robot` runs it until a stop
event is set (the command's Ctrl-C or SIGTERM), with an optional MCAP recording and live
view fed from the robot's own ticks, and returns how the recording ended.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from pickplace.comm.bus import Keys
from pickplace.comm.local_bus import LocalBus
from pickplace.errors import ConfigError
from pickplace.model.controller_kind import ControllerKind
from pickplace.model.description import RobotDescription
from pickplace.nodes.boundary import NetworkBoundary
from pickplace.nodes.system import RobotSide, run_paced, start_robot_side

if TYPE_CHECKING:
    import threading

    from pickplace.comm.messages import JointState
    from pickplace.comm.zenoh_bus import ZenohBus
    from pickplace.recording.mcap_recording import McapRecording
    from pickplace.recording.outcome import RecordingOutcome

DUPLICATE_WAIT = 2.0  # [s] wall: time to link with the configured peers and ask for a robot

StateSink = Callable[["JointState"], None]


@dataclass(frozen=True)
class RobotService:
    """What a served robot is: its arm, name and pace, and what watches it."""

    description: RobotDescription
    name: str
    speed: float = 1.0  # simulate at this many times real time
    controller: ControllerKind | None = None  # None: the description's
    record: Path | None = None  # write every tick into this MCAP file
    view: tuple[str, int] | None = None  # (host, port) of a live view; port 0: any free
    has_peers: bool = False  # connect endpoints were given: a duplicate can be asked for
    address: str = ""  # where it listens or connects, for the line that says it serves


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


def serve_robot(
    service: RobotService,
    network: ZenohBus,
    stop: threading.Event,
    say: Callable[[str], None],
    on_recording_failure: Callable[[RecordingOutcome], None],
) -> RecordingOutcome | None:
    """Serve the robot on `network` (an open Zenoh session this call closes) until `stop`
    is set; the recording's outcome, or None without `service.record`.

    `say` gets the lines a user reads (the view's address, where the robot serves). A
    recording that fails while the robot runs (a full disk) does not stop it:
    `on_recording_failure` is told at once, and the outcome says so at the end.
    """
    recording: McapRecording | None = None
    keys = Keys(service.name)
    with ExitStack() as stack:
        if service.record is not None:
            from pickplace.recording.mcap_recording import McapRecording

            # entered first, left last: the file is finished after the robot stops
            recording = stack.enter_context(
                McapRecording(service.record, service.description, on_recording_failure)
            )
        stack.enter_context(network)
        refuse_duplicate(network, keys, service.has_peers)
        local = LocalBus()
        stack.callback(local.close)
        side = start_robot_side(local, keys, service.description, controller=service.controller)
        boundary = NetworkBoundary(local, network, keys)
        sinks = _state_sinks(service, side, recording, stack, say)
        pace = f"{service.speed:g}x real time"
        say(f"robot {keys.robot!r} on {service.address} at {pace}; Ctrl-C stops")
        try:
            run_paced(side.robot, service.speed, stop, _fan_out(sinks))
        finally:
            boundary.close()
            side.close()
    return recording.outcome() if recording is not None else None


def _state_sinks(
    service: RobotService,
    side: RobotSide,
    recording: McapRecording | None,
    stack: ExitStack,
    say: Callable[[str], None],
) -> list[StateSink]:
    """What each tick's state is handed to: the recorder and the live view, if asked."""
    sinks: list[StateSink] = []
    if recording is not None:
        from pickplace.recording.mcap_recording import RobotRecorder

        sinks.append(RobotRecorder(recording, lambda: side.robot.world.snapshot()).tick)
    if service.view is not None:
        from pickplace.view.live import LiveView, ViewOptions

        view = LiveView(service.description, ViewOptions(*service.view))
        stack.callback(view.close)
        sinks.append(lambda state: view.robot_tick(state, side.robot.world.snapshot()))
        say(f"live view at {view.url}")
    return sinks


def _fan_out(sinks: list[StateSink]) -> StateSink | None:
    """One callback that hands a state to every sink; None when there are none."""
    if not sinks:
        return None

    def on_tick(state: JointState) -> None:
        for sink in sinks:
            sink(state)

    return on_tick
