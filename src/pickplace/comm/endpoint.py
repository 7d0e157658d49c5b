"""Zenoh endpoints (`tcp/HOST:PORT`) checked when they are parsed, not when a session fails.

Zenoh takes `<protocol>/<address>[?<metadata>][#<config>]`. For the protocols whose address
is `HOST:PORT` the port must be a number 1-65535 (0 too when listening: any free port), and
the host non-empty (an IPv6 address in brackets). Otherwise a bad port surfaces only as "no
robot answered" seconds later. Other protocols (unixsock-stream/PATH, ...) are left to Zenoh.
A Dask scheduler's address (`tcp://HOST:PORT`, for `sweep --scheduler`) is checked alike.
"""

from __future__ import annotations

import enum

from pickplace.errors import ConfigError

PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")  # address is HOST:PORT
MAX_ENDPOINT = 512  # [characters] far beyond any real endpoint; keeps messages one line


class EndpointRole(enum.Enum):
    """Which end of a link the endpoint names: listening allows port 0 (any free port)."""

    LISTEN = "listen"
    CONNECT = "connect"


def check_endpoint(text: str, role: EndpointRole) -> str:
    """`text` if it is a usable endpoint for `role`, else `ConfigError` naming the problem."""
    shown = text if len(text) <= 80 else text[:77] + "..."
    if len(text) > MAX_ENDPOINT or not text.isprintable() or any(c.isspace() for c in text):
        raise ConfigError(
            f"endpoint {shown!r}: must be printable, without spaces, at most "
            f"{MAX_ENDPOINT} characters"
        )
    protocol, slash, rest = text.partition("/")
    if not slash or not protocol or not rest:
        raise ConfigError(f"endpoint {shown!r}: expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447")
    if protocol not in PORT_PROTOCOLS:
        return text
    address = rest.split("?", 1)[0].split("#", 1)[0]
    low = 0 if role is EndpointRole.LISTEN else 1
    _check_host_port(address, f"endpoint {shown!r}", f"{protocol}/HOST:PORT", low)
    return text


SCHEDULER_SCHEMES = ("tcp", "tls")  # Dask distributed's network transports


def check_scheduler(text: str) -> str:
    """`text` if it is a Dask scheduler address `tcp://HOST:PORT` or `tls://HOST:PORT`, else
    `ConfigError` naming the problem (a bad port would otherwise cost the 10 s connect
    timeout before Dask gives up)."""
    shown = text if len(text) <= 80 else text[:77] + "..."
    what = f"scheduler address {shown!r}"
    if len(text) > MAX_ENDPOINT or not text.isprintable() or any(c.isspace() for c in text):
        raise ConfigError(
            f"{what}: must be printable, without spaces, at most {MAX_ENDPOINT} characters"
        )
    scheme, sep, address = text.partition("://")
    if not sep or scheme not in SCHEDULER_SCHEMES:
        raise ConfigError(f"{what}: expected tcp://HOST:PORT or tls://HOST:PORT")
    _check_host_port(address, what, f"{scheme}://HOST:PORT", 1)
    return text


def _check_host_port(address: str, what: str, form: str, low: int) -> None:
    """Refuse `address` unless it is HOST:PORT with a port in low-65535; `what` names it."""
    host, colon, port_text = address.rpartition(":")
    if not colon or not host:
        raise ConfigError(f"{what}: expected {form}")
    if host.startswith("[") != host.endswith("]") or (":" in host and not host.startswith("[")):
        raise ConfigError(f"{what}: an IPv6 host goes in brackets, e.g. [::1]:7447")
    if not port_text.isdigit() or not port_text.isascii():
        raise ConfigError(f"{what}: port {port_text!r} is not a number")
    port = int(port_text)  # at most MAX_ENDPOINT digits: far below Python's 4300-digit limit
    if not low <= port <= 65535:
        number = port_text if len(port_text) <= 12 else port_text[:9] + "..."
        raise ConfigError(f"{what}: port {number} out of range {low}-65535")
