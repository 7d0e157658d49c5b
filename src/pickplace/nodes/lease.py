"""One planner at a time: the robot's lease, tied to its holder's liveliness.

A planner (a demo, `pickplace move`) asks for the lease on `pickplace/<robot>/lease` with its
client id. It is granted when nobody holds it (or the asker already does) and the asker's
liveliness token is up; it ends when the holder gives it back or its token vanishes (the
process ended or lost the network). While it is held, only the holder may replace the world
or send goals; anyone else is told `robot in use by <holder>`. The robot side declares the
token `pickplace/<robot>/alive/lease/<holder>`, so anyone who may watch liveliness (an
observer too) sees who holds it.
"""

from __future__ import annotations

import threading

from pickplace.comm.bus import Bus, Closeable, Keys
from pickplace.comm.messages import LeaseAction, LeaseRequest, LeaseResponse

TOKEN_GRACE = 0.5  # [s] wall a request waits for its client's liveliness token


def in_use_message(holder: str) -> str:
    """The one wording of a refusal because someone else holds the lease."""
    return f"robot in use by {holder}"


class LeaseKeeper:
    """The robot side of the lease; `holder` is the client id holding it ("" for none)."""

    def __init__(self, bus: Bus, keys: Keys) -> None:
        self.bus = bus
        self.keys = keys
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._alive: set[str] = set()
        self._holder = ""
        self._holder_token: Closeable | None = None
        self._handles: list[Closeable] = [
            bus.watch_tokens(keys.clients_alive, self._on_client_token),
            bus.serve(keys.lease, LeaseRequest, self._on_request),
        ]

    @property
    def holder(self) -> str:
        """Client id of the lease holder, "" when free."""
        with self._lock:
            return self._holder

    def refusal(self, client_id: str) -> str:
        """Why `client_id` may not act now ("" if it may: it holds the lease, or nobody does)."""
        with self._lock:
            if self._holder and self._holder != client_id:
                return in_use_message(self._holder)
            return ""

    def may_change_world(self, client_id: str) -> str:
        """Why `client_id` may not replace the world ("" if it holds the lease)."""
        with self._lock:
            if self._holder == client_id and client_id:
                return ""
            if self._holder:
                return in_use_message(self._holder)
            return "take the robot's lease before changing its world"

    def _on_request(self, request: LeaseRequest) -> LeaseResponse:
        client = request.client_id
        with self._lock:
            if request.action is LeaseAction.RELEASE:
                if self._holder == client:
                    self._end()
                return LeaseResponse(False, self._holder)
            # the asker's token and this request travel separately: give it a moment
            self._changed.wait_for(lambda: client in self._alive, TOKEN_GRACE)
            if not client or client not in self._alive:
                return LeaseResponse(False, self._holder)
            if self._holder and self._holder != client:
                return LeaseResponse(False, self._holder)
            if not self._holder:
                self._holder = client
                self._holder_token = self.bus.declare_token(self.keys.lease_holder(client))
            return LeaseResponse(True, self._holder)

    def _end(self) -> None:
        """Free the lease (lock held)."""
        self._holder = ""
        if self._holder_token is not None:
            self._holder_token.close()
            self._holder_token = None

    def _on_client_token(self, key: str, alive: bool) -> None:
        client = key.rsplit("/", 1)[-1]
        with self._lock:
            if alive:
                self._alive.add(client)
                self._changed.notify_all()
                return
            self._alive.discard(client)
            if self._holder == client:
                self._end()

    def close(self) -> None:
        """Stop serving; the holder's token goes too."""
        for handle in reversed(self._handles):
            handle.close()
        self._handles.clear()
        with self._lock:
            self._end()
