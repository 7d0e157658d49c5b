"""The motion server: MoveTo, Grip and Rest as ROS 2-style actions on the bus.

Protocol, per action `pickplace/<robot>/action/<name>/...`:
- `send_goal` (request): the client's goal id (UUID) is accepted or rejected with a code and
  reason. A repeated id is rejected (each id is accepted at most once).
- Policy for a goal that arrives while another runs: it is rejected as BUSY. The arm has one
  body; the planner sequences goals, and an interrupting client must cancel first.
- `feedback` (topic) every tick while the goal runs; `result` (topic) exactly once, with
  SUCCEEDED, ABORTED or CANCELED and an error code.
- `cancel` (request): ERROR_NONE (then the goal ends CANCELED and the arm holds where it
  is), UNKNOWN_GOAL_ID, or GOAL_TERMINATED.
- `get_result` (request): results are kept `retention` seconds (wall) for a late fetch.
- Liveness: the server holds a liveliness token; it watches the clients' tokens and, when the
  client of the running goal vanishes or its lease ends, aborts that goal (CLIENT_LOST) and
  holds the arm.
- Identity: a goal or cancel must carry the secret that proves its client id
  (`pickplace.comm.credential`); only the client that sent a goal may cancel it. With a
  lease keeper, only the lease holder's goals are accepted (NO_LEASE while nobody holds it,
  IN_USE naming the holder while another client does).
"""

from __future__ import annotations

import abc
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pickplace.comm.bus import Bus, Closeable, Keys, Message
from pickplace.comm.credential import proves, unproven_message
from pickplace.comm.messages import (
    ActionName,
    CancelCode,
    CancelRequest,
    CancelResponse,
    ErrorCode,
    Feedback,
    GoalRequest,
    GoalResponse,
    GoalStatus,
    GripAction,
    GripCommand,
    GripGoal,
    JointCommand,
    JointState,
    MoveToGoal,
    ReferenceMode,
    RestGoal,
    Result,
    ResultRequest,
    ResultResponse,
)
from pickplace.errors import PickPlaceError
from pickplace.model.arm import Arm
from pickplace.model.description import RobotDescription
from pickplace.model.ik import tool_down_pose, validate_pose
from pickplace.model.reference_kind import ReferenceKind
from pickplace.nodes.command_guard import CommandGuard
from pickplace.nodes.lease import LeaseEnd, LeaseKeeper

RESULT_RETENTION = 60.0  # [s] wall time a terminal result stays available for a late fetch
MAX_RESULTS = 1000  # results kept at most, oldest dropped first
MAX_SEEN_IDS = 100_000  # goal ids remembered to refuse a repeat
GOAL_TYPES = {ActionName.MOVE_TO: MoveToGoal, ActionName.GRIP: GripGoal, ActionName.REST: RestGoal}

Outbox = list[tuple[str, Message]]  # what a handler publishes, in order, before unlocking


class GoalRejectedError(PickPlaceError):
    """A goal the server refuses, with the code to answer."""

    def __init__(self, code: ErrorCode, reason: str) -> None:
        super().__init__(reason)
        self.code = code


@dataclass
class Progress:
    """What one tick of a running goal produced."""

    distance: float  # [m]
    status: GoalStatus | None = None  # set when the goal ends this tick
    code: ErrorCode = ErrorCode.NONE
    message: str = ""


RobotCommand = JointCommand | GripCommand


class Execution(abc.ABC):
    """A running goal: started once, then stepped with every joint state (no bus: the
    motion server and the direct port both drive it)."""

    def __init__(self, request: GoalRequest, action: ActionName, t0: float) -> None:
        self.goal_id = request.goal_id
        self.client_id = request.client_id
        self.action = action
        self.t0 = t0  # [s] simulated time of acceptance

    @abc.abstractmethod
    def start(self, state: JointState) -> list[RobotCommand]:
        """Commands that set the goal going."""

    @abc.abstractmethod
    def step(self, state: JointState) -> Progress:
        """Progress at this joint state."""


class Reach(Execution):
    """Drive the joints to `q_target` until the ee is within `tolerance` of `point`."""

    def __init__(
        self,
        request: GoalRequest,
        action: ActionName,
        t0: float,
        arm: Arm,
        q_target: np.ndarray,
        tolerance: float,
        timeout: float,
        reference: ReferenceKind,
    ) -> None:
        super().__init__(request, action, t0)
        self.arm = arm
        self.q_target = q_target
        self.point = arm.ee_position(q_target)
        self.tolerance = tolerance
        self.timeout = timeout
        self.reference = reference

    def start(self, state: JointState) -> list[RobotCommand]:
        return [JointCommand(ReferenceMode.MOVE, self.reference, tuple(self.q_target.tolist()))]

    def step(self, state: JointState) -> Progress:
        distance = float(np.linalg.norm(self.arm.ee_position(np.array(state.q)) - self.point))
        if distance < self.tolerance:
            return Progress(distance, GoalStatus.SUCCEEDED, message="reached")
        if state.t - self.t0 > self.timeout:
            return Progress(
                distance,
                GoalStatus.ABORTED,
                ErrorCode.TIMEOUT,
                f"not within {self.tolerance:g} m after {self.timeout:g} s "
                f"(still {distance:.4f} m away)",
            )
        return Progress(distance)


