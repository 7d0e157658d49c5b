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
from pickplace.comm.link import LINKED, LinkDiagnosis, LinkFinding
from pickplace.comm.messages import ErrorReply, MessageError
from pickplace.comm.security import (
    TlsOptions,
    access_control,
    check_tls_endpoints,
    tls_settings,
)
from pickplace.comm.tls_probe import TlsVerdict, probe, speaks_tls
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
        secure = [e for e in (*self.listen, *self.connect) if e.startswith("tls/")]
        if secure and self.tls is None and self.config_file is None:
            raise ConfigError(
                f"{secure[0]} needs --tls DIR (a key set made by pickplace keys init)"
            )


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
            # our messages are small JSON: Zenoh's shared-memory pool (16 MiB of /dev/shm by
            # default) would only add a way to fail, where /dev/shm is small or files limited.
            # A config file keeps Zenoh's default, or says otherwise
            config.insert_json5("transport/shared_memory/enabled", "false")
        config.insert_json5("scouting/multicast/enabled", json.dumps(options.multicast_scouting))
        if options.listen or not _has_own(config, "listen/endpoints"):
            # a peer without listen endpoints would listen on every interface by default;
            # a config file that names none listens nowhere
            config.insert_json5("listen/endpoints", json.dumps(list(options.listen)))
        if options.connect:
            config.insert_json5("connect/endpoints", json.dumps(list(options.connect)))
        if not _has_own(config, "transport/unicast/open_timeout"):
            # a TLS handshake a plain TCP robot never answers would hold the session's close
            # for Zenoh's 10 s default, whatever the command's --wait
            config.insert_json5(
                "transport/unicast/open_timeout", json.dumps(int(LINK_OPEN_TIMEOUT * 1000))
            )
        if options.tls is not None:
            _secure(config, options.tls, Keys(options.robot_name))
    except zenoh.ZError as exc:
        where = f"{options.config_file}: " if options.config_file is not None else ""
        raise ConfigError(f"{where}invalid Zenoh configuration: {_one_line(exc)}") from None
    return config


PROBE_TIMEOUT = 1.0  # [s] TCP connect probe of a diagnosis (nothing is sent)
LINK_OPEN_TIMEOUT = 2.0  # [s] wall one attempt to open a link may take (Zenoh's is 10 s)


def _host_port(endpoint: str) -> tuple[str, int] | None:
    """(host, port) of a tcp/ or tls/ endpoint, None for any other."""
    proto, _, address = endpoint.partition("/")
    if proto not in ("tcp", "tls"):
        return None
    host, _, port = address.split("#", 1)[0].rpartition(":")
    return (host.strip("[]"), int(port)) if port.isdigit() else None


def _tcp_open(endpoint: str) -> bool:
    """Whether something accepts TCP connections at a tcp/ or tls/ endpoint."""
    address = _host_port(endpoint)
    if address is None:
        return False
    try:
        with socket.create_connection(address, timeout=PROBE_TIMEOUT):
            return True
    except OSError:
        return False


def _speaks_tls(endpoint: str) -> bool:
    address = _host_port(endpoint)
    return address is not None and speaks_tls(*address)


def _tls_diagnosis(endpoint: str, tls: TlsOptions) -> str | None:
    """Why the TLS link to `endpoint` failed, in one phrase (None if nothing listens)."""
    address = _host_port(endpoint)
    if address is None:
        return None
    found = probe(*address, tls)
    detail = f" ({found.detail})" if found.detail else ""
    match found.verdict:
        case TlsVerdict.NO_LISTENER:
            return None
        case TlsVerdict.NOT_TLS:
            return (
                f"{endpoint} does not answer a TLS handshake{detail}: is the robot running "
                "without --tls? (there is no fallback to plain TCP)"
            )
        case TlsVerdict.ROBOT_UNTRUSTED:
            return f"the robot at {endpoint} has a certificate {tls.ca} does not trust{detail}"
        case TlsVerdict.US_UNTRUSTED:
            return f"the robot at {endpoint} does not trust {tls.certificate}{detail}"
        case TlsVerdict.TRUSTED:
            return f"TLS with {endpoint} works both ways, yet no Zenoh session came up"


def listen_endpoints(options: ZenohOptions) -> tuple[str, ...]:
    """Every endpoint a session with `options` would listen on, the config file's included."""
    value = json.loads(_config(options).get_json("listen/endpoints"))
    if isinstance(value, dict):  # per mode: a peer's
        value = value.get("peer", [])
    return tuple(str(e) for e in value)


def _has_own(config: zenoh.Config, key: str) -> bool:
    """Whether the config sets `key` itself (not to Zenoh's default, which `get_json`
    reports when the file has no such entry)."""
    return config.get_json(key) != zenoh.Config().get_json(key)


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

    def link_diagnosis(self) -> LinkDiagnosis:
        """LINKED when a link with a peer is up; else what the connect endpoints tell:
        NO_SESSION when something answers at one, NOBODY when nothing does. With TLS a
        handshake of our own says why (Zenoh opens the session anyway and retries
        silently, so it tells nothing)."""
        if self.peer_count() > 0:
            return LINKED
        endpoints = list(self._options.connect)
        tls = self._options.tls
        if tls is not None:
            found = [why for why in (_tls_diagnosis(e, tls) for e in endpoints) if why]
            if found:
                return LinkDiagnosis(LinkFinding.NO_SESSION, "; ".join(found))
        listening = [e for e in endpoints if _tcp_open(e)]
        secured = [e for e in listening if e.startswith("tcp/") and _speaks_tls(e)]
        if secured:
            return LinkDiagnosis(
                LinkFinding.NO_SESSION,
                f"{', '.join(secured)} speaks TLS: connect with tls/HOST:PORT and --tls DIR "
                "(the robot runs with --tls)",
            )
        if listening:
            return LinkDiagnosis(
                LinkFinding.NO_SESSION,
                f"something listens at {', '.join(listening)} but no Zenoh session came up",
            )
        where = ", ".join(endpoints) or "no connect endpoint"
        return LinkDiagnosis(LinkFinding.NOBODY, f"nothing listens at {where}")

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
        start = time.monotonic()
        replies = self._session.get(key, payload=data, timeout=timeout, express=True)
        for reply in replies:
            if reply.ok is not None:
                return bytes(reply.ok.payload.to_bytes())
        waited = time.monotonic() - start
        if waited < 0.9 * timeout:  # Zenoh knew of nobody to ask: it did not wait
            raise BusError(f"no reply on {key}: no peer serves it (after {waited:.2g} s)")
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
