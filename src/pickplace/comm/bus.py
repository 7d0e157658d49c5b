"""The bus between nodes: publish/subscribe, request/reply and liveliness tokens.

Two implementations share this interface: `LocalBus` (in process: callbacks run inline, in
order, so a run is deterministic and as fast as the simulation) and `ZenohBus` (separate
processes or machines, in `pickplace.comm.zenoh_bus`). Node code only sees `Bus`.

Waiting is part of the interface: `wait_until(predicate, timeout)` returns when the predicate
holds. On the local bus it drives the registered spinners (the robot's tick) meanwhile; on
Zenoh it sleeps until a message arrives. Every wait has a deadline.
"""

from __future__ import annotations

import abc
import re
from collections.abc import Callable
from typing import Any, TypeVar

from pickplace.comm.link import LINKED, LinkDiagnosis
from pickplace.comm.messages import ErrorReply
from pickplace.errors import ConfigError, PickPlaceError

_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


M = TypeVar("M")  # a message type

Message = Any  # a frozen msgspec Struct from `pickplace.comm.messages`


class BusError(PickPlaceError):
    """A request found no server or got no answer before its deadline."""


class RequestRefusedError(BusError):
    """The request is not a valid message: refused before it was sent, or by the server."""


class Closeable(abc.ABC):
    """A subscription, server, token or spinner that ends when closed."""

    @abc.abstractmethod
    def close(self) -> None:
        """Stop it; closing twice is harmless."""


class CallbackHandle(Closeable):
    """A handle that runs `on_close` once, when first closed."""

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
    def publish(self, key: str, message: Message) -> None:
        """Send `message` to every subscriber of `key`."""

    @abc.abstractmethod
    def subscribe(self, key: str, kind: type[M], callback: Callable[[M], None]) -> Closeable:
        """Call `callback(message)` for each valid `kind` message published on `key`."""

    @abc.abstractmethod
    def serve(self, key: str, kind: type[M], handler: Callable[[M], Message]) -> Closeable:
        """Answer each `kind` request on `key` with `handler(request)`.

        A request that is not a valid `kind` is answered with an `ErrorReply` saying why.
        """

    @abc.abstractmethod
    def request(self, key: str, message: Message, reply_kind: type[M], timeout: float) -> M:
        """The server's `reply_kind` answer on `key`.

        Raises `BusError` if none came within `timeout` [s], `RequestRefusedError` if the
        server answered with an `ErrorReply`, and `MessageError` if the answer is not a
        valid `reply_kind`.
        """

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

    def link_diagnosis(self) -> LinkDiagnosis:
        """Why a peer may not have answered: whether anything answered at the connect
        endpoints, and a phrase for an error line (LINKED in process, or while a network
        link is up)."""
        return LINKED

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def refused(reply: object) -> None:
    """Raise `RequestRefusedError` if `reply` is an `ErrorReply`."""
    if isinstance(reply, ErrorReply):
        raise RequestRefusedError(f"the server refused the request: {reply.message}")
