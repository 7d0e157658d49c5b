"""`Bus` in one process: the message objects themselves, handed over inline and in order.

Nothing is delivered encoded: messages are frozen msgspec Structs of plain values, so every
subscriber can share one object. A request meets the same field checks as over Zenoh
(`codec.check`: encoded and read back, it must come back equal), so a server sees the same
requests on both buses. A waiter drives the registered spinners (the robot's tick), so a run
is deterministic and goes as fast as the simulation.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from pickplace.comm.bus import (
    Bus,
    BusError,
    CallbackHandle,
    Closeable,
    M,
    Message,
    key_matches,
    refused,
)
from pickplace.comm.codec import check
from pickplace.comm.messages import ErrorReply, MessageError
from pickplace.errors import ConfigError


class LocalBus(Bus):
    """In-process bus: callbacks run inline in registration order; deterministic."""

    def __init__(self) -> None:
        self._subscribers: dict[str, list[tuple[type, Callable[[Any], None]]]] = {}
        self._servers: dict[str, tuple[type, Callable[[Any], Message]]] = {}
        self._tokens: dict[str, int] = {}
        self._watchers: list[tuple[str, Callable[[str, bool], None]]] = []
        self._spinners: list[Callable[[], object]] = []

    def publish(self, key: str, message: Message) -> None:
        for kind, callback in list(self._subscribers.get(key, ())):
            if isinstance(message, kind):
                callback(message)

    def subscribe(self, key: str, kind: type[M], callback: Callable[[M], None]) -> Closeable:
        entry: tuple[type, Callable[[Any], None]] = (kind, callback)
        self._subscribers.setdefault(key, []).append(entry)
        return CallbackHandle(lambda: _discard(self._subscribers.get(key, []), entry))

    def serve(self, key: str, kind: type[M], handler: Callable[[M], Message]) -> Closeable:
        if key in self._servers:
            raise ConfigError(f"a server already answers on {key}")
        self._servers[key] = (kind, handler)
        return CallbackHandle(lambda: _forget(self._servers, key))

    def answer(self, key: str, message: Message) -> Message:
        """The local server's reply to `message`, an ErrorReply included (for a bridge that
        passes refusals on as they are); BusError if no server answers on `key`."""
        server = self._servers.get(key)
        if server is None:
            raise BusError(f"no server answers on {key}")
        kind, handler = server
        if not isinstance(message, kind):
            return ErrorReply(f"expected a {kind.__name__}, got a {type(message).__name__}")
        try:
            check(message)
        except MessageError as exc:
            return ErrorReply(str(exc))
        return handler(message)

    def request(self, key: str, message: Message, reply_kind: type[M], timeout: float) -> M:
        reply = self.answer(key, message)
        refused(reply)
        if not isinstance(reply, reply_kind):
            raise MessageError(
                f"expected a {reply_kind.__name__} reply, got a {type(reply).__name__}"
            )
        return reply

    def declare_token(self, key: str) -> Closeable:
        self._tokens[key] = self._tokens.get(key, 0) + 1
        self._notify(key, True)

        def undeclare() -> None:
            if key not in self._tokens:  # the bus was closed first
                return
            self._tokens[key] -= 1
            if self._tokens[key] == 0:
                del self._tokens[key]
                self._notify(key, False)

        return CallbackHandle(undeclare)

    def _notify(self, key: str, alive: bool) -> None:
        for pattern, callback in list(self._watchers):
            if key_matches(pattern, key):
                callback(key, alive)

    def watch_tokens(self, pattern: str, callback: Callable[[str, bool], None]) -> Closeable:
        entry = (pattern, callback)
        self._watchers.append(entry)
        for key in list(self._tokens):
            if key_matches(pattern, key):
                callback(key, True)
        return CallbackHandle(lambda: _discard(self._watchers, entry))

    def add_spinner(self, spin: Callable[[], object]) -> Closeable:
        """Run `spin()` (e.g. one robot tick) each time a waiter needs the world to move on."""
        self._spinners.append(spin)
        return CallbackHandle(lambda: _discard(self._spinners, spin))

    def wait_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not predicate():
            if not self._spinners or time.monotonic() > deadline:
                return predicate()
            for spin in list(self._spinners):
                spin()
        return True

    def close(self) -> None:
        self._subscribers.clear()
        self._servers.clear()
        self._tokens.clear()
        self._watchers.clear()
        self._spinners.clear()


def _forget(servers: dict[str, Any], key: str) -> None:
    """Drop the server on `key` if still there."""
    servers.pop(key, None)


def _discard(items: list[Any], item: object) -> None:
    """Remove `item` if still there (handles may be closed after their bus)."""
    if item in items:
        items.remove(item)