class Grip(Execution):
    """Send one gripper command and wait until the robot reports it done."""

    def __init__(
        self, request: GoalRequest, action: ActionName, t0: float, goal: GripGoal, seq: int
    ) -> None:
        super().__init__(request, action, t0)
        self.goal = goal
        self.seq = seq

    def start(self, state: JointState) -> list[RobotCommand]:
        return [GripCommand(self.seq, self.goal.action)]

    def step(self, state: JointState) -> Progress:
        if state.grip_seq >= self.seq:
            if self.goal.action is GripAction.OPEN:
                return Progress(0.0, GoalStatus.SUCCEEDED, message="released")
            if state.held:
                return Progress(0.0, GoalStatus.SUCCEEDED, message=f"holding {state.held}")
            return Progress(
                0.0, GoalStatus.ABORTED, ErrorCode.NOTHING_TO_GRIP, "no brick under the gripper"
            )
        if state.t - self.t0 > self.goal.timeout:
            return Progress(0.0, GoalStatus.ABORTED, ErrorCode.TIMEOUT, "gripper did not answer")
        return Progress(0.0)


def check_goal_type(action: ActionName, request: GoalRequest) -> None:
    """Raise GoalRejectedError unless the request carries the goal type of `action`."""
    if not isinstance(request.goal, GOAL_TYPES[action]):
        expected = GOAL_TYPES[action].__name__
        raise GoalRejectedError(ErrorCode.INVALID_GOAL, f"{action.value} takes a {expected}")


class GoalPlanner:
    """Turns an accepted goal into its execution: checks, inverse kinematics, the target.

    The motion server's goal logic without its bus (the direct port uses it as it is).
    """

    def __init__(self, description: RobotDescription) -> None:
        self.description = description
        self.arm = Arm(self.description)
        # the robot checks every command again; this names the reason in the rejection
        self._guard = CommandGuard(self.description)

    def plan(self, action: ActionName, request: GoalRequest, state: JointState) -> Execution:
        """The execution of `request` from `state`; raises GoalRejectedError."""
        check_goal_type(action, request)
        goal = request.goal
        timeout = goal.timeout
        if not (math.isfinite(timeout) and timeout > 0):
            raise GoalRejectedError(ErrorCode.INVALID_GOAL, f"timeout must be > 0 s, got {timeout}")
        cap = self.description.max_goal_timeout
        if timeout > cap:
            raise GoalRejectedError(
                ErrorCode.INVALID_GOAL,
                f"timeout {timeout:g} s exceeds the robot's cap of {cap:g} s",
            )
        q_now = np.array(state.q)
        if isinstance(goal, GripGoal):
            return Grip(request, action, state.t, goal, state.grip_seq + 1)
        if isinstance(goal, RestGoal):
            return Reach(
                request,
                action,
                state.t,
                self.arm,
                np.array(self.description.rest_q),
                self.description.reach_threshold,
                timeout,
                goal.reference,
            )
        return self._move_to(request, action, goal, q_now, state.t)

    def _move_to(
        self,
        request: GoalRequest,
        action: ActionName,
        goal: MoveToGoal,
        q_now: np.ndarray,
        t0: float,
    ) -> Reach:
        if not (math.isfinite(goal.tolerance) and goal.tolerance > 0):
            raise GoalRejectedError(
                ErrorCode.INVALID_GOAL, f"tolerance must be > 0 m, got {goal.tolerance}"
            )
        if (goal.position is None) == (goal.pose is None):
            raise GoalRejectedError(ErrorCode.INVALID_GOAL, "give exactly one of position or pose")
        try:
            if goal.pose is not None:
                T = validate_pose(np.array(goal.pose).reshape(4, 4))
            else:
                T = tool_down_pose(np.array(goal.position), goal.yaw)
            q_target = self.arm.ik_nearest(T, q_now)
        except PickPlaceError as exc:
            raise GoalRejectedError(ErrorCode.UNREACHABLE, str(exc)) from None
        command = JointCommand(ReferenceMode.MOVE, goal.reference, tuple(q_target.tolist()))
        verdict = self._guard.check(command, q_now)
        if not verdict.allowed:
            raise GoalRejectedError(ErrorCode.UNREACHABLE, verdict.reason)
        return Reach(
            request, action, t0, self.arm, q_target, goal.tolerance, goal.timeout, goal.reference
        )


