"""The TaskRunner's MotionPort on a real MotionClient (in process or over Zenoh).

Losing the robot is an outcome, not an error. When a goal ends LOST (the server's token went,
or the robot fell silent) or a goal gets no answer, the port waits for the robot to come back
for up to `reconnect` seconds, checking with bounded exponential back-off (never a burst of
retries in one millisecond):
- back as the same instance (it was stopped or the network broke): the goal is taken up
  again from the server (its live result, or the one it kept), and the task goes on;
- back as a new instance (a restart: the world it simulated is gone), or not back in time:
  the outcome is ROBOT_GONE with `robot restarted` or `robot lost`, and the runner ends the
  task with that reason for every brick not yet placed.
The lease is handled the same way: a goal refused or aborted because this planner's lease
ended (it was stopped past the lease's term) takes the lease again and is sent again; if
another planner holds the robot, or held it meanwhile (the grant number jumped), or the
lease comes from a new robot run, the outcome is ROBOT_GONE with `lease lost: ...` or
`robot restarted`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from pickplace.comm.bus import BusError, RequestRefusedError
from pickplace.comm.messages import ErrorCode, GoalStatus
from pickplace.errors import RobotInUseError
from pickplace.nodes.motion_client import REQUEST_TIMEOUT, GoalHandle, MotionClient
from pickplace.task.runner import Motion, Outcome, OutcomeStatus

LOST_CANCEL_TIMEOUT = 0.5  # [s] wall: how long a lost goal's best-effort cancel may wait
CANCEL_WAIT = 2.0  # [s] wall: for a canceled goal's final result
RECONNECT = 5.0  # [s] wall: how long to wait for a vanished robot by default
FIRST_BACKOFF = 0.05  # [s] wall: the first wait between checks; doubles each time
MAX_BACKOFF = 1.0  # [s] wall: the longest wait between two checks
LEASE_RETRY = 0.2  # [s] wall between two asks for the lease after a reconnect
ROBOT_LOST = "robot lost"
ROBOT_RESTARTED = "robot restarted"
LEASE_LOST = "lease lost"  # another planner has, or had, the robot: the task is over


@dataclass
class PortGoal:
    """The port's token: the motion and the handle of its current goal (re-sent after a
    robot came back from a goal that got no answer)."""

    motion: Motion
    handle: GoalHandle
    # [s] monotonic: since when its goal has gone unanswered (None: it was answered)
    unanswered_since: float | None = None


def backoff_delays(window: float) -> list[float]:
    """Waits [s] between checks for a vanished robot: FIRST_BACKOFF doubling up to
    MAX_BACKOFF, summing to `window` (the last one shortened)."""
    delays: list[float] = []
    delay, total = FIRST_BACKOFF, 0.0
    while total < window - 1e-9:
        step = min(delay, window - total)
        delays.append(step)
        total += step
        delay = min(2 * delay, MAX_BACKOFF)
    return delays


class ClientPort:
    """Sends each motion as an action goal and turns its result into an `Outcome`."""

    def __init__(
        self,
        client: MotionClient,
        reconnect: float = RECONNECT,
        on_event: Callable[[str], None] | None = None,
    ) -> None:
        if not reconnect >= 0:
            raise ValueError(f"reconnect must be >= 0, got {reconnect}")
        self.client = client
        self.reconnect = reconnect
        self.on_event = on_event  # one line per loss and return of the robot
        state = client.last_state
        self.instance = state.instance if state is not None else ""  # the robot we set up
        self._t = state.t if state is not None else 0.0  # [s] its last simulated time
        self.reconnects = 0  # times the robot came back as the same instance
        self.grant = client.lease_grant  # the robot's number of our lease (0: none yet)
        self.lease_lost = False  # another planner took the robot, or had it, while we were away

    def start(self, motion: Motion) -> PortGoal:
        """Send the motion's goal; returns its token."""
        return PortGoal(motion, self.client.send(motion.action, motion.goal))

    @staticmethod
    def _outcome(handle: GoalHandle) -> Outcome | None:
        if not handle.accepted:
            return Outcome(OutcomeStatus.REJECTED, handle.code, handle.reason)
        result = handle.result
        if result is None:
            return None
        return Outcome(OutcomeStatus.of(result.status), result.code, result.message)

    def take_robot(self, set_up: Callable[[], object]) -> str:
        """A task's first contact: take the lease, then `set_up` the robot's world (which
        raises BusError when the robot does not answer). A robot that stops answering
        meanwhile is waited for as in a task (up to `reconnect` [s] in all, with back-off)
        and asked again; one that comes back as a new instance is simply taken, since
        nothing of its world was used yet. "" once both are done, else ROBOT_LOST.
        RobotInUseError (another planner has it) and refusals (RequestRefusedError) pass.
        """
        delays = iter(backoff_delays(self.reconnect))  # then MAX_BACKOFF to the deadline
        deadline: float | None = None  # [s] monotonic: the window's end, from the first loss
        while True:
            try:
                self.grant = self.client.acquire_lease()
                set_up()
                break
            except RequestRefusedError:
                raise
            except BusError as exc:
                lost = time.monotonic()
                if deadline is None:
                    deadline = lost + self.reconnect
                    self._say(
                        f"robot gone while being taken ({exc}): waiting up to "
                        f"{self.reconnect:g} s for it"
                    )
                # wait for it to tick again, then ask again: paced by the back-off even
                # when it ticks all along (it may tick and not answer), until the deadline
                while True:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        self._say(f"robot did not answer within {self.reconnect:g} s: lost")
                        return ROBOT_LOST
                    pause = min(next(delays, MAX_BACKOFF), remaining)
                    start = time.monotonic()
                    if self.client.wait_for_robot_since(lost, pause):
                        time.sleep(max(0.0, pause - (time.monotonic() - start)))
                        break
        instance = self.client.lease_instance
        if instance and instance != self.instance:
            if self.instance:
                self._say("the robot came back as a new instance before the task began")
            self.instance = instance
        if deadline is not None:
            self.reconnects += 1
            self._say("robot back: taken, the task begins")
        return ""

    def _await_robot(self, since: float) -> str:
        """Wait for the robot after losing it at `since` (monotonic): "" when it is back as
        the same instance, else ROBOT_RESTARTED or ROBOT_LOST."""
        self._say(f"robot gone: waiting up to {self.reconnect:g} s for it")
        start = time.monotonic()
        for delay in backoff_delays(self.reconnect):
            if self.client.wait_for_robot_since(since, delay):
                state = self.client.last_state
                waited = time.monotonic() - start
                # the lease's answer comes from the live robot; a state may be one the
                # dead one sent before this process (stopped meanwhile) could read it
                why = ROBOT_RESTARTED if state is None or state.instance != self.instance else ""
                why = why or self._retake_lease()
                if why == ROBOT_RESTARTED:
                    self._say(f"robot back after {waited:.1f} s as a new instance: restarted")
                    return why
                if not why:
                    self.reconnects += 1
                    self._say(f"robot back after {waited:.1f} s as the same instance: resuming")
                return why
        self._say(f"robot not back within {self.reconnect:g} s: lost")
        return ROBOT_LOST

    def _retake_lease(self) -> str:
        """Take the lease again (it ended while this planner could not renew it): "" if held
        and nobody else held it in between (the grant number went up by one at most), else
        why not: another planner took the robot, or had it meanwhile (the bricks may have
        moved), or the robot did not see this client's token again within the window."""
        deadline = time.monotonic() + self.reconnect
        while True:
            try:
                grant = self.client.acquire_lease()
                break
            except RobotInUseError as exc:
                self.lease_lost = True
                self._say(f"{LEASE_LOST} while away: {exc}")
                return f"{LEASE_LOST} while away: {exc}"
            except BusError:
                # refused while our token is not back at the robot yet: ask again shortly
                if time.monotonic() > deadline:
                    return ROBOT_LOST
                time.sleep(LEASE_RETRY)
        if self.instance and self.client.lease_instance != self.instance:
            return ROBOT_RESTARTED  # a new robot run: the world it simulated is gone
        if grant > self.grant + 1:
            self.lease_lost = True
            why = f"{LEASE_LOST} while away: another planner had the robot meanwhile"
            self._say(why)
            return why
        if grant != self.grant:
            self._say("the lease ended while this planner was away; nobody took it: resuming")
        self.grant = grant
        return ""

    def _say(self, line: str) -> None:
        if self.on_event is not None:
            self.on_event(line)

    def _gone(self, why: str, handle: GoalHandle) -> Outcome:
        detail = handle.result.message if handle.result is not None else handle.reason
        code = ErrorCode.IN_USE if self.lease_lost else ErrorCode.SERVER_LOST
        return Outcome(OutcomeStatus.ROBOT_GONE, code, f"{why} ({detail})")

    def poll(self, token: PortGoal, timeout: float) -> Outcome | None:
        """The outcome if the goal ended within `timeout` [s] wall, else None."""
        handle = token.handle
        if not handle.accepted and handle.code is ErrorCode.NO_LEASE:
            return self._after_lease_end(token)
        if not handle.accepted and handle.code is ErrorCode.IN_USE:
            # another planner holds the robot now: no motion of ours can run any more
            why = f"{LEASE_LOST}: {handle.reason}"
            self._say(why)
            return Outcome(OutcomeStatus.ROBOT_GONE, ErrorCode.IN_USE, why)
        if not handle.accepted and handle.code is ErrorCode.SERVER_LOST:
            # no answer to the goal: the robot is gone, or going; wait for it, then re-send.
            # One window in all: a robot that ticks but never answers goals is lost too
            now = time.monotonic()
            if token.unanswered_since is None:
                token.unanswered_since = now
            elif now - token.unanswered_since > self.reconnect:
                self._say(f"robot answered no goal within {self.reconnect:g} s: lost")
                return self._gone(ROBOT_LOST, handle)
            why = self._await_robot(now)
            if why:
                return self._gone(why, handle)
            token.handle = self.client.send(token.motion.action, token.motion.goal)
            return None
        if handle.accepted:
            token.unanswered_since = None
        if handle.accepted and handle.result is None:
            self.client.wait(handle, timeout)
            if handle.result is not None and handle.result.status is GoalStatus.LOST:
                why = self._await_robot(time.monotonic())
                if why:
                    return self._gone(why, handle)
                # the robot is back and ticking, but one just woken (SIGCONT) may answer
                # late while it catches up: its answer gets the whole window, not the 2 s of
                # a request (given up, the goal would still run there and a retry be BUSY)
                if self.client.resume(handle, timeout=max(REQUEST_TIMEOUT, self.reconnect)):
                    return self._outcome(handle)  # None while it still runs
                # the server forgot it (or never answered): cancel it, best effort, so a
                # retry is not BUSY
                self.client.cancel(handle, timeout=LOST_CANCEL_TIMEOUT)
        if handle.result is not None and handle.result.code is ErrorCode.LEASE_ENDED:
            return self._after_lease_end(token)
        return self._outcome(handle)

    def _after_lease_end(self, token: PortGoal) -> Outcome | None:
        """Our lease ended while this planner could not renew it (it was stopped, or the
        robot did not hear from it for a term), and the goal was refused or aborted for
        that alone: take the lease again if nobody else had it and send the goal again
        (None: it runs), else end the task (ROBOT_GONE, `lease lost ...`)."""
        why = self._retake_lease()
        if why == ROBOT_RESTARTED:
            self._say("the robot that granted the lease again is a new instance: restarted")
        if why:
            return self._gone(why, token.handle)
        token.handle = self.client.send(token.motion.action, token.motion.goal)
        return None

    def cancel(self, token: PortGoal) -> Outcome:
        """Cancel the goal and wait (bounded) for its final outcome."""
        handle = token.handle
        if handle.accepted and handle.result is None:
            self.client.cancel(handle)
            self.client.wait(handle, CANCEL_WAIT)
        return self._outcome(handle) or Outcome(OutcomeStatus.LOST, handle.code, "no result")

    def now(self) -> float:
        """[s] the robot's simulated time from its last joint state (a restarted robot's
        clock starts again from zero: the time stays the original instance's last)."""
        state = self.client.last_state
        if state is not None and (not self.instance or state.instance == self.instance):
            self._t = state.t
        return self._t
