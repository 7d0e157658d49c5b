"""The planner side of the motion actions: send goals, follow feedback, cancel, get results.

Every wait has a deadline. The client holds a liveliness token (so the server can abort its
goal if it vanishes) and watches the server's: when the server's token goes, or no joint
state has arrived for `server_timeout` seconds, every unfinished goal ends LOST. Every
request it makes under its id carries the secret that proves the id; once it has the
robot's lease, a thread renews it at a third of its term until the client closes.
"""

from __future__ import annotations

import math
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field

from pickplace.comm.bus import Bus, BusError, Closeable, Keys, RequestRefusedError
from pickplace.comm.credential import ClientCredential
from pickplace.comm.messages import (
    ActionName,
    CancelCode,
    CancelRequest,
    CancelResponse,
    ErrorCode,
    Feedback,
    Goal,
    GoalRequest,
    GoalResponse,
    GoalStatus,
    JointState,
    LeaseAction,
    LeaseRequest,
    LeaseResponse,
    MessageError,
    Result,
    ResultRequest,
    ResultResponse,
)
from pickplace.errors import RobotInUseError
from pickplace.nodes.lease import in_use_message

REQUEST_TIMEOUT = 2.0  # [s] wall: deadline of a goal, cancel or result request
# [s] wall: how long a request refused because the robot has not seen this client's
# liveliness token yet (it travels apart from the request) is asked again, every TOKEN_RETRY
TOKEN_GRACE = 0.5
TOKEN_RETRY = 0.02
SERVER_TIMEOUT = 2.0  # [s] wall: silence from the robot after which goals are LOST
MAX_HANDLES = 1000  # goals remembered at most; the oldest finished ones go first
MIN_RENEW_PERIOD = 0.05  # [s] wall: however short a term the robot names


@dataclass
class GoalHandle:
    """One goal as the client sees it; `result` is set exactly once."""

    goal_id: str
    action: ActionName
    goal: Goal
    accepted: bool = False
    code: ErrorCode = ErrorCode.NONE
    reason: str = ""
    feedback: list[Feedback] = field(default_factory=list)
    result: Result | None = None

    @property
    def done(self) -> bool:
        """True once the goal was rejected or has its terminal result."""
        return not self.accepted or self.result is not None


def unreached_message(robot: str, wait: float, bus: Bus) -> str:
    """One line for a robot that did not show up; names a failed TLS handshake if so."""
    why = bus.link_diagnosis().why
    return f"no robot {robot!r} answered within {wait:g} s" + (f": {why}" if why else "")


