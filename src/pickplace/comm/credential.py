"""Client ids bound to a secret: only the client that made an id can act under it.

A client id is public: it is in the client's liveliness token, in the lease holder's token
and in `robot in use by <id>`. So the robot does not take an id at its word. The id ends
with the first 32 hex digits of the SHA-256 of a secret only its client holds, and every
request that acts under an id (a goal, a cancel, a world change, the lease) carries that
secret; the robot checks the digest. Knowing an id, a peer would have to invert SHA-256 to
act under it.

The secret travels inside the request, so it is as private as the link: with `--tls` only
the robot's identity may answer requests (the access control lets no other identity declare
their queryables); on a plain TCP network anyone who can reach it could pose as the robot.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import re
import secrets
import socket
from dataclasses import dataclass, field

DIGEST_HEX = 32  # [hex digits] of SHA-256 ending a client id: 128 bits
SECRET_BYTES = 32  # [bytes] of randomness in a secret (64 hex digits)
MAX_PREFIX = 80  # [characters] of the readable part of an id: role, host, process
MAX_ID_LENGTH = MAX_PREFIX + 1 + DIGEST_HEX
# a readable prefix of safe characters, then the digest
ID_PATTERN = re.compile(rf"[A-Za-z0-9_.-]{{1,{MAX_PREFIX}}}-[0-9a-f]{{{DIGEST_HEX}}}")


def digest(secret: str) -> str:
    """The hex digits of SHA-256(secret) that end the client id made from it."""
    return hashlib.sha256(secret.encode()).hexdigest()[:DIGEST_HEX]


def proves(client_id: str, secret: str) -> bool:
    """True when `client_id` is well formed and was made from `secret` (the digest is
    compared in constant time). Only such ids are ever granted anything, so an id the robot
    echoes (`robot in use by <id>`) is printable ASCII without a path or wildcard."""
    if not secret or ID_PATTERN.fullmatch(client_id) is None:
        return False
    claimed = client_id.rsplit("-", 1)[-1].encode()
    return hmac.compare_digest(claimed, digest(secret).encode())


def unproven_message(client_id: str) -> str:
    """The one wording of a refusal because a request's secret does not match its id."""
    return f"the request's secret does not prove client id {client_id!r}"


@dataclass(frozen=True)
class ClientCredential:
    """A client's id and the secret that proves it; the secret never appears in a repr."""

    client_id: str
    secret: str = field(repr=False)

    @classmethod
    def new(cls, role: str = "client") -> ClientCredential:
        """A fresh credential whose id people can read in `robot in use by <id>`:
        role, host and process, then the secret's digest."""
        host = re.sub(r"[^A-Za-z0-9_.-]", "_", socket.gethostname())[:40] or "host"
        role = re.sub(r"[^A-Za-z0-9_.-]", "_", role)[:20] or "client"
        secret = secrets.token_hex(SECRET_BYTES)
        return cls(f"{role}-{host}-{os.getpid()}-{digest(secret)}", secret)
