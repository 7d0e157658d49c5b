"""`pickplace demo`: run a pattern through the task and write the report and figures.

The planner side (statechart, client, recorder) is the same whether the robot runs in this
process or behind `--connect`; the report is built only from what the client received.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pickplace import __version__
from pickplace.arm import Arm
from pickplace.bus import Bus, BusError, Keys
from pickplace.clearance import clearance_violations, joint_limit_violations
from pickplace.client import MotionClient, planner_id
from pickplace.errors import ConfigError
from pickplace.messages import (
    ErrorReply,
    GoalStatus,
    MessageError,
    TaskCancelRequest,
    TaskCancelResponse,
    WorldRequest,
    WorldState,
    decode,
    encode,
)
from pickplace.output import prepare_dir, write_json, write_png
from pickplace.pattern import Pattern
from pickplace.recording import Recorder
from pickplace.reference import ReferenceKind
from pickplace.task import BrickStatus, Motion, MotionSettings, Outcome, TaskRunner, Transition

LOST_CANCEL_TIMEOUT = 0.5  # [s] wall: how long a lost goal's best-effort cancel may wait
WORLD_TIMEOUT = 5.0  # [s] wall: for the robot to answer a world request
SERVER_WAIT = 5.0  # [s] wall: for the robot to appear
CANCEL_WAIT = 2.0  # [s] wall: for a canceled goal's final result
EXIT_ALL_PLACED = 0
EXIT_SOME_NOT_PLACED = 1
REPORT_SCHEMA_VERSION = 1


class ClientPort:
    """The TaskRunner's MotionPort on a real MotionClient."""

    def __init__(self, client: MotionClient) -> None:
        self.client = client

    def start(self, motion: Motion) -> object:
        """Send the motion's goal; returns its handle."""
        return self.client.send(motion.action, motion.goal)

    def _outcome(self, handle) -> Outcome | None:
        if not handle.accepted:
            return Outcome(False, "rejected", handle.code, handle.reason)
        result = handle.result
        if result is None:
            return None
        return Outcome(
            result.status is GoalStatus.SUCCEEDED, result.status.value, result.code, result.message
        )

    def poll(self, token: object, timeout: float) -> Outcome | None:
        """The outcome if the goal ended within `timeout` [s] wall, else None."""
        if token.accepted and token.result is None:
            self.client.wait(token, timeout)
            if token.result is not None and token.result.status is GoalStatus.LOST:
                # the server may still run it (we only lost sight of it): cancel it, best
                # effort, so that a retry is not refused as BUSY
                self.client.cancel(token, timeout=LOST_CANCEL_TIMEOUT)
        return self._outcome(token)

    def cancel(self, token: object) -> Outcome:
        """Cancel the goal and wait (bounded) for its final outcome."""
        if token.accepted and token.result is None:
            self.client.cancel(token)
            self.client.wait(token, CANCEL_WAIT)
        return self._outcome(token) or Outcome(False, "lost", token.code, "no result")

    def now(self) -> float:
        """[s] the robot's simulated time from the last joint state."""
        state = self.client.last_state
        return state.t if state is not None else 0.0


@dataclass(frozen=True)
class DemoOptions:
    """What `pickplace demo` was asked to do."""

    pattern: Pattern
    arm: Arm
    out: Path
    reference: ReferenceKind = ReferenceKind.STEP
    figures: bool = True
    max_retries: int = 2
    robot_name: str = "crane"
    quiet: bool = False
    speed: float | None = None  # in process: simulate at most this times real time


def _world(bus: Bus, keys: Keys, request: WorldRequest) -> WorldState:
    try:
        reply = bus.request(keys.world, encode(request), WORLD_TIMEOUT)
    except BusError as exc:
        raise ConfigError(f"the robot did not answer the world request: {exc}") from None
    try:
        return decode(reply, WorldState)
    except MessageError:
        try:
            error = decode(reply, ErrorReply)
        except MessageError as exc:
            raise ConfigError(f"bad world reply from the robot: {exc}") from None
        raise ConfigError(f"the robot refused the bricks: {error.message}") from None


