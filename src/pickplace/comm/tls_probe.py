"""Why a TLS link to an endpoint did not come up, found with one handshake of our own.

Zenoh opens a session even when its TLS handshake fails and then retries in silence, so a
client that found no robot cannot tell from Zenoh whether the robot speaks no TLS, has a
certificate we do not trust, or does not trust ours. This module does the same mutual
handshake with Python's `ssl` (same CA, same key pair, the host name checked as Zenoh
checks it) and says which it is. It sends nothing after the handshake.
"""

from __future__ import annotations

import enum
import socket
import ssl
from dataclasses import dataclass

from pickplace.comm.security import TlsOptions

PROBE_TIMEOUT = 1.0  # [s] wall: connect, handshake, and the wait for a rejection after it


class TlsVerdict(enum.Enum):
    """What one probe found."""

    NO_LISTENER = "no_listener"  # nothing accepts TCP there
    NOT_TLS = "not_tls"  # something listens but does not answer a TLS handshake
    ROBOT_UNTRUSTED = "robot_untrusted"  # its certificate fails our CA (or its name)
    US_UNTRUSTED = "us_untrusted"  # it rejected our certificate
    TRUSTED = "trusted"  # both ways: TLS is not what went wrong


@dataclass(frozen=True)
class TlsProbe:
    """The verdict and the TLS library's own words for it."""

    verdict: TlsVerdict
    detail: str = ""


def probe(host: str, port: int, tls: TlsOptions) -> TlsProbe:
    """Connect to `host:port` and do the mutual handshake `tls` would; see TlsVerdict."""
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    try:
        context.load_verify_locations(cafile=str(tls.ca))
        context.load_cert_chain(str(tls.certificate), str(tls.private_key))
    except (OSError, ssl.SSLError) as exc:
        return TlsProbe(TlsVerdict.US_UNTRUSTED, f"our key pair does not load: {exc}")
    try:
        raw = socket.create_connection((host, port), timeout=PROBE_TIMEOUT)
    except OSError:
        return TlsProbe(TlsVerdict.NO_LISTENER)
    with raw:
        try:
            with context.wrap_socket(raw, server_hostname=host) as link:
                # with TLS 1.3 a server refuses a client certificate only after our side of
                # the handshake is done: its alert arrives on the first read
                link.settimeout(PROBE_TIMEOUT)
                try:
                    link.recv(1)
                except TimeoutError:
                    return TlsProbe(TlsVerdict.TRUSTED)  # it waits for Zenoh to speak
                except ssl.SSLError as exc:
                    return TlsProbe(TlsVerdict.US_UNTRUSTED, exc.reason or str(exc))
                except OSError as exc:
                    return TlsProbe(TlsVerdict.US_UNTRUSTED, f"closed the link: {exc}")
                return TlsProbe(TlsVerdict.US_UNTRUSTED, "closed the link after the handshake")
        except ssl.SSLCertVerificationError as exc:
            return TlsProbe(TlsVerdict.ROBOT_UNTRUSTED, exc.verify_message or str(exc))
        except ssl.SSLError as exc:
            reason = exc.reason or str(exc)
            if "ALERT" in reason.upper():
                return TlsProbe(TlsVerdict.US_UNTRUSTED, reason)
            return TlsProbe(TlsVerdict.NOT_TLS, reason)
        except TimeoutError:
            return TlsProbe(TlsVerdict.NOT_TLS, f"no TLS answer within {PROBE_TIMEOUT:g} s")
        except OSError as exc:
            return TlsProbe(TlsVerdict.NOT_TLS, f"closed the link during the handshake: {exc}")


def speaks_tls(host: str, port: int) -> bool:
    """Whether `host:port` answers a TLS handshake (checking no certificate): tells a TLS
    robot from a plain one for a client that connected with tcp/."""
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    context.check_hostname = False
    context.verify_mode = ssl.CERT_NONE
    try:
        raw = socket.create_connection((host, port), timeout=PROBE_TIMEOUT)
    except OSError:
        return False
    with raw:
        try:
            with context.wrap_socket(raw, server_hostname=host):
                return True
        except ssl.SSLError as exc:  # an alert is a TLS answer too (e.g. "certificate required")
            return "ALERT" in (exc.reason or str(exc)).upper()
        except OSError:  # timed out or closed: no TLS there
            return False
