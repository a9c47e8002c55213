"""The deployment's certificate authority and the certificates it issues.

One folder (``astro-teleop certs --out``, default ``.astro-teleop/certs``) holds everything:

- ``ca.pem`` / ``ca.crt``: the CA certificate (the same PEM twice; ``.crt`` is the name headset
  settings look for); ``ca-key.pem``: its private key, which never leaves the station;
- ``zenoh/<role>.pem`` + ``zenoh/<role>-key.pem``: one client certificate per role of the Zenoh
  network (:data:`ROLES`), and ``zenoh/router.pem`` + ``zenoh/router-key.pem`` for the router;
- ``zenoh/issued.json``: the inventory, every certificate issued for Zenoh (common name, role,
  serial, validity, revoked). The router's access control admits a common name only while it is
  in the inventory, not revoked and not expired (:func:`allowed_common_names`).

Every file is written atomically with mode 0600, every folder made with mode 0700. Keys are
ECDSA P-256, signatures SHA-256. A certificate file holds the leaf certificate followed by the
CA certificate (the chain a TLS peer sends). Role certificates carry the extended key usage
``clientAuth``; the router's carries ``serverAuth`` and ``clientAuth`` and names ``localhost``,
``127.0.0.1``, ``::1`` and the given router hosts in its subject alternative names. Each
issuance gets a fresh common name, ``<role>-<8 hex digits>``, so revoking one certificate of a
role never revokes its successor.

An existing CA is always reused, never replaced: :func:`ensure_ca` with ``new=True`` moves it
and everything it signed into ``retired-<UTC timestamp>/`` before making a new one. A CA whose
key does not match its certificate, or whose files are unreadable or incomplete, is an error
naming the file.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import secrets
import tempfile
import typing
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

Role = Literal["operator", "ik", "bridge", "preview", "recorder"]
ROLES: tuple[Role, ...] = typing.get_args(Role)
"""The Zenoh network's client roles: ``operator`` is the tracker gateway."""
ROUTER = "router"
CERT_ROLES: tuple[str, ...] = (ROUTER, *ROLES)
"""Every name :func:`role_files` and :func:`issue_role_cert` accept."""

CA_DAYS = 3650
DEFAULT_ZENOH_DAYS = 365
DEFAULT_RENEW_WITHIN_DAYS = 30.0
CA_COMMON_NAME = "astro-teleop operator station CA"
ORGANIZATION = "astro-teleop"
ROUTER_DEFAULT_HOSTS: tuple[str, ...] = ("localhost", "127.0.0.1", "::1")
"""Always in the router certificate's subject alternative names."""

CA_CERT = "ca.pem"
CA_CERT_CRT = "ca.crt"
CA_KEY = "ca-key.pem"
ZENOH_DIR = "zenoh"
INVENTORY = "issued.json"
INVENTORY_VERSION = 1
RETIRED_PREFIX = "retired-"
SIGNED_BY_CA: tuple[str, ...] = ("server.pem", "server-key.pem", ZENOH_DIR)
"""What :func:`retire_ca` moves along with the CA files: everything the CA signed."""

_START_SLACK = dt.timedelta(minutes=5)  # tolerate clocks a little behind the station's
_CA_FIX = ": restore it, or pass --new-ca to retire this CA and make a new one"

IpAddress = ipaddress.IPv4Address | ipaddress.IPv6Address


# --------------------------------------------------------------------------- errors


class PkiError(Exception):
    """Root of this module's errors; the message says what is wrong and how to fix it."""


class CAError(PkiError):
    """The CA in a folder cannot be used: ``path`` is the file at fault."""

    def __init__(self, path: Path, problem: str) -> None:
        self.path = path
        self.problem = problem
        super().__init__(f"{path}: {problem}")


class InventoryError(PkiError):
    """``zenoh/issued.json`` is unreadable or malformed."""

    def __init__(self, path: Path, problem: str) -> None:
        self.path = path
        super().__init__(f"{path}: {problem}")


class InvalidArgumentError(PkiError, ValueError):
    """A bad argument: an unknown role, a non-positive validity, an empty host name."""


class UnknownRoleError(InvalidArgumentError):
    """A role name that is neither ``router`` nor one of :data:`ROLES`."""

    def __init__(self, role: str) -> None:
        self.role = role
        super().__init__(f"unknown role {role!r}; valid: {', '.join(CERT_ROLES)}")


