"""Command-line pieces of transport security: `--tls`, `--identity`, the rule that a robot
does not listen beyond loopback in the clear, and the message a client gives when its TLS
session never came up."""

from __future__ import annotations

import argparse
import ipaddress
import sys

from pickplace.comm.security import Identity, TlsOptions, tls_options
from pickplace.errors import ConfigError


def add_tls_options(group: argparse._ArgumentGroup, client: bool) -> None:
    """`--tls DIR` (and on clients `--identity NAME`) in a command's network group."""
    group.add_argument(
        "--tls",
        metavar="DIR",
        help="mutual TLS with the key set in DIR (pickplace keys init); endpoints must be tls/",
    )
    if client:
        group.add_argument(
            "--identity",
            default=Identity.OPERATOR.value,
            choices=[Identity.OPERATOR.value, Identity.OBSERVER.value],
            help="whose certificate to present (default: operator)",
        )


def tls_from_args(args: argparse.Namespace) -> TlsOptions | None:
    """The checked TLS options of a command, or None without `--tls`."""
    if getattr(args, "tls", None) is None:
        return None
    identity = getattr(args, "identity", Identity.ROBOT.value)
    return tls_options(args.tls, identity)


def require_operator(args: argparse.Namespace, command: str) -> None:
    """Refuse up front what the access control would refuse the observer in silence."""
    if getattr(args, "tls", None) is not None and args.identity == Identity.OBSERVER.value:
        raise ConfigError(
            f"identity 'observer' may only watch the robot: {command} needs --identity operator"
        )


def _host(endpoint: str) -> str | None:
    """The host of `proto/host:port[#...]`, or None for an endpoint without one."""
    proto, _, address = endpoint.partition("/")
    if proto not in ("tcp", "tls", "udp", "quic", "ws"):
        return None
    address = address.split("#", 1)[0].split("?", 1)[0]
    host = address.rsplit(":", 1)[0]
    return host.strip("[]")


def is_loopback(endpoint: str) -> bool:
    """Whether `endpoint` can only be reached from this machine."""
    proto = endpoint.partition("/")[0]
    if proto in ("unixsock-stream", "vsock"):
        return proto == "unixsock-stream"
    host = _host(endpoint)
    if host is None:
        return False
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a DNS name may resolve to anything


def check_listen(endpoints: list[str], tls: bool, insecure: bool) -> None:
    """Fail closed: no listening beyond loopback in the clear, unless `--insecure`."""
    exposed = [e for e in endpoints if not is_loopback(e)]
    if not exposed or tls:
        return
    if not insecure:
        raise ConfigError(
            f"refusing to listen on {', '.join(exposed)} without --tls: anyone who reaches it "
            "could command the arm (use --tls DIR, a loopback address, or --insecure)"
        )
    print(
        f"pickplace: warning: listening on {', '.join(exposed)} without TLS (--insecure): "
        "anyone who reaches it can command the arm",
        file=sys.stderr,
        flush=True,
    )