def run_task(bus: Bus, keys: Keys, options: DemoOptions) -> dict:
    """Run the pattern against the robot on `bus`; the report as a dict (also written)."""
    pattern = options.pattern
    recorder = Recorder()
    wall_start = time.perf_counter()
    say = (lambda *a: None) if options.quiet else (lambda *a: print(*a, flush=True))
    with MotionClient(bus, keys, client_id=planner_id("demo")) as client:
        if not client.wait_for_server(SERVER_WAIT):
            raise ConfigError(f"no robot {keys.robot!r} answered within {SERVER_WAIT:g} s")
        client.acquire_lease()  # one planner at a time; RobotInUseError names the holder
        _world(bus, keys, WorldRequest(pattern.start_bricks(), client.client_id))
        client.add_state_listener(recorder.add)
        recorder.recording = True
        count = len(pattern.bricks)
        order = {b.name: i + 1 for i, b in enumerate(pattern.bricks)}

        def progress(transition: Transition, runner: TaskRunner) -> None:
            brick = runner.current
            where = ""
            if brick is not None and transition.target not in ("rest", "finished"):
                where = f" brick {order[brick.name]} of {count} ({brick.name})"
            say(
                f"  t = {transition.t:6.2f} s  {transition.source.upper():>8} -> "
                f"{transition.target.upper():<8}{where}"
            )

        runner = TaskRunner(
            pattern,
            ClientPort(client),
            MotionSettings(reference=options.reference),
            max_retries=options.max_retries,
            on_transition=progress,
        )
        say(f"pattern {pattern.name!r}: {count} bricks, robot {keys.robot!r}")

        def on_cancel_request(data: bytes) -> bytes:
            try:
                request = decode(data, TaskCancelRequest)
            except MessageError as exc:
                return encode(ErrorReply(str(exc)))
            running = not (runner.finished or runner.canceled)
            if running:
                why = f": {request.reason}" if request.reason else ""
                say(f"  cancel requested over the bus{why}; setting down, resting")
                runner.request_cancel()
            return encode(TaskCancelResponse(running, runner.state))

        def on_interrupt(signum: int, frame: object) -> None:
            # a flag, not an exception: Ctrl-C must not cut a robot tick or a reply in half
            say(
                "  interrupted: canceling, setting any held brick down, resting "
                "(Ctrl-C again to quit at once)"
            )
            signal.signal(signal.SIGINT, signal.default_int_handler)
            runner.request_cancel()

        t_start = runner.port.now()
        cancel_server = bus.serve(keys.task_cancel, on_cancel_request)
        in_main = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, on_interrupt) if in_main else None
        try:
            while not runner.finished:
                runner.step()
        finally:
            if in_main and previous is not None:
                signal.signal(signal.SIGINT, previous)
            cancel_server.close()
            recorder.recording = False
        t_end = runner.port.now()
        final = _world(bus, keys, WorldRequest())
    wall = time.perf_counter() - wall_start
    return _report(options, runner, recorder, final, t_start, t_end, wall)