class UnknownCertificateError(PkiError, KeyError):
    """A common name that is not in the inventory."""

    def __init__(self, common_name: str, known: Sequence[str]) -> None:
        self.common_name = common_name
        self.known = tuple(known)
        listed = ", ".join(known) if known else "none issued yet"
        super().__init__(f"no certificate with common name {common_name!r} in the inventory")
        self._message = (
            f"no certificate with common name {common_name!r} in the inventory (known: {listed})"
        )

    def __str__(self) -> str:  # KeyError would print the repr of its argument
        return self._message


# --------------------------------------------------------------------------- files


@dataclass(frozen=True)
class CAFiles:
    """Where a folder's CA lives."""

    cert: Path  # <dir>/ca.pem
    cert_crt: Path  # <dir>/ca.crt, the same certificate under the name headsets look for
    key: Path  # <dir>/ca-key.pem


@dataclass(frozen=True)
class RoleFiles:
    """What a Zenoh process of one role needs: the CA, its certificate chain and its key."""

    ca: Path  # <dir>/ca.pem
    cert: Path  # <dir>/zenoh/<role>.pem (router: zenoh/router.pem)
    key: Path  # <dir>/zenoh/<role>-key.pem


def ca_files(certs_dir: Path) -> CAFiles:
    """The CA's paths in ``certs_dir`` (no I/O)."""
    return CAFiles(
        cert=certs_dir / CA_CERT, cert_crt=certs_dir / CA_CERT_CRT, key=certs_dir / CA_KEY
    )


def check_role(role: str) -> str:
    """``role`` if it is ``router`` or one of :data:`ROLES`, else :class:`UnknownRoleError`."""
    if role not in CERT_ROLES:
        raise UnknownRoleError(role)
    return role


def role_files(certs_dir: Path, role: str) -> RoleFiles:
    """The paths of ``role``'s certificate in ``certs_dir`` (no I/O); ``role`` may be ``router``."""
    check_role(role)
    zdir = certs_dir / ZENOH_DIR
    return RoleFiles(
        ca=certs_dir / CA_CERT, cert=zdir / f"{role}.pem", key=zdir / f"{role}-key.pem"
    )


def inventory_file(certs_dir: Path) -> Path:
    return certs_dir / ZENOH_DIR / INVENTORY


def ensure_dir(path: Path) -> Path:
    """Make ``path`` (and its parents) if missing; the folder itself ends up mode 0700."""
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(path, 0o700)
    return path


def write_file(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same folder + ``os.replace``),
    mode 0600: a reader sees the old content or the new one, never a partial file."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def pem_cert(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def now_utc() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def common_name_of(cert: x509.Certificate) -> str:
    """The subject's common name ("" if it has none)."""
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(names[0].value) if names else ""


def certificate_common_name(cert_file: Path) -> str:
    """The common name of the first certificate (the leaf) in the PEM file ``cert_file``."""
    try:
        cert = x509.load_pem_x509_certificate(cert_file.read_bytes())
    except ValueError:
        raise PkiError(f"{cert_file}: not a PEM certificate") from None
    cn = common_name_of(cert)
    if not cn:
        raise PkiError(f"{cert_file}: the certificate has no common name")
    return cn


# --------------------------------------------------------------------------- the CA


@dataclass(frozen=True)
class CertificateAuthority:
    """A loaded CA: its certificate, its key and where they are."""

    cert: x509.Certificate
    key: ec.EllipticCurvePrivateKey
    files: CAFiles

    @property
    def not_after(self) -> dt.datetime:
        return self.cert.not_valid_after_utc


@dataclass(frozen=True)
class CAOutcome:
    """What :func:`ensure_ca` did."""

    ca: CertificateAuthority
    created: bool  # a new CA was made (headsets and machines must trust it)
    retired: Path | None  # where the previous CA (or orphaned certificates) went, if anywhere