def end_commands(status: GoalStatus) -> list[RobotCommand]:
    """What the robot gets when a goal ends: a goal that did not succeed holds the arm."""
    if status is GoalStatus.SUCCEEDED:
        return []
    return [JointCommand(ReferenceMode.HOLD, ReferenceKind.STEP, (0.0,) * 6)]


class MotionServer:
    """Serves MoveTo, Grip and Rest for one robot; see the module docstring."""

    def __init__(
        self,
        bus: Bus,
        keys: Keys,
        description: RobotDescription,
        retention: float = RESULT_RETENTION,
        wall_clock: Callable[[], float] = time.monotonic,
        lease: LeaseKeeper | None = None,
    ) -> None:
        self.bus = bus
        self.lease = lease  # when given, only its holder's goals are accepted
        self.keys = keys
        self._planner = GoalPlanner(description)
        self.description = self._planner.description
        self.arm = self._planner.arm
        self.retention = retention
        self._wall = wall_clock
        # held while publishing too: a goal accepted just after another ended can then never
        # have its MOVE overtaken by the ended goal's HOLD (the robot keeps the latest)
        self._lock = threading.RLock()
        self._state: JointState | None = None
        self._active: Execution | None = None
        self._results: OrderedDict[str, tuple[Result, float]] = OrderedDict()
        self._seen: OrderedDict[str, None] = OrderedDict()
        self._alive_clients: set[str] = set()  # ids whose liveliness token is up
        self._handles: list[Closeable] = [
            bus.subscribe(keys.joint_state, JointState, self._on_state)
        ]
        for name in ActionName:
            self._handles += [
                bus.serve(
                    keys.action(name.value, "send_goal"), GoalRequest, self._goal_handler(name)
                ),
                bus.serve(keys.action(name.value, "cancel"), CancelRequest, self._on_cancel),
                bus.serve(
                    keys.action(name.value, "get_result"), ResultRequest, self._on_get_result
                ),
            ]
        self._handles.append(bus.watch_tokens(keys.clients_alive, self._on_client_token))
        self._handles.append(bus.declare_token(keys.server_alive))
        if lease is not None:
            lease.on_end(self._on_lease_end)

    # -- goals -----------------------------------------------------------------------------

    def _goal_handler(self, action: ActionName) -> Callable[[GoalRequest], GoalResponse]:
        def handle(request: GoalRequest) -> GoalResponse:
            outbox: Outbox = []
            # never waits: Zenoh answers requests one at a time, so a wait here would be
            # everyone's (a client whose token has not reached us yet asks again)
            with self._lock:
                try:
                    outbox = self._accept(action, request)
                    reply = GoalResponse(request.goal_id, True, ErrorCode.NONE, "accepted")
                except GoalRejectedError as rejection:
                    reply = GoalResponse(request.goal_id, False, rejection.code, str(rejection))
                self._send(outbox)
            return reply

        return handle

    def _accept(self, action: ActionName, request: GoalRequest) -> Outbox:
        """Validate and start the goal (lock held); raises GoalRejectedError."""
        if not request.goal_id or not request.client_id:
            raise GoalRejectedError(
                ErrorCode.INVALID_GOAL, "goal_id and client_id must be non-empty"
            )
        # who asks first (nothing else is said to a stranger), then what
        if not proves(request.client_id, request.secret):
            raise GoalRejectedError(ErrorCode.WRONG_SECRET, unproven_message(request.client_id))
        if request.client_id not in self._alive_clients:
            raise GoalRejectedError(
                ErrorCode.NOT_ALIVE,
                f"client {request.client_id} holds no liveliness token "
                f"({self.keys.client_alive(request.client_id)})",
            )
        refusal = self.lease.goal_refusal(request.client_id) if self.lease is not None else None
        if refusal is not None:
            raise GoalRejectedError(refusal.code, refusal.reason)
        if request.goal_id in self._seen:
            raise GoalRejectedError(
                ErrorCode.DUPLICATE_GOAL_ID, f"goal id {request.goal_id} was used"
            )
        self._remember(request.goal_id)
        check_goal_type(action, request)
        state = self._state
        if state is None:
            raise GoalRejectedError(ErrorCode.NOT_READY, "no joint state from the robot yet")
        if self._active is not None:
            raise GoalRejectedError(ErrorCode.BUSY, f"goal {self._active.goal_id} is running")
        execution = self._planner.plan(action, request, state)
        self._active = execution
        return self._outbox(execution.start(state))

    def _remember(self, goal_id: str) -> None:
        self._seen[goal_id] = None
        while len(self._seen) > MAX_SEEN_IDS:
            self._seen.popitem(last=False)

    # -- ticks -----------------------------------------------------------------------------

    def _on_state(self, state: JointState) -> None:
        outbox: Outbox = []
        with self._lock:
            self._state = state
            active = self._active
            if active is not None and state.fault:
                outbox += self._finish(
                    GoalStatus.ABORTED,
                    ErrorCode.SIMULATION_DIVERGED,
                    state.fault,
                    self._active_error(),
                )
            elif active is not None:
                progress = active.step(state)
                feedback = Feedback(active.goal_id, state.t, progress.distance, state.q)
                outbox.append((self.keys.action(active.action.value, "feedback"), feedback))
                if progress.status is not None:
                    outbox += self._finish(
                        progress.status, progress.code, progress.message, progress.distance
                    )
            self._send(outbox)

    def _finish(self, status: GoalStatus, code: ErrorCode, message: str, error: float) -> Outbox:
        """End the active goal (lock held): store and publish its one result."""
        active = self._active
        assert active is not None
        self._active = None
        t = self._state.t if self._state is not None else active.t0
        result = Result(active.goal_id, status, code, message, error, t - active.t0)
        self._results[active.goal_id] = (result, self._wall() + self.retention)
        self._expire()
        outbox: Outbox = [(self.keys.action(active.action.value, "result"), result)]
        return self._outbox(end_commands(status)) + outbox

    def _outbox(self, commands: list[RobotCommand]) -> Outbox:
        """The robot commands, each on its key."""
        outbox: Outbox = []
        for command in commands:
            key = (
                self.keys.joint_command
                if isinstance(command, JointCommand)
                else self.keys.grip_command
            )
            outbox.append((key, command))
        return outbox

    def _expire(self) -> None:
        now = self._wall()
        while self._results:
            goal_id, (_, expires) = next(iter(self._results.items()))
            if expires > now and len(self._results) <= MAX_RESULTS:
                break
            del self._results[goal_id]

    def _active_error(self) -> float:
        if self._active is None or self._state is None:
            return 0.0
        return self._active.step(self._state).distance

    # -- cancel, late results, liveness ----------------------------------------------------

    def _on_cancel(self, request: CancelRequest) -> CancelResponse:
        outbox: Outbox = []
        with self._lock:
            mine = (
                self._active is not None
                and self._active.client_id == request.client_id
                and proves(request.client_id, request.secret)
            )
            if self._active is not None and self._active.goal_id == request.goal_id and not mine:
                code = CancelCode.REJECTED  # only the client that sent a goal may cancel it
            elif self._active is not None and self._active.goal_id == request.goal_id:
                outbox = self._finish(
                    GoalStatus.CANCELED,
                    ErrorCode.CANCELED,
                    "canceled by the client",
                    self._active_error(),
                )
                code = CancelCode.ERROR_NONE
            elif request.goal_id in self._seen:
                code = CancelCode.GOAL_TERMINATED
            else:
                code = CancelCode.UNKNOWN_GOAL_ID
            self._send(outbox)
        return CancelResponse(request.goal_id, code)

    def _on_get_result(self, request: ResultRequest) -> ResultResponse:
        with self._lock:
            self._expire()
            if request.goal_id in self._results:
                return ResultResponse(request.goal_id, True, self._results[request.goal_id][0])
            running = self._active is not None and self._active.goal_id == request.goal_id
            return ResultResponse(request.goal_id, running)

    def _on_client_token(self, key: str, alive: bool) -> None:
        client_id = key.rsplit("/", 1)[-1]
        with self._lock:
            if alive:
                self._alive_clients.add(client_id)
                return
            self._alive_clients.discard(client_id)
        self._abort_goal_of(client_id, f"client {client_id} vanished")

    def _on_lease_end(self, holder: str, end: LeaseEnd) -> None:
        # a vanished holder is a lost client, whichever of the two watchers hears it first
        code = ErrorCode.CLIENT_LOST if end is LeaseEnd.VANISHED else ErrorCode.LEASE_ENDED
        self._abort_goal_of(holder, f"lease of client {holder} ended: {end.value}", code)

    def _abort_goal_of(
        self, client_id: str, why: str, code: ErrorCode = ErrorCode.CLIENT_LOST
    ) -> None:
        """Abort the running goal if `client_id` sent it; the arm holds."""
        with self._lock:
            outbox: Outbox = []
            if self._active is not None and self._active.client_id == client_id:
                outbox = self._finish(GoalStatus.ABORTED, code, why, self._active_error())
            self._send(outbox)

    def _send(self, outbox: Outbox) -> None:
        for key, message in outbox:
            self.bus.publish(key, message)

    def close(self) -> None:
        """Stop serving (the liveliness token goes with it)."""
        for handle in reversed(self._handles):
            handle.close()
        self._handles.clear()