class MotionClient:
    """Client of one robot's motion server; use as a context manager."""

    def __init__(
        self,
        bus: Bus,
        keys: Keys,
        server_timeout: float = SERVER_TIMEOUT,
        on_feedback: Callable[[GoalHandle, Feedback], None] | None = None,
        credential: ClientCredential | None = None,
    ) -> None:
        self.bus = bus
        self.keys = keys
        self.credential = ClientCredential.new() if credential is None else credential
        self.client_id = self.credential.client_id
        self.server_timeout = server_timeout
        self.on_feedback = on_feedback
        self._last_state: JointState | None = None
        self._last_state_wall = time.monotonic()
        self._state_received_wall = -math.inf  # [s] monotonic: when a state last arrived
        self._server_alive = False
        self._lock = threading.Lock()
        self._handles: dict[str, GoalHandle] = {}
        self._state_listeners: list[Callable[[JointState], None]] = []
        self._closing = threading.Event()
        self._renewer: threading.Thread | None = None
        self.lease_lost = ""  # why a renewal was refused ("" while held or never taken)
        self.lease_grant = 0  # the robot's grant number of the lease held (0: none)
        self.lease_instance = ""  # the robot process that granted it
        self._renewals = 0  # renewer threads started: only the latest one renews
        self._subscriptions: list[Closeable] = [
            bus.subscribe(keys.joint_state, JointState, self._on_state)
        ]
        for name in ActionName:
            self._subscriptions.append(
                bus.subscribe(keys.action(name.value, "feedback"), Feedback, self._on_feedback)
            )
            self._subscriptions.append(
                bus.subscribe(keys.action(name.value, "result"), Result, self._settle)
            )
        self._subscriptions.append(bus.watch_tokens(keys.server_alive, self._on_server_token))
        self._subscriptions.append(bus.declare_token(keys.client_alive(self.client_id)))

    def __enter__(self) -> MotionClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop renewing the lease; drop the subscriptions and the liveliness token."""
        self._closing.set()
        if self._renewer is not None:
            self._renewer.join()
            self._renewer = None
        for handle in reversed(self._subscriptions):
            handle.close()
        self._subscriptions.clear()

    # -- incoming --------------------------------------------------------------------------

    def add_state_listener(self, listener: Callable[[JointState], None]) -> None:
        """Call `listener(state)` for every joint state received (e.g. a recorder)."""
        self._state_listeners.append(listener)

    @property
    def last_state(self) -> JointState | None:
        """The latest joint state received (None before the first valid one)."""
        return self._last_state

    def _on_state(self, state: JointState) -> None:
        self._last_state = state
        self._last_state_wall = self._state_received_wall = time.monotonic()
        for listener in self._state_listeners:
            listener(state)

    def _on_feedback(self, feedback: Feedback) -> None:
        with self._lock:
            handle = self._handles.get(feedback.goal_id)
            if handle is None:
                return
            finished = handle.result is not None
            if handle.result is not None and handle.result.status is GoalStatus.LOST:
                return
            # On Zenoh the feedback and result topics are delivered on different threads, so a
            # goal's last feedback can arrive just after its result: keep it in the record (the
            # server sends no feedback once a goal has ended), but report only running goals.
            handle.feedback.append(feedback)
        if self.on_feedback is not None and not finished:
            self.on_feedback(handle, feedback)

    def _settle(self, result: Result) -> None:
        with self._lock:
            handle = self._handles.get(result.goal_id)
            if handle is not None and handle.result is None:
                handle.result = result

    def _on_server_token(self, key: str, alive: bool) -> None:
        self._server_alive = alive
        if not alive:
            self._lose_all("the motion server vanished")

    def _lose_all(self, why: str) -> None:
        with self._lock:
            pending = [h for h in self._handles.values() if h.accepted and h.result is None]
        for handle in pending:
            self._settle(
                Result(
                    handle.goal_id, GoalStatus.LOST, ErrorCode.SERVER_LOST, why, math.nan, math.nan
                )
            )

    # -- requests --------------------------------------------------------------------------

    def send(self, action: ActionName, goal: Goal, timeout: float = REQUEST_TIMEOUT) -> GoalHandle:
        """Send a goal; the handle says whether it was accepted (and if not, why)."""
        handle = GoalHandle(uuid.uuid4().hex, action, goal)
        with self._lock:
            self._handles[handle.goal_id] = handle
            # a long-lived client forgets its oldest finished goals (callers keep theirs)
            while len(self._handles) > MAX_HANDLES:
                oldest = next(iter(self._handles.values()))
                if not oldest.done:
                    break
                del self._handles[oldest.goal_id]
        request = GoalRequest(handle.goal_id, self.client_id, goal, self.credential.secret)
        key = self.keys.action(action.value, "send_goal")
        grace = time.monotonic() + TOKEN_GRACE
        while True:
            try:
                reply = self.bus.request(key, request, GoalResponse, timeout)
            except RequestRefusedError as exc:
                handle.code, handle.reason = ErrorCode.BAD_REQUEST, str(exc)
                return handle
            except (BusError, MessageError) as exc:
                handle.code, handle.reason = ErrorCode.SERVER_LOST, f"no answer to the goal: {exc}"
                return handle
            if reply.code is not ErrorCode.NOT_ALIVE or time.monotonic() > grace:
                break
            time.sleep(TOKEN_RETRY)
        handle.accepted, handle.code, handle.reason = reply.accepted, reply.code, reply.reason
        self._last_state_wall = time.monotonic()
        return handle

    def wait(self, handle: GoalHandle, timeout: float) -> Result | None:
        """Wait up to `timeout` [s] wall for the result; None if the deadline passed.

        The goal ends LOST here if the robot has been silent for `server_timeout` seconds.
        """
        if not handle.accepted:
            return None
        last_look = [time.monotonic()]

        def finished() -> bool:
            if handle.result is not None:
                return True
            now = time.monotonic()
            if now - last_look[0] > self.server_timeout:
                # this process did not run (SIGSTOP, a suspended machine): that silence was
                # ours, not the robot's; give it a fresh window
                self._last_state_wall = max(self._last_state_wall, now)
            last_look[0] = now
            if now - self._last_state_wall > self.server_timeout:
                self._lose_all(f"no joint state for {self.server_timeout:g} s")
            return handle.result is not None

        self.bus.wait_until(finished, timeout)
        return handle.result

    def cancel(self, handle: GoalHandle, timeout: float = REQUEST_TIMEOUT) -> CancelCode | None:
        """Ask the server to cancel; its answer, or None if it did not answer in time."""
        key = self.keys.action(handle.action.value, "cancel")
        try:
            return self.bus.request(
                key,
                CancelRequest(handle.goal_id, self.client_id, self.credential.secret),
                CancelResponse,
                timeout,
            ).code
        except (BusError, MessageError):
            return None

    def fetch_result(
        self, action: ActionName, goal_id: str, timeout: float = REQUEST_TIMEOUT
    ) -> ResultResponse | None:
        """Fetch a result from the server (e.g. after a reconnect); None if no answer."""
        key = self.keys.action(action.value, "get_result")
        try:
            return self.bus.request(key, ResultRequest(goal_id), ResultResponse, timeout)
        except (BusError, MessageError):
            return None

    def acquire_lease(self, timeout: float = REQUEST_TIMEOUT) -> int:
        """Take the robot's lease and keep renewing it until this client closes; its grant
        number (asking while holding it returns the same number; one that grew by more
        than one means another planner held the robot in between).

        Raises RobotInUseError naming the holder if another planner has it,
        RequestRefusedError if the robot answers but does not grant it (the reason is in the
        message), BusError if it does not answer.
        """
        request = LeaseRequest(self.client_id, LeaseAction.ACQUIRE, self.credential.secret)
        grace = time.monotonic() + TOKEN_GRACE
        while True:
            reply = self._ask_lease(request, timeout)
            # refused with nobody holding it: our token may not have reached the robot yet
            if reply.granted or reply.holder or time.monotonic() > grace:
                break
            time.sleep(TOKEN_RETRY)
        if not reply.granted:
            if reply.holder and reply.holder != self.client_id:
                raise RobotInUseError(in_use_message(reply.holder))
            why = f": {reply.reason}" if reply.reason else ""
            raise RequestRefusedError(f"the robot did not grant its lease to {self.client_id}{why}")
        fresh = (reply.grant, reply.instance) != (self.lease_grant, self.lease_instance)
        self.lease_grant, self.lease_instance, self.lease_lost = reply.grant, reply.instance, ""
        if fresh or self._renewer is None or not self._renewer.is_alive():
            # a new grant gets a renewer of its own: one still running may be about to
            # give up the grant that ended
            self._renewals += 1
            self._renewer = threading.Thread(
                target=self._renew,
                args=(reply.term, self._renewals),
                name="lease-renewal",
                daemon=True,
            )
            self._renewer.start()
        return reply.grant

    def _ask_lease(self, request: LeaseRequest, timeout: float) -> LeaseResponse:
        try:
            return self.bus.request(self.keys.lease, request, LeaseResponse, timeout)
        except MessageError as exc:
            raise BusError(f"bad lease reply from the robot: {exc}") from None

    def release_lease(self, timeout: float = REQUEST_TIMEOUT) -> None:
        """Give the lease back (it also ends when this client closes); BusError if the
        robot does not answer."""
        self._closing.set()
        if self._renewer is not None:
            self._renewer.join()
            self._renewer = None
        self._closing.clear()
        request = LeaseRequest(self.client_id, LeaseAction.RELEASE, self.credential.secret)
        self._ask_lease(request, timeout)
        self.lease_grant = 0

    def _renew(self, term: float, generation: int) -> None:
        """RENEW at a third of the term. A robot that is away is asked again at the next
        period. A lease that ended meanwhile (this process was stopped past the term, or
        another planner took the robot) is not taken again here: `lease_lost` says why, and
        whoever calls `acquire_lease` again learns from the grant number what happened."""
        request = LeaseRequest(self.client_id, LeaseAction.RENEW, self.credential.secret)
        while not self._closing.wait(period := max(term / 3.0, MIN_RENEW_PERIOD)):
            if generation != self._renewals:
                return  # a newer grant has its own renewer
            try:
                reply = self._ask_lease(request, min(period, REQUEST_TIMEOUT))
            except BusError:
                continue  # away: next period
            if generation != self._renewals:
                return
            if not reply.granted:
                self.lease_lost = (
                    in_use_message(reply.holder)
                    if reply.holder and reply.holder != self.client_id
                    else reply.reason or "the lease ended"
                )
                return
            term = reply.term or term

    def wait_for_robot_since(self, since: float, timeout: float) -> bool:
        """Wait up to `timeout` [s] until the server's token is up and a joint state arrived
        after `since` (a `time.monotonic()` value): the robot is back and ticking."""
        return self.bus.wait_until(
            lambda: self._server_alive and self._state_received_wall > since, timeout
        )

    def resume(self, handle: GoalHandle, timeout: float = REQUEST_TIMEOUT) -> bool:
        """Take up again a goal that ended LOST here, once the robot is back.

        True if the server still knows it: its result replaces LOST (None again while it
        still runs, so the live result is taken when it comes). False if the server has
        never heard of it or does not answer; the handle stays LOST then.
        """
        if handle.result is None or handle.result.status is not GoalStatus.LOST:
            return True
        lost = handle.result
        with self._lock:
            handle.result = None  # from now on a published result settles it
        response = self.fetch_result(handle.action, handle.goal_id, timeout)
        if response is None or not response.known:
            with self._lock:
                if handle.result is None:
                    handle.result = lost
            return False
        if response.result is not None:
            self._settle(response.result)  # it ended while we could not see it
        self._last_state_wall = time.monotonic()
        return True

    def wait_for_server(self, timeout: float) -> bool:
        """Wait until the server's token and a joint state have been seen."""
        return self.bus.wait_until(
            lambda: self._server_alive and self.last_state is not None, timeout
        )
