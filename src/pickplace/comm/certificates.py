"""A certificate authority and one key pair per identity, as PEM files, for Zenoh's mutual TLS.

`create_key_set(DIR)` writes `ca.crt` and `<identity>.crt` / `<identity>.key` for each
identity (robot, operator, observer). Each certificate's common name is its identity's name:
the robot's access control matches on it. Keys are EC P-256, written 0600; certificates carry
both serverAuth and clientAuth, since a Zenoh peer may accept and open links, and name the
given hosts (plus localhost and 127.0.0.1) as subject alternative names.

The authority's private key is not written: the set is made once, and nobody can mint another
identity from a copied folder. To change the set, make a new one in a new folder.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import re
import stat
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from pickplace.comm.security import CA_FILE, Identity, certificate_file, key_file
from pickplace.errors import ConfigError
from pickplace.files import path_status
from pickplace.output import make_folders, remove_folders

DEFAULT_DAYS = 365  # [days] validity of the authority and of every certificate
MAX_DAYS = 3650  # [days] ten years; longer is a typo more often than a plan
DEFAULT_HOSTS = ("localhost", "127.0.0.1")
_HOST = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9.-]{0,251}[A-Za-z0-9])?$")


@dataclass(frozen=True)
class Authority:
    """A certificate authority in memory: its key signs, its certificate is what peers trust."""

    key: ec.EllipticCurvePrivateKey
    certificate: x509.Certificate


@dataclass(frozen=True)
class Issued:
    """One identity's key pair and certificate."""

    key: ec.EllipticCurvePrivateKey
    certificate: x509.Certificate


def _now() -> datetime.datetime:
    return datetime.datetime.now(datetime.UTC)


def _name(common_name: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "pickplace"),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def new_authority(
    days: int = DEFAULT_DAYS, not_before: datetime.datetime | None = None
) -> Authority:
    """A self-signed CA valid from `not_before` (default: now) for `days` days."""
    start = _now() if not_before is None else not_before
    key = ec.generate_private_key(ec.SECP256R1())
    name = _name("pickplace CA")
    certificate = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(start + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=False,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return Authority(key, certificate)


def _alt_names(hosts: Sequence[str]) -> list[x509.GeneralName]:
    names: list[x509.GeneralName] = []
    for host in dict.fromkeys([*DEFAULT_HOSTS, *hosts]):  # ordered, no repeats
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return names


def check_host(host: str) -> str:
    """`host` if it is an IP address or a DNS name; else a ConfigError naming it."""
    try:
        ipaddress.ip_address(host)
        return host
    except ValueError:
        pass
    if not _HOST.fullmatch(host) or ".." in host:
        raise ConfigError(f"--host {host!r} is neither an IP address nor a DNS name")
    return host


def issue(
    authority: Authority,
    identity: str,
    hosts: Sequence[str] = (),
    days: int = DEFAULT_DAYS,
    not_before: datetime.datetime | None = None,
) -> Issued:
    """A key pair and a certificate with common name `identity`, signed by `authority`."""
    start = _now() if not_before is None else not_before
    key = ec.generate_private_key(ec.SECP256R1())
    certificate = (
        x509.CertificateBuilder()
        .subject_name(_name(identity))
        .issuer_name(authority.certificate.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(start + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName(_alt_names(hosts)), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(authority.key.public_key()),
            critical=False,
        )
        .sign(authority.key, hashes.SHA256())
    )
    return Issued(key, certificate)


def certificate_pem(certificate: x509.Certificate) -> bytes:
    """PEM text of a certificate."""
    return certificate.public_bytes(serialization.Encoding.PEM)


def key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    """PEM text (PKCS#8, unencrypted: the file mode protects it) of a private key."""
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def write_identity(directory: Path, identity: str, issued: Issued) -> None:
    """Write `identity.crt` (0644) and `identity.key` (0600) into an existing folder."""
    _write_new(directory / key_file(identity), key_pem(issued.key), 0o600)
    _write_new(directory / certificate_file(identity), certificate_pem(issued.certificate), 0o644)


def _write_new(path: Path, data: bytes, mode: int) -> None:
    """Create `path` with `mode` (never widened by a umask race); fail if it exists."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "wb") as out:
        out.write(data)
    os.chmod(path, mode)  # the umask may have narrowed it


def set_files(identities: Sequence[str] = tuple(Identity)) -> list[str]:
    """Names of the files a key set consists of."""
    names = [CA_FILE]
    for identity in identities:
        names += [certificate_file(identity), key_file(identity)]
    return names


def create_key_set(
    directory: str | Path, hosts: Sequence[str] = (), days: int = DEFAULT_DAYS
) -> Path:
    """Write a new CA and one key pair per identity into `directory`; return the folder.

    Refuses (ConfigError, nothing written) if any file of a key set is already there. The files
    are written into a temporary folder beside it first and moved in only when all exist, so
    a failure leaves no partial set.
    """
    if not (isinstance(days, int) and 1 <= days <= MAX_DAYS):
        raise ConfigError(f"--days must be 1-{MAX_DAYS}, got {days}")
    checked = [check_host(h) for h in hosts]
    target = Path(directory)
    info = path_status(target, ConfigError, "key folder")
    if info is not None and not stat.S_ISDIR(info.st_mode):
        raise ConfigError(f"{target} exists and is not a folder")
    existing = [
        name
        for name in set_files()
        if path_status(target / name, ConfigError, "key folder") is not None
    ]
    if existing:
        raise ConfigError(
            f"{target} already holds a key set ({', '.join(existing)}); refusing to overwrite it"
        )
    created = make_folders(target, ConfigError, "key folder")
    try:
        staging = Path(tempfile.mkdtemp(prefix=".keys-", dir=target))
    except OSError as exc:
        remove_folders(created)
        raise ConfigError(f"cannot create {target}: {exc.strerror}") from None
    try:
        authority = new_authority(days)
        _write_new(staging / CA_FILE, certificate_pem(authority.certificate), 0o644)
        for identity in Identity:
            write_identity(staging, identity.value, issue(authority, identity.value, checked, days))
        for name in set_files():
            os.link(staging / name, target / name)  # fails, without replacing, if one appeared
    except OSError as exc:
        for name in set_files():
            made, placed = staging / name, target / name
            if made.exists() and placed.exists() and os.path.samefile(made, placed):
                placed.unlink()  # only what this call linked in; never an older file
        raise ConfigError(f"cannot write the key set into {target}: {exc.strerror}") from None
    finally:
        for path in staging.iterdir():
            path.unlink()
        staging.rmdir()
    return target
