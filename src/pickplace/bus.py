"""The bus between nodes: publish/subscribe, request/reply and liveliness tokens.

Two implementations share this interface: `LocalBus` (in process: callbacks run inline, in
order, so a run is deterministic and as fast as the simulation) and `ZenohBus` (separate
processes or machines, in `pickplace.zenoh_bus`). Node code only sees `Bus`.

Waiting is part of the interface: `wait_until(predicate, timeout)` returns when the predicate
holds. On the local bus it drives the registered spinners (the robot's tick) meanwhile; on
Zenoh it sleeps until a message arrives. Every wait has a deadline.
"""

from __future__ import annotations

import abc
import re
import time
from collections.abc import Callable

from pickplace.errors import ConfigError, PickPlaceError

_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


class BusError(PickPlaceError):
    """A request found no server or got no answer before its deadline."""


class Closeable(abc.ABC):
    """A subscription, server, token or spinner that ends when closed."""

    @abc.abstractmethod
    def close(self) -> None:
        """Stop it; closing twice is harmless."""


class _Callback(Closeable):
    def __init__(self, on_close: Callable[[], None]) -> None:
        self._on_close: Callable[[], None] | None = on_close

    def close(self) -> None:
        if self._on_close is not None:
            on_close, self._on_close = self._on_close, None
            on_close()


class Keys:
    """Key expressions of one robot: `pickplace/<robot>/...`, so robots can share a network."""

    def __init__(self, robot: str) -> None:
        if not _NAME.fullmatch(robot):  # match() would let a trailing newline through
            raise ConfigError(f"robot name {robot!r} must be 1-64 letters, digits, '_' or '-'")
        self.robot = robot
        self.root = f"pickplace/{robot}"
        self.joint_state = f"{self.root}/joint_state"
        self.clock = f"{self.root}/clock"
        self.joint_command = f"{self.root}/joint_command"
        self.grip_command = f"{self.root}/grip_command"
        self.world = f"{self.root}/world"
        self.task_cancel = f"{self.root}/task/cancel"
        self.lease = f"{self.root}/lease"
        self.lease_holders = f"{self.root}/alive/lease/*"
        self.server_alive = f"{self.root}/alive/motion_server"
        self.clients_alive = f"{self.root}/alive/client/*"

    def client_alive(self, client_id: str) -> str:
        """Liveliness token key of one client."""
        return f"{self.root}/alive/client/{client_id}"

    def lease_holder(self, client_id: str) -> str:
        """Liveliness token key the robot declares for its lease holder."""
        return f"{self.root}/alive/lease/{client_id}"

    def action(self, name: str, part: str) -> str:
        """Key of one part (send_goal, cancel, get_result, feedback, result) of an action."""
        return f"{self.root}/action/{name}/{part}"


def key_matches(pattern: str, key: str) -> bool:
    """Zenoh-style match: '*' is one chunk, '**' any number of chunks."""
    p, k = pattern.split("/"), key.split("/")

    def match(i: int, j: int) -> bool:
        if i == len(p):
            return j == len(k)
        if p[i] == "**":
            return any(match(i + 1, jj) for jj in range(j, len(k) + 1))
        if j == len(k):
            return False
        return (p[i] == "*" or p[i] == k[j]) and match(i + 1, j + 1)

    return match(0, 0)


class Bus(abc.ABC):
    """What nodes use to talk; see the module docstring."""

    @abc.abstractmethod
    def publish(self, key: str, data: bytes) -> None:
        """Send `data` to every subscriber of `key`."""

    @abc.abstractmethod
    def subscribe(self, key: str, callback: Callable[[bytes], None]) -> Closeable:
        """Call `callback(data)` for each message published on `key`."""

    @abc.abstractmethod
    def serve(self, key: str, handler: Callable[[bytes], bytes]) -> Closeable:
        """Answer each request on `key` with `handler(data)`."""

    @abc.abstractmethod
    def request(self, key: str, data: bytes, timeout: float) -> bytes:
        """The reply of the server on `key`; `BusError` if none within `timeout` [s]."""

    @abc.abstractmethod
    def declare_token(self, key: str) -> Closeable:
        """Announce that this node is alive under `key` until closed (or the process dies)."""

    @abc.abstractmethod
    def watch_tokens(self, pattern: str, callback: Callable[[str, bool], None]) -> Closeable:
        """Call `callback(key, alive)` for tokens matching `pattern`, existing ones first."""

    @abc.abstractmethod
    def wait_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Wait until `predicate()` holds (True) or `timeout` [s] of wall time passed (False)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release everything this bus holds."""

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LocalBus(Bus):
    """In-process bus: callbacks run inline in registration order; deterministic."""

    def __init__(self) -> None:
        self._subscribers: dict[str, list[Callable[[bytes], None]]] = {}
        self._servers: dict[str, Callable[[bytes], bytes]] = {}
        self._tokens: dict[str, int] = {}
        self._watchers: list[tuple[str, Callable[[str, bool], None]]] = []
        self._spinners: list[Callable[[], None]] = []

    def publish(self, key: str, data: bytes) -> None:
        for callback in list(self._subscribers.get(key, ())):
            callback(data)

    def subscribe(self, key: str, callback: Callable[[bytes], None]) -> Closeable:
        self._subscribers.setdefault(key, []).append(callback)
        return _Callback(lambda: _discard(self._subscribers.get(key, []), callback))

    def serve(self, key: str, handler: Callable[[bytes], bytes]) -> Closeable:
        if key in self._servers:
            raise ConfigError(f"a server already answers on {key}")
        self._servers[key] = handler
        return _Callback(lambda: self._servers.pop(key, None))

    def request(self, key: str, data: bytes, timeout: float) -> bytes:
        handler = self._servers.get(key)
        if handler is None:
            raise BusError(f"no server answers on {key}")
        return handler(data)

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

        return _Callback(undeclare)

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
        return _Callback(lambda: _discard(self._watchers, entry))

    def add_spinner(self, spin: Callable[[], None]) -> Closeable:
        """Run `spin()` (e.g. one robot tick) each time a waiter needs the world to move on."""
        self._spinners.append(spin)
        return _Callback(lambda: _discard(self._spinners, spin))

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


def _discard(items: list, item: object) -> None:
    """Remove `item` if still there (handles may be closed after their bus)."""
    if item in items:
        items.remove(item)
