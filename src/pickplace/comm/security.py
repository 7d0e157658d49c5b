"""Zenoh transport security: mutual TLS from a key folder, and access control by identity."""

from __future__ import annotations

import enum
import stat
from dataclasses import dataclass
from pathlib import Path

from pickplace.comm.bus import Keys
from pickplace.errors import ConfigError
from pickplace.files import path_status

CA_FILE = "ca.crt"


class Identity(enum.StrEnum):
    """Who a certificate says its holder is (its common name)."""

    ROBOT = "robot"
    OPERATOR = "operator"
    OBSERVER = "observer"


def certificate_file(identity: str) -> str:
    """File name of an identity's certificate in a key folder."""
    return f"{identity}.crt"


def key_file(identity: str) -> str:
    """File name of an identity's private key in a key folder."""
    return f"{identity}.key"


@dataclass(frozen=True)
class TlsOptions:
    """Mutual TLS from a key folder made by `pickplace keys init`, as one identity."""

    directory: Path  # holds ca.crt and <identity>.crt / <identity>.key
    identity: Identity

    @property
    def ca(self) -> Path:
        return self.directory / CA_FILE

    @property
    def certificate(self) -> Path:
        return self.directory / certificate_file(self.identity)

    @property
    def private_key(self) -> Path:
        return self.directory / key_file(self.identity)


def tls_options(directory: str | Path, identity: str) -> TlsOptions:
    """Checked TlsOptions: a known identity whose three files exist and are readable."""
    try:
        who = Identity(identity)
    except ValueError:
        names = ", ".join(i.value for i in Identity)
        raise ConfigError(f"--identity must be one of {names}, got {identity!r}") from None
    options = TlsOptions(Path(directory), who)
    info = path_status(options.directory, ConfigError, "--tls")
    if info is None or not stat.S_ISDIR(info.st_mode):
        raise ConfigError(f"--tls {directory}: no such folder (make one with pickplace keys init)")
    for path in (options.ca, options.certificate, options.private_key):
        try:
            with path.open("rb") as handle:
                head = handle.read(64)
        except OSError as exc:
            raise ConfigError(f"--tls: cannot read {path}: {exc.strerror}") from None
        if b"-----BEGIN " not in head:
            raise ConfigError(f"--tls: {path} is not a PEM file")
    mode = options.private_key.stat().st_mode & 0o777
    if mode & 0o077:
        raise ConfigError(
            f"--tls: {options.private_key} may be read by others (mode {mode:04o}); chmod 600 it"
        )
    return options


def tls_settings(options: TlsOptions) -> dict[str, object]:
    """The `transport/link/tls` section: trust only the key set's CA, present our pair both
    ways (a peer accepts and opens links), demand a certificate from every peer (mTLS)."""
    return {
        "root_ca_certificate": str(options.ca),
        "listen_private_key": str(options.private_key),
        "listen_certificate": str(options.certificate),
        "connect_private_key": str(options.private_key),
        "connect_certificate": str(options.certificate),
        "enable_mtls": True,
        "verify_name_on_connect": True,
        # an expiring certificate ends its link instead of outliving its validity
        "close_link_on_expiration": True,
    }


class Message(enum.StrEnum):
    """The message kinds Zenoh's access control filters (its own names)."""

    PUT = "put"
    DECLARE_SUBSCRIBER = "declare_subscriber"
    QUERY = "query"
    DECLARE_QUERYABLE = "declare_queryable"
    REPLY = "reply"
    LIVELINESS_TOKEN = "liveliness_token"
    DECLARE_LIVELINESS_SUBSCRIBER = "declare_liveliness_subscriber"
    LIVELINESS_QUERY = "liveliness_query"


class Flow(enum.StrEnum):
    """Direction of a message as seen by the session enforcing the rule."""

    INGRESS = "ingress"
    EGRESS = "egress"


