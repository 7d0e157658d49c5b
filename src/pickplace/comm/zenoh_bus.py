"""`Bus` over Zenoh: peer sessions between processes or machines.

Endpoints come from CLI flags (`--listen tcp/0.0.0.0:7447`, `--connect tcp/HOST:7447`) or a
Zenoh JSON5 config file for everything else (TLS included). Multicast scouting is off unless
asked for, so nothing leaves the machine unless an endpoint says so. Callbacks run on
Zenoh's threads; `wait_until` sleeps on a condition that every delivery notifies.
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from pickplace.comm.bus import (
    Bus,
    BusError,
    CallbackHandle,
    Closeable,
    M,
    Message,
    RequestRefusedError,
    refused,
)
from pickplace.comm.codec import check, decode, encode
from pickplace.comm.endpoint import EndpointRole, check_endpoint
from pickplace.comm.messages import ErrorReply, MessageError
from pickplace.errors import ConfigError
from pickplace.files import check_json5_nesting, read_text

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ZenohOptions:
    """How to open the session."""

    listen: tuple[str, ...] = ()  # endpoints to listen on, e.g. "tcp/127.0.0.1:7447"
    connect: tuple[str, ...] = ()  # endpoints of peers to connect to
    config_file: str | None = None  # Zenoh JSON5 config; flags above are applied on top
    multicast_scouting: bool = False

    def __post_init__(self) -> None:
        for endpoint in self.listen:
            check_endpoint(endpoint, EndpointRole.LISTEN)
        for endpoint in self.connect:
            check_endpoint(endpoint, EndpointRole.CONNECT)


def _one_line(error: Exception) -> str:
    """Zenoh's (often multi-line, Rust-formatted) error text as one short line."""
    text = " ".join(str(error).split())
    return text if len(text) <= 300 else text[:297] + "..."


def _config(options: ZenohOptions) -> zenoh.Config:
    try:
        if options.config_file is not None:
            # read here, not by Zenoh: only a bounded regular file, not too deeply nested
            text = read_text(options.config_file, "Zenoh config", ConfigError)
            check_json5_nesting(text, options.config_file, "Zenoh config", ConfigError)
            config = zenoh.Config.from_json5(text)
        else:
            config = zenoh.Config()
            config.insert_json5("mode", json.dumps("peer"))
        config.insert_json5("scouting/multicast/enabled", json.dumps(options.multicast_scouting))
        if options.listen or options.config_file is None:
            # a peer without listen endpoints would listen on every interface by default
            config.insert_json5("listen/endpoints", json.dumps(list(options.listen)))
        if options.connect:
            config.insert_json5("connect/endpoints", json.dumps(list(options.connect)))
    except zenoh.ZError as exc:
        where = f"{options.config_file}: " if options.config_file is not None else ""
        raise ConfigError(f"{where}invalid Zenoh configuration: {_one_line(exc)}") from None
    return config


class ZenohBus(Bus):
    """A Zenoh peer session behind the `Bus` interface; close it (or use `with`)."""

    def __init__(self, options: ZenohOptions) -> None:
        config = _config(options)
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise ConfigError(f"cannot open Zenoh session: {_one_line(exc)}") from None
        self._changed = threading.Condition()
        self._entities: list[Closeable] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()

    def _delivered(self) -> None:
        with self._changed:
            self._changed.notify_all()

    def _keep(self, entity: Any) -> Closeable:  # a declared Zenoh entity
        handle = CallbackHandle(entity.undeclare)
        self._entities.append(handle)
        return handle

    def publish(self, key: str, message: Message) -> None:
        self.publish_bytes(key, encode(message))

    def publish_bytes(self, key: str, data: bytes) -> None:
        """Put raw bytes on `key` (tools and tests that speak the wire format themselves)."""
        with self._lock:
            publisher = self._publishers.get(key)
            if publisher is None:
                # BLOCK, not the default DROP: a result is sent once and must not be lost.
                # express: sent at once, not held for a batch; batching the 500 states/s of
                # a fast robot delayed goal replies that shared the link by up to ~1 ms
                publisher = self._session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK, express=True
                )
                self._publishers[key] = publisher
        publisher.put(data)

    def subscribe(self, key: str, kind: type[M], callback: Callable[[M], None]) -> Closeable:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                message = decode(sample.payload.to_bytes(), kind)
            except MessageError as exc:  # a malformed packet is dropped, never a crash
                log.debug("dropped a packet on %s: %s", key, exc)
                return
            try:
                callback(message)
            except Exception:  # a bad callback must not kill Zenoh's thread
                log.exception("subscriber callback on %s failed", key)
            finally:
                self._delivered()

        return self._keep(self._session.declare_subscriber(key, on_sample))

    def serve(self, key: str, kind: type[M], handler: Callable[[M], Message]) -> Closeable:
        def on_query(query: zenoh.Query) -> None:
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                try:
                    reply = handler(decode(payload, kind))
                except MessageError as exc:
                    reply = ErrorReply(str(exc))
                query.reply(query.key_expr, encode(reply), express=True)
            except Exception:
                log.exception("request handler on %s failed", key)
            finally:
                self._delivered()

        return self._keep(self._session.declare_queryable(key, on_query))

    def request(self, key: str, message: Message, reply_kind: type[M], timeout: float) -> M:
        try:
            check(message)  # what the server would refuse is refused here, before sending
            request = encode(message)
        except MessageError as exc:
            raise RequestRefusedError(f"the request was not sent: {exc}") from None
        data = self.request_bytes(key, request, timeout)
        try:
            return decode(data, reply_kind)
        except MessageError as first:
            try:
                error = decode(data, ErrorReply)
            except MessageError:
                raise first from None  # neither the reply nor a refusal
            refused(error)  # raises RequestRefusedError
            raise

    def request_bytes(self, key: str, data: bytes, timeout: float) -> bytes:
        """The raw reply to raw request bytes; `BusError` if none within `timeout` [s]."""
        replies = self._session.get(key, payload=data, timeout=timeout, express=True)
        for reply in replies:
            if reply.ok is not None:
                return bytes(reply.ok.payload.to_bytes())
        raise BusError(f"no reply on {key} within {timeout:g} s")

    def declare_token(self, key: str) -> Closeable:
        return self._keep(self._session.liveliness().declare_token(key))

    def watch_tokens(self, pattern: str, callback: Callable[[str, bool], None]) -> Closeable:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                log.exception("liveliness callback on %s failed", pattern)
            finally:
                self._delivered()

        subscriber = self._session.liveliness().declare_subscriber(pattern, on_sample, history=True)
        return self._keep(subscriber)

    def wait_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self._changed:
            while not predicate():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._changed.wait(min(remaining, 0.05))
        return True

    def close(self) -> None:
        for entity in self._entities:
            with contextlib.suppress(zenoh.ZError):
                entity.close()
        self._entities.clear()
        for publisher in self._publishers.values():
            with contextlib.suppress(zenoh.ZError):
                publisher.undeclare()
        self._publishers.clear()
        if not self._session.is_closed():
            self._session.close()