def _report(options, runner, recorder, final, t_start, t_end, wall) -> dict:
    pattern, arm = options.pattern, options.arm
    description = arm.description
    log = recorder.log(arm)
    final_bricks = {b.name: b for b in final.bricks}
    bricks = []
    for task in pattern.bricks:
        record = runner.records[task.name]
        error = None
        if record.status is BrickStatus.PLACED:
            error = float(
                np.linalg.norm(np.array(final_bricks[task.name].position) - np.array(task.goal[:3]))
            )
        bricks.append(
            {
                "name": task.name,
                "status": record.status.value,
                "placement_error_m": error,
                "attempts": record.attempts,
                "reason": record.reason,
            }
        )
    violations = clearance_violations(
        log, recorder.held(), pattern.start_bricks(), runner.handling, arm
    )
    report = {
        "schema_version": REPORT_SCHEMA_VERSION,
        "pickplace_version": __version__,
        "pattern": pattern.name,
        "reference": options.reference.value,
        "task_time_s": float(t_end - t_start),
        "wall_time_s": float(wall),
        "bricks": bricks,
        "peak_torque_nm": [float(v) for v in np.abs(log.tau).max(axis=0)]
        if len(log.t)
        else [0.0] * 6,
        "saturated_ticks": int(np.count_nonzero(log.saturated.any(axis=1))),
        "joint_limit_violations": joint_limit_violations(log, description),
        "clearance_violations": len(violations),
        "canceled": runner.canceled,
        "rest_error": runner.rest_failed,
        "transitions": [
            {"t": tr.t, "from": tr.source, "to": tr.target} for tr in runner.transitions
        ],
    }
    out = options.out
    if options.figures:
        from pickplace.figures import joint_figure, scene_figure, torque_figure
        from pickplace.statechart import statechart_figure

        events = [(tr.t, tr.target.upper()) for tr in runner.transitions if tr.target != "select"]
        write_png(out / "joints.png", joint_figure(log, events, f"Joint angles: {pattern.name}"))
        write_png(out / "torques.png", torque_figure(log, events, f"Torques: {pattern.name}"))
        goals = [task.brick_at(task.goal, pattern.brick_size) for task in pattern.bricks]
        q_end = log.q[-1] if len(log.t) else description.rest_q
        write_png(
            out / "scene.png",
            scene_figure(arm, q_end, final.bricks, goals, f"{pattern.name}: end of the task"),
        )
        write_png(out / "statechart.png", statechart_figure())
    # written last: a report.json means the run's outputs are complete
    write_json(out / "report.json", report)
    for v in violations[:5]:
        print(
            f"  clearance violation at t = {v.t:.2f} s: {v.what} by {v.depth * 1000:.1f} mm",
            file=sys.stderr,
        )
    return report


def exit_code(report: dict, threshold: float) -> int:
    """0 when every brick is placed within `threshold` [m], else 1."""
    ok = all(
        b["status"] == BrickStatus.PLACED.value and b["placement_error_m"] < threshold
        for b in report["bricks"]
    )
    return EXIT_ALL_PLACED if ok else EXIT_SOME_NOT_PLACED


def run_demo(options: DemoOptions, bus_factory=None) -> dict:
    """Run in process (bus_factory None) or on the bus `bus_factory()` opens; the report."""
    from pickplace.runtime import InProcessSystem

    prepare_dir(options.out)
    with ExitStack() as stack:
        if bus_factory is None:
            system = stack.enter_context(
                InProcessSystem(options.arm.description, options.robot_name, speed=options.speed)
            )
            bus, keys = system.bus, system.keys
        else:
            bus, keys = stack.enter_context(bus_factory()), Keys(options.robot_name)
        return run_task(bus, keys, options)


def summary(report: dict) -> str:
    """A few human lines about a report."""
    lines = [
        f"task {report['pattern']!r}: {report['task_time_s']:.2f} s simulated, "
        f"{report['wall_time_s']:.2f} s wall"
    ]
    for b in report["bricks"]:
        error = b["placement_error_m"]
        shown = f"{error * 1000:.1f} mm" if error is not None and math.isfinite(error) else "-"
        lines.append(
            f"  {b['name']:<14} {b['status']:<8} error {shown:>8}  attempts "
            f"{b['attempts']}  {b['reason']}"
        )
    lines.append(
        f"  saturated ticks {report['saturated_ticks']}, joint-limit violations "
        f"{report['joint_limit_violations']}, clearance violations "
        f"{report['clearance_violations']}"
    )
    return "\n".join(lines)