@dataclass(frozen=True)
class Rule:
    """Allow `messages` on `keys` in one direction."""

    name: str
    flow: Flow
    messages: tuple[Message, ...]
    keys: tuple[str, ...]

    def to_json(self) -> dict[str, object]:
        return {
            "id": self.name,
            "permission": "allow",
            "flows": [self.flow.value],
            "messages": [m.value for m in self.messages],
            "key_exprs": list(self.keys),
        }


def _rules(keys: Keys) -> dict[Identity, list[Rule]]:
    """Rules per identity. A query needs the answering side's queryable declared to it
    (egress declare_queryable) and its reply let out; a stream needs the subscriber let in and
    the samples let out. Everything not listed is denied."""
    stream = (
        keys.joint_state,
        keys.action("*", "feedback"),
        keys.action("*", "result"),
    )
    requests = (
        keys.action("*", "send_goal"),
        keys.action("*", "cancel"),
        keys.action("*", "get_result"),
        keys.world,
        keys.lease,
    )
    alive = (f"{keys.root}/alive/**",)
    common = [
        Rule("stream-in", Flow.INGRESS, (Message.DECLARE_SUBSCRIBER,), stream),
        Rule("stream-out", Flow.EGRESS, (Message.PUT,), stream),
        Rule(
            "alive-in",
            Flow.INGRESS,
            (Message.DECLARE_LIVELINESS_SUBSCRIBER, Message.LIVELINESS_QUERY),
            alive,
        ),
        Rule("alive-out", Flow.EGRESS, (Message.LIVELINESS_TOKEN, Message.REPLY), alive),
    ]
    operator = [
        Rule("requests-in", Flow.INGRESS, (Message.QUERY,), requests),
        Rule("requests-out", Flow.EGRESS, (Message.DECLARE_QUERYABLE, Message.REPLY), requests),
        Rule(
            "client-token-in",
            Flow.INGRESS,
            (Message.LIVELINESS_TOKEN,),
            (keys.clients_alive,),
        ),
        # `pickplace cancel` asks the planner (a demo, itself an operator) over its session
        Rule(
            "task-cancel-in",
            Flow.INGRESS,
            (Message.QUERY, Message.REPLY, Message.DECLARE_QUERYABLE),
            (keys.task_cancel,),
        ),
        Rule(
            "task-cancel-out",
            Flow.EGRESS,
            (Message.QUERY, Message.REPLY, Message.DECLARE_QUERYABLE),
            (keys.task_cancel,),
        ),
    ]
    everything = tuple(Message)
    robot = [
        Rule("robot-in", Flow.INGRESS, everything, (f"{keys.root}/**",)),
        Rule("robot-out", Flow.EGRESS, everything, (f"{keys.root}/**",)),
    ]
    return {
        Identity.ROBOT: robot,
        Identity.OPERATOR: common + operator,
        Identity.OBSERVER: common,
    }


def access_control(keys: Keys) -> dict[str, object]:
    """The `access_control` section: subjects by certificate common name, deny by default.

    Every TLS session of the project enforces it, on what it receives and what it sends:
    the robot's on the robot, a demo's on the `pickplace cancel` requests it answers.
    """
    per_identity = _rules(keys)
    rules = {rule.name: rule for group in per_identity.values() for rule in group}
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [rule.to_json() for rule in rules.values()],
        "subjects": [{"id": i.value, "cert_common_names": [i.value]} for i in Identity],
        "policies": [
            {"rules": [rule.name for rule in group], "subjects": [identity.value]}
            for identity, group in per_identity.items()
        ],
    }


def check_tls_endpoints(endpoints: tuple[str, ...]) -> None:
    """With TLS every endpoint must be `tls/...`: there is no fallback to plain TCP."""
    for endpoint in endpoints:
        if not endpoint.startswith("tls/"):
            raise ConfigError(
                f"with --tls every endpoint must be tls/HOST:PORT, got {endpoint!r} "
                "(no fallback to plain TCP)"
            )
