"""Helpers for the security tests: key sets, CLI subprocesses, and raw Zenoh peers.

A raw peer is plain zenoh-python with a hand-written config (no pickplace code), so it is
bound by nothing but what the robot enforces. Every session listens nowhere or on 127.0.0.1,
multicast scouting is off, and every subprocess is killed at teardown if still running.
"""

from __future__ import annotations

import datetime
import json
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from pickplace.comm.certificates import (
    Authority,
    certificate_pem,
    issue,
    new_authority,
    write_identity,
)

WAIT = 15.0  # [s] wall, any other wait


@dataclass(frozen=True)
class KeySets:
    """Folders of certificates: the robot's set and the wrong ones attackers hold."""

    good: Path  # ca.crt, robot, operator, observer of the robot's authority
    expired: Path  # ca.crt and an expired operator.{crt,key} of the same authority
    other: Path  # a whole set from another authority


def write_set(directory: Path, authority: Authority, names: tuple[str, ...]) -> Path:
    """ca.crt of `authority` and a valid key pair for each name, in a new folder."""
    directory.mkdir(parents=True)
    (directory / "ca.crt").write_bytes(certificate_pem(authority.certificate))
    for name in names:
        write_identity(directory, name, issue(authority, name))
    return directory


def make_key_sets(root: Path) -> KeySets:
    """The three folders, made with the product's certificate functions."""
    authority = new_authority()
    good = write_set(root / "good", authority, ("robot", "operator", "observer"))
    expired = root / "expired"
    expired.mkdir()
    (expired / "ca.crt").write_bytes(certificate_pem(authority.certificate))
    past = datetime.datetime.now(datetime.UTC) - datetime.timedelta(days=10)
    write_identity(expired, "operator", issue(authority, "operator", days=2, not_before=past))
    other = write_set(root / "other", new_authority(), ("robot", "operator", "observer"))
    return KeySets(good, expired, other)


def raw_config(
    connect: str,
    ca: Path | None = None,
    identity: tuple[Path, str] | None = None,
) -> zenoh.Config:
    """A plain zenoh-python peer config: connect only, listen nowhere, no scouting.

    `ca` makes it trust that authority; `identity` (folder, name) presents that pair.
    """
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("peer"))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("connect/endpoints", json.dumps([connect]))
    if ca is not None:
        tls: dict[str, object] = {"root_ca_certificate": str(ca)}
        if identity is not None:
            folder, name = identity
            for side in ("listen", "connect"):
                tls[f"{side}_private_key"] = str(folder / f"{name}.key")
                tls[f"{side}_certificate"] = str(folder / f"{name}.crt")
            tls["enable_mtls"] = True
        config.insert_json5("transport/link/tls", json.dumps(tls))
    return config


@dataclass
class StateWatch:
    """Raw payloads of a robot's joint_state topic, as a raw peer receives them."""

    session: zenoh.Session
    payloads: list[bytes] = field(default_factory=list)
    changed: threading.Condition = field(default_factory=threading.Condition)

    def on_sample(self, sample: zenoh.Sample) -> None:
        with self.changed:
            self.payloads.append(sample.payload.to_bytes())
            self.changed.notify_all()

    def wait_for(self, count: int, timeout: float = WAIT) -> bool:
        """Wait until `count` payloads have arrived in all."""
        deadline = time.monotonic() + timeout
        with self.changed:
            while len(self.payloads) < count:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self.changed.wait(remaining)
        return True


def wait_for_peers(session: zenoh.Session, timeout: float) -> bool:
    """Whether the session has a link with another within `timeout` [s]."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if list(session.info.peers_zid()):
            return True
        time.sleep(0.05)  # polling Zenoh's session info, which has no event to wait on
    return False
