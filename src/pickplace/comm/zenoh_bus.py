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
import socket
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
    Keys,
    M,
    Message,
    RequestRefusedError,
    refused,
)
from pickplace.comm.codec import check, decode, encode
from pickplace.comm.endpoint import EndpointRole, check_endpoint
from pickplace.comm.messages import ErrorReply, MessageError
from pickplace.comm.security import (
    TlsOptions,
    access_control,
    check_tls_endpoints,
    tls_settings,
)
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
    tls: TlsOptions | None = None  # mutual TLS and access control; then tls/ endpoints only
    robot_name: str = "crane"  # whose keys the access control covers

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
        if options.listen or not _has_listen(config):
            # a peer without listen endpoints would listen on every interface by default;
            # a config file that names none listens nowhere
            config.insert_json5("listen/endpoints", json.dumps(list(options.listen)))
        if options.connect:
            config.insert_json5("connect/endpoints", json.dumps(list(options.connect)))
        if options.tls is not None:
            _secure(config, options.tls, Keys(options.robot_name))
    except zenoh.ZError as exc:
        where = f"{options.config_file}: " if options.config_file is not None else ""
        raise ConfigError(f"{where}invalid Zenoh configuration: {_one_line(exc)}") from None
    return config


PROBE_TIMEOUT = 1.0  # [s] TCP connect probe of a diagnosis (nothing is sent)


def _tcp_open(endpoint: str) -> bool:
    """Whether something accepts TCP connections at a tcp/ or tls/ endpoint."""
    proto, _, address = endpoint.partition("/")
    if proto not in ("tcp", "tls"):
        return False
    address = address.split("#", 1)[0]
    host, _, port = address.rpartition(":")
    if not port.isdigit():
        return False
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=PROBE_TIMEOUT):
            return True
    except OSError:
        return False


def listen_endpoints(options: ZenohOptions) -> tuple[str, ...]:
    """Every endpoint a session with `options` would listen on, the config file's included."""
    value = json.loads(_config(options).get_json("listen/endpoints"))
    if isinstance(value, dict):  # per mode: a peer's
        value = value.get("peer", [])
    return tuple(str(e) for e in value)


def _has_listen(config: zenoh.Config) -> bool:
    """Whether the config names its own listen endpoints (not Zenoh's listen-everywhere
    default, which `get_json` reports when the file has no listen section)."""
    return config.get_json("listen/endpoints") != zenoh.Config().get_json("listen/endpoints")


def _secure(config: zenoh.Config, tls: TlsOptions, keys: Keys) -> None:
    """Mutual TLS as the only link protocol, and access control by certificate name."""
    endpoints: list[str] = []
    for section in ("listen/endpoints", "connect/endpoints"):
        value = json.loads(config.get_json(section))
        endpoints += value if isinstance(value, list) else [e for v in value.values() for e in v]
    check_tls_endpoints(tuple(endpoints))
    config.insert_json5("transport/link/protocols", json.dumps(["tls"]))
    config.insert_json5("transport/link/tls", json.dumps(tls_settings(tls)))
    config.insert_json5("access_control", json.dumps(access_control(keys)))


class ZenohBus(Bus):
    """A Zenoh peer session behind the `Bus` interface; close it (or use `with`)."""

    def __init__(self, options: ZenohOptions) -> None:
        config = _config(options)
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise ConfigError(f"cannot open Zenoh session: {_one_line(exc)}") from None
        self._options = options
        self._changed = threading.Condition()
        self._entities: list[Closeable] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()

    def live_tokens(self, pattern: str, timeout: float) -> list[str]:
        """Keys of the liveliness tokens matching `pattern` that peers report within
        `timeout` [s] (a one-off query, unlike `watch_tokens`)."""
        replies = self._session.liveliness().get(pattern, timeout=timeout)
        return [str(reply.ok.key_expr) for reply in replies if reply.ok is not None]

    def link_diagnosis(self) -> str:
        """ "" when a link with a peer is up; else what the connect endpoints tell: with TLS,
        a port that accepts TCP but gave no session means the handshake failed (Zenoh opens
        the session anyway and retries silently, so this is the only sign)."""
        if self.peer_count() > 0:
            return ""
        endpoints = list(self._options.connect)
        where = ", ".join(endpoints) or "no connect endpoint"
        listening = [e for e in endpoints if _tcp_open(e)]
        tls = self._options.tls
        if tls is not None and listening:
            return (
                f"the TLS handshake with {', '.join(listening)} failed: the robot's "
                f"certificate is not trusted by {tls.ca} or the robot does not trust "
                f"{tls.certificate} (another authority, expired, or not yet valid)"
            )
        if listening:
            return f"something listens at {', '.join(listening)} but no Zenoh session came up"
        return f"nothing listens at {where}"

    def peer_count(self) -> int:
        """How many Zenoh sessions this one has a link with (0: nothing reached, e.g. a TLS
        handshake that failed: Zenoh then still opens the session, and retries silently)."""
        return len(list(self._session.info.peers_zid()))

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
