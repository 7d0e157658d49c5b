"""One planner at a time: the robot's lease, held by renewing it.

A planner (a demo, `pickplace move`) asks for the lease on `pickplace/<robot>/lease` with its
client id and the secret that proves it (`pickplace.comm.credential`). It is granted when
nobody holds it (or the asker already does) and the asker's liveliness token is up; each
grant has a number, so a planner that takes it again learns whether someone else held it
in between. The holder keeps it by renewing it within the lease's term (the reply says how
long; the client renews at a third of it); a renewal of a lease that has ended is refused,
not a new grant. It ends when the holder gives it back, its token vanishes
(the process ended or lost the network), or a term passes without a renewal: a liveliness
token anyone could declare under a public id cannot keep a vanished holder's lease, only
its secret can. Only the holder may replace the world or send goals; anyone else is told
`robot in use by <holder>` (a goal: code IN_USE), or to take the lease first (NO_LEASE).
The robot side declares the token `pickplace/<robot>/alive/lease/<holder>`, so anyone who
may watch liveliness (an observer too) sees who holds it.
"""

from __future__ import annotations

import enum
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from pickplace.comm.bus import Bus, Closeable, Keys
from pickplace.comm.credential import proves, unproven_message
from pickplace.comm.messages import ErrorCode, LeaseAction, LeaseRequest, LeaseResponse

LEASE_TERM = 3.0  # [s] wall: a lease not renewed for this long ends
CHECK_PERIOD = 0.1  # [s] wall between two looks at the term
# [s] wall: a look this much later than planned means this process itself was stopped
# (SIGSTOP, a suspended VM); that time does not count against the holder
STALL = 1.0


NO_LEASE_MESSAGE = "take the robot's lease before sending goals"
LEASE_ENDED_MESSAGE = "the lease ended (not renewed within its term)"


class LeaseEnd(enum.Enum):
    """How a lease ended."""

    GIVEN_BACK = "given back"
    VANISHED = "its liveliness token vanished"
    NOT_RENEWED = "not renewed within its term"


def in_use_message(holder: str) -> str:
    """The one wording of a refusal because someone else holds the lease."""
    return f"robot in use by {holder}"


@dataclass(frozen=True)
class GoalRefusal:
    """Why the lease refuses a client's goal: the code the goal is rejected with (NO_LEASE
    or IN_USE; clients act on it, never on the wording) and the reason for people."""

    code: ErrorCode
    reason: str


class LeaseKeeper:
    """The robot side of the lease; `holder` is the client id holding it ("" for none).

    `on_end(holder, end)` listeners hear of every lease that ends (given back, holder
    vanished, term passed), called without the keeper's lock held.
    """

    def __init__(
        self,
        bus: Bus,
        keys: Keys,
        term: float = LEASE_TERM,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.bus = bus
        self.keys = keys
        self.term = term
        self.instance = ""  # the robot process's id (JointState.instance), told to each holder
        self._clock = clock
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self._holder = ""
        self._grants = 0  # leases granted so far (a new holder, or the same one again)
        self._renewed = 0.0  # [s] clock: when the holder last asked
        self._holder_token: Closeable | None = None
        self._listeners: list[Callable[[str, LeaseEnd], None]] = []
        self._stop = threading.Event()
        self._handles: list[Closeable] = [
            bus.watch_tokens(keys.clients_alive, self._on_client_token),
            bus.serve(keys.lease, LeaseRequest, self._on_request),
        ]
        self._watcher = threading.Thread(target=self._watch_term, name="lease-term", daemon=True)
        self._watcher.start()

    @property
    def holder(self) -> str:
        """Client id of the lease holder, "" when free."""
        with self._lock:
            return self._holder

    def on_end(self, listener: Callable[[str, LeaseEnd], None]) -> None:
        """Call `listener(holder, end)` whenever a lease ends."""
        self._listeners.append(listener)

    def goal_refusal(self, client_id: str) -> GoalRefusal | None:
        """Why `client_id` may not send goals (None if it holds the lease)."""
        with self._lock:
            if self._holder and self._holder != client_id:
                return GoalRefusal(ErrorCode.IN_USE, in_use_message(self._holder))
            if not self._holder:
                return GoalRefusal(ErrorCode.NO_LEASE, NO_LEASE_MESSAGE)
            return None

    def may_change_world(self, client_id: str, secret: str) -> str:
        """Why `client_id` may not replace the world ("" if it holds the lease and `secret`
        proves the id)."""
        with self._lock:
            if self._holder and self._holder != client_id:
                return in_use_message(self._holder)
            if not proves(client_id, secret):
                return unproven_message(client_id)
            if not self._holder:
                return "take the robot's lease before changing its world"
            return ""

    def _on_request(self, request: LeaseRequest) -> LeaseResponse:
        client = request.client_id
        ended = ""
        with self._lock:
            if not proves(client, request.secret):
                reply = LeaseResponse(False, self._holder, reason=unproven_message(client))
            elif request.action is LeaseAction.RELEASE:
                if self._holder == client:
                    ended = self._end()
                reply = LeaseResponse(False, self._holder)
            else:
                reply = self._acquire(client, renew=request.action is LeaseAction.RENEW)
        if ended:
            self._tell(ended, LeaseEnd.GIVEN_BACK)
        return reply

    def _acquire(self, client: str, renew: bool) -> LeaseResponse:
        """Grant, renew or refuse (lock held). Never waits: Zenoh answers requests one at a
        time, so a wait here would be everyone's (the client asks again if its token has
        not reached the robot yet)."""
        if client not in self._alive:
            why = f"client {client} holds no liveliness token ({self.keys.client_alive(client)})"
            return LeaseResponse(False, self._holder, reason=why)
        if self._holder and self._holder != client:
            return LeaseResponse(False, self._holder)
        if not self._holder:
            if renew:  # it ended meanwhile: the holder must know, so it is not taken again
                return LeaseResponse(False, "", reason=LEASE_ENDED_MESSAGE)
            self._holder = client
            self._grants += 1
            self._holder_token = self.bus.declare_token(self.keys.lease_holder(client))
        self._renewed = self._clock()
        return LeaseResponse(
            True, self._holder, self.term, grant=self._grants, instance=self.instance
        )

    def _end(self) -> str:
        """Free the lease (lock held); the holder it had, "" if none."""
        holder, self._holder = self._holder, ""
        if self._holder_token is not None:
            self._holder_token.close()
            self._holder_token = None
        return holder

    def _tell(self, holder: str, end: LeaseEnd) -> None:
        for listener in self._listeners:
            listener(holder, end)

    def _on_client_token(self, key: str, alive: bool) -> None:
        client = key.rsplit("/", 1)[-1]
        ended = ""
        with self._lock:
            if alive:
                self._alive.add(client)
                return
            self._alive.discard(client)
            if self._holder == client:
                ended = self._end()
        if ended:
            self._tell(ended, LeaseEnd.VANISHED)

    def _watch_term(self) -> None:
        last = self._clock()
        while not self._stop.wait(CHECK_PERIOD):
            now = self._clock()
            ended = ""
            with self._lock:
                if now - last > STALL:
                    self._renewed = now  # this process was stopped, not the holder
                elif self._holder and now - self._renewed > self.term:
                    ended = self._end()
            last = now
            if ended:
                self._tell(ended, LeaseEnd.NOT_RENEWED)

    def close(self) -> None:
        """Stop serving; the holder's token goes too."""
        self._stop.set()
        self._watcher.join()
        for handle in reversed(self._handles):
            handle.close()
        self._handles.clear()
        with self._lock:
            self._end()