def generate_ca(
    common_name: str = CA_COMMON_NAME, days: int = CA_DAYS
) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """A self-signed CA certificate (path length 0: it can sign leaf certificates only)."""
    _check_days(days, "CA validity")
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name(
        [
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORGANIZATION),
        ]
    )
    start = now_utc() - _START_SLACK
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(start + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(key_usage(cert_sign=True), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return cert, key


def load_ca(certs_dir: Path, now: dt.datetime | None = None) -> CertificateAuthority:
    """The CA in ``certs_dir``, checked: :class:`CAError` naming the file if it is missing,
    unreadable, not a CA, expired, or if the key does not match the certificate."""
    files = ca_files(certs_dir)
    present = [p.name for p in (files.cert, files.cert_crt, files.key) if p.exists()]
    for path in (files.cert, files.key):
        if not path.is_file():
            here = ", ".join(present) if present else "no CA file"
            raise CAError(path, f"missing (here: {here}){_CA_FIX}")
    cert = _read_cert(files.cert, "the CA certificate")
    try:
        constraints = cert.extensions.get_extension_for_class(x509.BasicConstraints).value
    except x509.ExtensionNotFound:
        constraints = None
    if constraints is None or not constraints.ca:
        raise CAError(files.cert, f"not a CA certificate (no basicConstraints CA:TRUE){_CA_FIX}")
    try:
        key = serialization.load_pem_private_key(files.key.read_bytes(), password=None)
    except OSError as exc:
        raise CAError(files.key, f"unreadable ({exc.strerror}){_CA_FIX}") from None
    except (ValueError, TypeError):
        raise CAError(files.key, f"not an unencrypted PEM private key{_CA_FIX}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise CAError(files.key, f"not an EC private key{_CA_FIX}")
    if key.public_key() != cert.public_key():
        raise CAError(
            files.key,
            f"does not match the CA certificate {files.cert.name}: restore the right key, or "
            "pass --new-ca to retire this CA and make a new one",
        )
    if (now or now_utc()) >= cert.not_valid_after_utc:
        raise CAError(
            files.cert,
            f"the CA expired on {cert.not_valid_after_utc:%Y-%m-%d}: pass --new-ca to retire "
            "it and make a new one",
        )
    if files.cert_crt.is_file() and _read_cert(files.cert_crt, "the CA certificate") != cert:
        raise CAError(
            files.cert_crt,
            f"not the same certificate as {files.cert.name}: delete it to have it rewritten",
        )
    return CertificateAuthority(cert=cert, key=key, files=files)


def ensure_ca(certs_dir: Path, days: int = CA_DAYS, new: bool = False) -> CAOutcome:
    """Reuse the CA in ``certs_dir``, or make one if there is none.

    ``new``: retire an existing CA first (:func:`retire_ca`) and make a new one. Without it an
    existing CA is never replaced: a broken one is a :class:`CAError`. When a CA is made,
    certificates left in the folder by an earlier CA (``server.pem``, ``zenoh/``) are retired
    too, so nothing signed by another CA stays beside it. ``days``: validity of a new CA.
    """
    _check_days(days, "CA validity")
    ensure_dir(certs_dir)
    files = ca_files(certs_dir)
    exists = any(p.exists() for p in (files.cert, files.cert_crt, files.key))
    retired: Path | None = None
    if exists and not new:
        ca = load_ca(certs_dir)
        for path in (files.cert, files.cert_crt, files.key):
            if path.is_file() and path.stat().st_mode & 0o077:
                os.chmod(path, 0o600)  # written 0644 by earlier versions
        if not files.cert_crt.is_file():
            write_file(files.cert_crt, pem_cert(ca.cert))
        return CAOutcome(ca=ca, created=False, retired=None)
    if exists or any((certs_dir / name).exists() for name in SIGNED_BY_CA):
        retired = retire_ca(certs_dir)
    cert, key = generate_ca(days=days)
    write_file(files.key, pem_key(key))
    write_file(files.cert, pem_cert(cert))
    write_file(files.cert_crt, pem_cert(cert))
    return CAOutcome(
        ca=CertificateAuthority(cert=cert, key=key, files=files), created=True, retired=retired
    )


def retire_ca(certs_dir: Path) -> Path | None:
    """Move the CA files and everything the CA signed (``server.pem``, ``server-key.pem``,
    ``zenoh/``) into ``<dir>/retired-<UTC timestamp>/``; returns that folder (None: nothing
    to move)."""
    names = [CA_CERT, CA_CERT_CRT, CA_KEY, *SIGNED_BY_CA]
    present = [n for n in names if (certs_dir / n).exists()]
    if not present:
        return None
    stamp = now_utc().strftime("%Y%m%dT%H%M%SZ")
    target = certs_dir / f"{RETIRED_PREFIX}{stamp}"
    n = 1
    while target.exists():
        n += 1
        target = certs_dir / f"{RETIRED_PREFIX}{stamp}-{n}"
    target.mkdir(mode=0o700)
    os.chmod(target, 0o700)
    for name in present:
        os.replace(certs_dir / name, target / name)
    return target


# --------------------------------------------------------------------------- inventory


@dataclass(frozen=True)
class IssuedCert:
    """One entry of the inventory (``zenoh/issued.json``)."""

    common_name: str  # unique per issuance, e.g. "operator-3f9a2c1b" (role + 8 random hex)
    role: str  # a Role or "router"
    serial: int
    not_after: dt.datetime  # UTC
    revoked: bool

    def expired(self, now: dt.datetime | None = None) -> bool:
        return (now or now_utc()) >= self.not_after


def inventory(certs_dir: Path) -> list[IssuedCert]:
    """Every certificate issued for Zenoh under the folder's CA, oldest first (empty if none)."""
    return [_entry_to_cert(e, inventory_file(certs_dir)) for e in _read_inventory(certs_dir)]


def allowed_common_names(certs_dir: Path, now: dt.datetime | None = None) -> dict[str, list[str]]:
    """role -> common names the router's access control admits: in the inventory, not revoked,
    not expired at ``now`` (default: the current time), oldest issuance first.

    Keys are in :data:`CERT_ROLES` order; a role with no admissible certificate has no key
    (an empty list must never reach an access-control rule).
    """
    now = now or now_utc()
    out: dict[str, list[str]] = {}
    live = [c for c in inventory(certs_dir) if not c.revoked and not c.expired(now)]
    for role in CERT_ROLES:
        names = [c.common_name for c in live if c.role == role]
        if names:
            out[role] = names
    return out


def revoke(certs_dir: Path, common_name: str) -> IssuedCert:
    """Mark ``common_name`` revoked in the inventory (idempotent); returns its entry.

    The router's access control is read when it starts: restart it to apply a revocation.
    :class:`UnknownCertificateError` (a ``KeyError``) if the name was never issued here.
    """
    entries = _read_inventory(certs_dir)
    for entry in entries:
        if entry.get("common_name") == common_name:
            if not entry.get("revoked"):
                entry["revoked"] = True
                entry["revoked_at"] = now_utc().isoformat()
                _write_inventory(certs_dir, entries)
            return _entry_to_cert(entry, inventory_file(certs_dir))
    raise UnknownCertificateError(common_name, [str(e.get("common_name")) for e in entries])


def _read_inventory(certs_dir: Path) -> list[dict[str, typing.Any]]:
    path = inventory_file(certs_dir)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return []
    except OSError as exc:
        raise InventoryError(path, f"unreadable: {exc.strerror}") from None
    try:
        doc = json.loads(raw)
    except ValueError as exc:
        raise InventoryError(path, f"not JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("version") != INVENTORY_VERSION:
        raise InventoryError(path, f"not an inventory of version {INVENTORY_VERSION}")
    entries = doc.get("certificates")
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise InventoryError(path, "'certificates' must be a list of objects")
    for e in entries:
        _entry_to_cert(e, path)  # validate every entry now, not when it is first used
    return entries


def _write_inventory(certs_dir: Path, entries: list[dict[str, typing.Any]]) -> None:
    ensure_dir(certs_dir / ZENOH_DIR)
    doc = {"version": INVENTORY_VERSION, "certificates": entries}
    write_file(inventory_file(certs_dir), (json.dumps(doc, indent=2) + "\n").encode())


def _entry_to_cert(entry: dict[str, typing.Any], path: Path) -> IssuedCert:
    try:
        not_after = dt.datetime.fromisoformat(entry["not_after"])
        if not_after.tzinfo is None:
            raise ValueError("not_after has no time zone")
        return IssuedCert(
            common_name=str(entry["common_name"]),
            role=check_role(str(entry["role"])),
            serial=int(str(entry["serial"]), 16),
            not_after=not_after.astimezone(dt.UTC),
            revoked=bool(entry["revoked"]),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise InventoryError(path, f"malformed entry {entry!r} ({exc})") from None


# --------------------------------------------------------------------------- issuing


@dataclass(frozen=True)
class ZenohCertOutcome:
    """One role's certificate after :func:`ensure_zenoh_certs_detailed`."""

    role: str
    files: RoleFiles
    cert: IssuedCert
    reused: bool  # False: issued now (new common name)
    reason: str  # why it was (re)issued, or "valid" when reused


def issue_role_cert(
    certs_dir: Path,
    role: str,
    days: int = DEFAULT_ZENOH_DAYS,
    *,
    not_before: dt.datetime | None = None,
    not_after: dt.datetime | None = None,
    router_hosts: Sequence[str] = (),
    ca_days: int = CA_DAYS,
) -> RoleFiles:
    """Issue a new certificate for ``role`` (``router`` or one of :data:`ROLES`) and record it.

    Always issues, with a fresh common name; makes the CA first if the folder has none
    (``ca_days``), never replaces one. ``days``: validity from now (capped at the CA's
    expiry); ``not_before`` / ``not_after`` override it (tests make expired certificates).
    ``router_hosts``: extra DNS names / IP addresses of the router certificate.
    """
    check_role(role)
    _check_days(days, "certificate validity")
    check_hosts(router_hosts)
    ca = ensure_ca(certs_dir, days=ca_days).ca
    _issue(certs_dir, ca, role, days, not_before, not_after, router_hosts)
    return role_files(certs_dir, role)


def ensure_zenoh_certs(
    certs_dir: Path,
    roles: Iterable[str],
    days: int = DEFAULT_ZENOH_DAYS,
    router_hosts: Sequence[str] = (),
    renew_within_days: float = DEFAULT_RENEW_WITHIN_DAYS,
) -> dict[str, RoleFiles]:
    """Make or reuse the CA and the router certificate plus one certificate per given role.

    Reuses a role's existing certificate when it is issued by this CA, is in the inventory and
    not revoked, and is valid for more than ``renew_within_days``; otherwise issues a new one
    (new common name) and records it. "router" is always included. ``router_hosts``: extra DNS
    names / IP addresses for the router's SAN (localhost, 127.0.0.1 and ::1 are always in
    it). Never replaces an existing CA. Keys: ``router`` first, then the roles as given.
    """
    outcomes = ensure_zenoh_certs_detailed(certs_dir, roles, days, router_hosts, renew_within_days)
    return {o.role: o.files for o in outcomes}


def ensure_zenoh_certs_detailed(
    certs_dir: Path,
    roles: Iterable[str],
    days: int = DEFAULT_ZENOH_DAYS,
    router_hosts: Sequence[str] = (),
    renew_within_days: float = DEFAULT_RENEW_WITHIN_DAYS,
    *,
    ca: CertificateAuthority | None = None,
) -> list[ZenohCertOutcome]:
    """:func:`ensure_zenoh_certs`, saying for each role whether it was reused and why not.

    The router certificate is also re-issued when it lacks one of ``router_hosts``; a
    re-issued router certificate keeps the names of the one it replaces (names only
    accumulate: delete ``zenoh/router.pem`` to start again from the defaults). ``ca``: an
    already loaded CA of ``certs_dir`` (default: :func:`ensure_ca`).
    """
    wanted = list(dict.fromkeys([ROUTER, *(check_role(r) for r in roles)]))
    _check_days(days, "certificate validity")
    if not renew_within_days >= 0.0:  # also NaN
        raise InvalidArgumentError(f"renew_within_days must be >= 0, got {renew_within_days}")
    hosts = check_hosts(router_hosts)
    ca = ca or ensure_ca(certs_dir).ca
    now = now_utc()
    by_cn = {c.common_name: c for c in inventory(certs_dir)}
    out: list[ZenohCertOutcome] = []
    for role in wanted:
        files = role_files(certs_dir, role)
        leaf, reason = _reusable(files, ca, role, by_cn, now, renew_within_days)
        if role == ROUTER and leaf is not None and reason == "valid":
            missing = [h for h in hosts if h not in _san_names(leaf)]
            if missing:
                reason = f"lacks router host {missing[0]}"
        if leaf is not None and reason == "valid":
            out.append(ZenohCertOutcome(role, files, by_cn[common_name_of(leaf)], True, reason))
            continue
        keep = [h for h in _san_names(leaf) if h not in hosts] if leaf and role == ROUTER else []
        issued = _issue(certs_dir, ca, role, days, None, None, [*hosts, *keep])
        out.append(ZenohCertOutcome(role, files, issued, False, reason))
    return out


def _reusable(
    files: RoleFiles,
    ca: CertificateAuthority,
    role: str,
    by_cn: dict[str, IssuedCert],
    now: dt.datetime,
    renew_within_days: float,
) -> tuple[x509.Certificate | None, str]:
    """(the existing leaf if it is this CA's, why it cannot be reused or "valid")."""
    if not files.cert.is_file() or not files.key.is_file():
        return None, "none yet"
    try:
        leaf = x509.load_pem_x509_certificates(files.cert.read_bytes())[0]
    except ValueError:
        return None, "unreadable certificate"
    if not _issued_by(leaf, ca.cert):
        return None, "not issued by this CA"
    try:
        key = serialization.load_pem_private_key(files.key.read_bytes(), password=None)
    except (ValueError, TypeError):
        return leaf, "unreadable key"
    if key.public_key() != leaf.public_key():
        return leaf, "key does not match"
    entry = by_cn.get(common_name_of(leaf))
    if entry is None or entry.serial != leaf.serial_number or entry.role != role:
        return leaf, "not in the inventory"
    if entry.revoked:
        return leaf, "revoked"
    left = leaf.not_valid_after_utc - now
    if left <= dt.timedelta(0):
        return leaf, "expired"
    if left <= dt.timedelta(days=renew_within_days):
        return leaf, f"expires within {renew_within_days:g} days"
    if now < leaf.not_valid_before_utc:
        return leaf, "not valid yet"
    return leaf, "valid"


def _issue(
    certs_dir: Path,
    ca: CertificateAuthority,
    role: str,
    days: int,
    not_before: dt.datetime | None,
    not_after: dt.datetime | None,
    router_hosts: Sequence[str],
) -> IssuedCert:
    _check_days(days, "certificate validity")
    hosts = check_hosts(router_hosts)
    entries = _read_inventory(certs_dir)
    taken = {e["common_name"] for e in entries}
    cn = f"{role}-{secrets.token_hex(4)}"
    while cn in taken:
        cn = f"{role}-{secrets.token_hex(4)}"
    now = now_utc()
    if not_after is None:
        start = not_before or now - _START_SLACK
        end = min(start + dt.timedelta(days=days), ca.not_after)
    else:
        end = not_after
        start = not_before or min(now - _START_SLACK, end - dt.timedelta(days=days))
    if end <= start:
        raise InvalidArgumentError(f"not_after ({end}) must be later than not_before ({start})")
    key = ec.generate_private_key(ec.SECP256R1())
    usages = [ExtendedKeyUsageOID.CLIENT_AUTH]
    if role == ROUTER:
        usages.insert(0, ExtendedKeyUsageOID.SERVER_AUTH)
    ca_ski = ca.cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    builder = (
        x509.CertificateBuilder()
        .subject_name(
            x509.Name(
                [
                    x509.NameAttribute(NameOID.COMMON_NAME, cn),
                    x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, role),
                    x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORGANIZATION),
                ]
            )
        )
        .issuer_name(ca.cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(key_usage(cert_sign=False), critical=True)
        .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), critical=False
        )
    )
    if role == ROUTER:
        names = list(dict.fromkeys([*ROUTER_DEFAULT_HOSTS, *hosts]))
        builder = builder.add_extension(
            x509.SubjectAlternativeName([_general_name(h) for h in names]), critical=False
        )
    cert = builder.sign(ca.key, hashes.SHA256())
    files = role_files(certs_dir, role)
    ensure_dir(files.cert.parent)
    write_file(files.key, pem_key(key))
    write_file(files.cert, pem_cert(cert) + pem_cert(ca.cert))
    entry = {
        "common_name": cn,
        "role": role,
        "serial": format(cert.serial_number, "x"),
        "not_before": cert.not_valid_before_utc.isoformat(),
        "not_after": cert.not_valid_after_utc.isoformat(),
        "issued_at": now.isoformat(timespec="seconds"),
        "revoked": False,
    }
    entries.append(entry)
    _write_inventory(certs_dir, entries)
    return _entry_to_cert(entry, inventory_file(certs_dir))


# --------------------------------------------------------------------------- listing


@dataclass(frozen=True)
class CertListing:
    """One certificate found in a folder (or issued and no longer on disk)."""

    file: Path | None  # None: in the inventory only (its file was replaced by a newer one)
    common_name: str
    role: str | None  # "ca", a Zenoh role, "router", or None if unknown here
    not_after: dt.datetime
    revoked: bool
    from_ca: bool  # issued by (or, for the CA, is) the folder's CA
    in_inventory: bool

    def days_left(self, now: dt.datetime) -> int:
        """Whole days until expiry, rounded toward zero (negative: days since it expired)."""
        return int((self.not_after - now) / dt.timedelta(days=1))

    def expired(self, now: dt.datetime) -> bool:
        return now >= self.not_after


def list_certificates(certs_dir: Path) -> list[CertListing]:
    """Every certificate in ``certs_dir``: the CA, each ``*.pem`` certificate beside it and in
    ``zenoh/``, then inventory entries whose file was since replaced (still admitted by the
    router until revoked or expired). Retired CAs are not listed. Files that are not
    certificates (keys, the inventory) are skipped."""
    ca_cert = None
    ca_path = certs_dir / CA_CERT
    if ca_path.is_file():
        ca_cert = _read_cert(ca_path, "the CA certificate")
    entries = {c.common_name: c for c in inventory(certs_dir)}
    out: list[CertListing] = []
    seen: set[str] = set()
    paths = sorted(certs_dir.glob("*.pem")) + sorted((certs_dir / ZENOH_DIR).glob("*.pem"))
    for path in paths:
        if path.name.endswith("-key.pem"):
            continue
        try:
            leaf = x509.load_pem_x509_certificates(path.read_bytes())[0]
        except (ValueError, OSError):
            continue
        cn = common_name_of(leaf)
        entry = entries.get(cn)
        in_inv = entry is not None and entry.serial == leaf.serial_number
        if path == ca_path:
            role: str | None = "ca"
        elif in_inv and entry is not None:
            role = entry.role
        else:
            role = None
        from_ca = ca_cert is not None and (leaf == ca_cert or _issued_by(leaf, ca_cert))
        if in_inv:
            seen.add(cn)
        out.append(
            CertListing(
                file=path,
                common_name=cn,
                role=role,
                not_after=leaf.not_valid_after_utc,
                revoked=bool(in_inv and entry is not None and entry.revoked),
                from_ca=from_ca,
                in_inventory=in_inv,
            )
        )
    for cn, entry in entries.items():
        if cn not in seen:
            out.append(
                CertListing(
                    file=None,
                    common_name=cn,
                    role=entry.role,
                    not_after=entry.not_after,
                    revoked=entry.revoked,
                    from_ca=True,
                    in_inventory=True,
                )
            )
    return out


def retired_folders(certs_dir: Path) -> list[Path]:
    """The ``retired-*`` folders of ``certs_dir``, oldest first."""
    return sorted(p for p in certs_dir.glob(f"{RETIRED_PREFIX}*") if p.is_dir())


# --------------------------------------------------------------------------- helpers


def key_usage(cert_sign: bool) -> x509.KeyUsage:
    """Key usage: digital signature, plus certificate and CRL signing for a CA."""
    return x509.KeyUsage(
        digital_signature=True,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=cert_sign,
        crl_sign=cert_sign,
        encipher_only=False,
        decipher_only=False,
    )


def _check_days(days: int, what: str) -> None:
    if isinstance(days, bool) or not isinstance(days, int) or days < 1:
        raise InvalidArgumentError(f"{what} must be a whole number of days >= 1, got {days!r}")


def check_hosts(hosts: Sequence[str]) -> list[str]:
    """Host names and IP addresses, normalised (IPs in canonical form), duplicates dropped."""
    if isinstance(hosts, str):
        raise InvalidArgumentError(f"router_hosts must be a sequence of names, got {hosts!r}")
    out: list[str] = []
    for host in hosts:
        name = host.strip()
        try:
            name = str(ipaddress.ip_address(name))
        except ValueError:
            if not name or any(c.isspace() or c in "/:*" for c in name):
                raise InvalidArgumentError(
                    f"router host {host!r} is neither an IP address nor a DNS name"
                ) from None
            name = name.lower()
        if name not in out:
            out.append(name)
    return out


def _general_name(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _san_names(cert: x509.Certificate | None) -> list[str]:
    """The DNS names and IP addresses (as strings) of a certificate's SAN."""
    if cert is None:
        return []
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return []
    names = [str(n).lower() for n in san.get_values_for_type(x509.DNSName)]
    return names + [str(ip) for ip in san.get_values_for_type(x509.IPAddress)]


def _issued_by(cert: x509.Certificate, ca: x509.Certificate) -> bool:
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        return False
    return True


def _read_cert(path: Path, what: str) -> x509.Certificate:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CAError(path, f"cannot read {what} ({exc.strerror}){_CA_FIX}") from None
    try:
        return x509.load_pem_x509_certificate(data)
    except ValueError:
        raise CAError(path, f"{what} is not a PEM certificate{_CA_FIX}") from None
