"""Mutual TLS for Zenoh: which certificate a process presents, and checking it before use.

Zenoh refuses a bad certificate only by timing out (``zenoh.open`` raises "Unable to connect
... Timeout!" after ``connect/timeout_ms``), whatever the cause. So before a session opens, the
process checks its own files and says exactly what is wrong: a missing or unreadable file, a
certificate expired or not yet valid, one not issued by the configured CA, or a key that does
not belong to the certificate. What the router alone knows (a common name its access control
does not admit, e.g. revoked) is asked after the session opens
(:func:`astro_teleop.common.access.require_access`).
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import NameOID

from astro_teleop.common.config import ConfigError
from astro_teleop.common.startup import StartupError


@dataclass
class ZenohTls:
    """The ``[zenoh.tls]`` table: this process's certificate for mutual TLS.

    All three set: every link is ``tls/`` with mutual authentication (a router also serves its
    certificate on its listen endpoints). All empty: plain TCP.

    Attributes:
        ca_file: the deployment's CA certificate (PEM), e.g. ``.astro-teleop/certs/ca.pem``.
        cert_file: this process's certificate chain (PEM), e.g. ``.../zenoh/ik.pem``.
        key_file: its private key (PEM, unencrypted, mode 0600), e.g. ``.../zenoh/ik-key.pem``.
    """

    ca_file: str = ""
    cert_file: str = ""
    key_file: str = ""

    def __post_init__(self) -> None:
        given = [n for n in ("ca_file", "cert_file", "key_file") if getattr(self, n)]
        if given and len(given) != 3:
            missing = [n for n in ("ca_file", "cert_file", "key_file") if n not in given]
            raise ConfigError(
                f"tls.{missing[0]}",
                "mutual TLS needs ca_file, cert_file and key_file together "
                f"(missing: {', '.join(missing)}); or --certs DIR",
            )

    @property
    def enabled(self) -> bool:
        return bool(self.ca_file)

    def zenoh_json(self, listen: bool) -> dict[str, object]:
        """``transport/link/tls`` of a Zenoh config (``listen``: also serve the certificate)."""
        out: dict[str, object] = {
            "root_ca_certificate": self.ca_file,
            "enable_mtls": True,
            "connect_certificate": self.cert_file,
            "connect_private_key": self.key_file,
            "verify_name_on_connect": True,
            # A link whose peer certificate expires is closed then, not kept up for days.
            "close_link_on_expiration": True,
        }
        if listen:
            out |= {"listen_certificate": self.cert_file, "listen_private_key": self.key_file}
        return out


def _load_cert(path: str, what: str) -> x509.Certificate:
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise StartupError(f"cannot read the {what} {path}: {exc.strerror}") from None
    try:
        return x509.load_pem_x509_certificate(data)
    except ValueError:
        raise StartupError(f"the {what} {path} is not a PEM certificate") from None


def common_name(cert: x509.Certificate) -> str:
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(names[0].value) if names else ""


def check_certificate(tls: ZenohTls, now: dt.datetime | None = None) -> str:
    """Check this process's certificate files; returns its common name.

    Raises :class:`StartupError` naming the file and the cause.
    """
    now = now or dt.datetime.now(dt.UTC)
    ca = _load_cert(tls.ca_file, "CA certificate")
    cert = _load_cert(tls.cert_file, "certificate")
    cn = common_name(cert)
    label = f"{tls.cert_file} (common name {cn!r})"
    if now > cert.not_valid_after_utc:
        raise StartupError(
            f"certificate {label} expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC: "
            "issue a new one (astro-teleop certs --zenoh)"
        )
    if now < cert.not_valid_before_utc:
        raise StartupError(
            f"certificate {label} is not valid before "
            f"{cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC: check this machine's clock"
        )
    if now > ca.not_valid_after_utc:
        raise StartupError(
            f"the CA certificate {tls.ca_file} expired on {ca.not_valid_after_utc:%Y-%m-%d} UTC"
        )
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise StartupError(
            f"certificate {label} was not issued by the CA in {tls.ca_file} (issuer "
            f"{cert.issuer.rfc4514_string()!r}): the router would refuse it; use a "
            "certificate of this deployment's CA"
        ) from None
    try:
        key = serialization.load_pem_private_key(Path(tls.key_file).read_bytes(), password=None)
    except OSError as exc:
        raise StartupError(f"cannot read the private key {tls.key_file}: {exc.strerror}") from None
    except (ValueError, TypeError):
        raise StartupError(f"{tls.key_file} is not an unencrypted PEM private key") from None
    if key.public_key() != cert.public_key():
        raise StartupError(f"the private key {tls.key_file} does not belong to {label}")
    return cn
