"""Client ids bound to a secret: what `proves` accepts and refuses."""

from __future__ import annotations

import hashlib

import pytest

from pickplace.cli.text import one_line
from pickplace.comm.credential import DIGEST_HEX, MAX_ID_LENGTH, ClientCredential, proves


def test_a_new_credential_proves_its_own_id_only() -> None:
    mine, other = ClientCredential.new("demo"), ClientCredential.new("demo")
    assert mine.client_id.startswith("demo-")
    assert len(mine.client_id) <= MAX_ID_LENGTH
    # the id ends with SHA-256 of the secret (computed here independently)
    assert mine.client_id.endswith(hashlib.sha256(mine.secret.encode()).hexdigest()[:32])
    assert proves(mine.client_id, mine.secret)
    assert not proves(mine.client_id, other.secret)
    assert not proves(other.client_id, mine.secret)
    assert mine.secret not in repr(mine)


@pytest.mark.parametrize(
    "forged",
    [
        "",  # no secret
        "0" * 64,  # a guess
        "DIGEST",  # the public digest itself, sent as the secret
    ],
)
def test_a_wrong_secret_proves_nothing(forged: str) -> None:
    mine = ClientCredential.new()
    digest = mine.client_id.rsplit("-", 1)[1]
    assert not proves(mine.client_id, digest if forged == "DIGEST" else forged)


@pytest.mark.parametrize(
    "prefix",
    [
        "\x1b[2J\x1b[31mdemo",  # terminal escapes
        "demo\nTraceback (most recent call last):",  # a forged second line
        "a/b",  # a key expression's separator
        "x$*",  # wildcards
        "",  # no readable part
        "x" * 81,  # longer than any id a client makes
        "démo",  # not ASCII
    ],
)
def test_a_malformed_id_is_refused_even_with_its_digest(prefix: str) -> None:
    secret = ClientCredential.new().secret
    digest = hashlib.sha256(secret.encode()).hexdigest()[:DIGEST_HEX]
    assert not proves(f"{prefix}-{digest}", secret)
    assert proves(f"ok-{digest}", secret)  # the same digest with a sane prefix


def test_the_error_line_escapes_control_characters() -> None:
    assert one_line("robot in use by \x1b[2Jx\ny") == "robot in use by \\x1b[2Jx\\ny"
    assert one_line("plain text é") == "plain text é"
