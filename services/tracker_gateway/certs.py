"""A local certificate authority and the certificates it issues: the operator station's
HTTPS server certificate for the WebXR page, and the Zenoh network's mutual-TLS certificates.

WebXR only runs in a secure context, so a standalone headset must load the page over HTTPS
with a certificate it trusts. ``astro-teleop certs`` makes, in ``--out``:

- ``ca.pem`` / ``ca.crt`` (the same CA certificate, PEM; ``.crt`` is the name Android/Quest
  and Pico settings look for): install it **once** on each headset (docs/webxr.md);
- ``ca-key.pem``: the CA's private key (keep it on the station, never copy it);
- ``server.pem``: the server certificate for the given IP addresses and host names followed
  by the CA certificate (the chain the gateway sends); ``server-key.pem``: its key.

With ``--zenoh`` it issues (or reuses) the router certificate and one client certificate per
role in ``zenoh/`` instead (``--ip`` / ``--dns`` / ``--webxr`` add the server certificate);
``--list`` shows every certificate, ``--revoke CN`` revokes one (docs/security.md). The CA and
the Zenoh certificates are :mod:`astro_teleop.common.pki`'s; this module adds the WebXR server
certificate and the command line.

Every file is mode 0600, every folder 0700. An existing CA in ``--out`` is always reused, so
when the station's address changes only the server certificate is re-issued and the headsets
keep trusting it; ``--new-ca`` moves the old CA and everything it signed into
``retired-<timestamp>/``. Keys are ECDSA P-256, signatures SHA-256; the server certificate
lives 825 days by default (Apple's limit for user-trusted CAs) and has the ``serverAuth``
extended key usage and every address in its subject alternative names.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import ipaddress
import socket
import sys
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from astro_teleop.common import pki
from astro_teleop.common.pki import CA_DAYS, generate_ca

__all__ = [
    "CA_DAYS",
    "DEFAULT_OUT",
    "SERVER_DAYS",
    "CertPaths",
    "add_arguments",
    "generate_ca",
    "issue_server_cert",
    "run",
    "station_addresses",
    "write_certs",
    "write_server_cert",
]

SERVER_DAYS = 825
"""Default validity of the WebXR server certificate: Apple's limit for user-trusted CAs [days]."""
CA_WARN_DAYS = 90
"""The command warns when the CA expires sooner than this [days]."""
DEFAULT_OUT = Path(".astro-teleop") / "certs"
SERVER_CERT = "server.pem"
SERVER_KEY = "server-key.pem"

IpAddress = ipaddress.IPv4Address | ipaddress.IPv6Address


@dataclass
class CertPaths:
    """Where :func:`write_certs` put everything."""

    ca_cert: Path
    ca_cert_crt: Path
    ca_key: Path
    server_cert: Path
    server_key: Path
    reused_ca: bool
    retired: Path | None = None  # where --new-ca moved the previous CA, if anywhere


def issue_server_cert(
    ca_cert: x509.Certificate,
    ca_key: ec.EllipticCurvePrivateKey,
    ips: list[IpAddress],
    dns_names: list[str],
    days: int = SERVER_DAYS,
) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """A server certificate signed by the CA, valid for every IP address and DNS name given."""
    if not ips and not dns_names:
        raise ValueError("a server certificate needs at least one IP address or host name")
    key = ec.generate_private_key(ec.SECP256R1())
    cn = dns_names[0] if dns_names else str(ips[0])
    san: list[x509.GeneralName] = [x509.DNSName(n) for n in dns_names]
    san += [x509.IPAddress(ip) for ip in ips]
    start = pki.now_utc() - dt.timedelta(minutes=5)
    ca_ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(start + dt.timedelta(days=days))
        .add_extension(x509.SubjectAlternativeName(san), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(pki.key_usage(cert_sign=False), critical=True)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    return cert, key


def write_server_cert(
    out_dir: Path,
    ca: pki.CertificateAuthority,
    ips: list[IpAddress],
    dns_names: list[str],
    days: int = SERVER_DAYS,
) -> tuple[Path, Path]:
    """Issue the WebXR server certificate with ``ca`` into ``out_dir``; (chain file, key file)."""
    cert, key = issue_server_cert(ca.cert, ca.key, ips, dns_names, days=days)
    cert_file, key_file = out_dir / SERVER_CERT, out_dir / SERVER_KEY
    pki.write_file(key_file, pki.pem_key(key))
    pki.write_file(cert_file, pki.pem_cert(cert) + pki.pem_cert(ca.cert))
    return cert_file, key_file


def write_certs(
    out_dir: Path,
    ips: list[IpAddress],
    dns_names: list[str],
    new_ca: bool = False,
    *,
    ca_days: int = CA_DAYS,
    server_days: int = SERVER_DAYS,
) -> CertPaths:
    """Make (or reuse) the CA in ``out_dir`` and issue a server certificate for the names.

    ``new_ca``: retire an existing CA (:func:`astro_teleop.common.pki.ensure_ca`) and make a
    new one, valid ``ca_days``; an existing CA is otherwise always reused.
    """
    outcome = pki.ensure_ca(out_dir, days=ca_days, new=new_ca)
    cert_file, key_file = write_server_cert(out_dir, outcome.ca, ips, dns_names, server_days)
    files = outcome.ca.files
    return CertPaths(
        ca_cert=files.cert,
        ca_cert_crt=files.cert_crt,
        ca_key=files.key,
        server_cert=cert_file,
        server_key=key_file,
        reused_ca=not outcome.created,
        retired=outcome.retired,
    )


def station_addresses() -> list[IpAddress]:
    """This machine's outward-facing IPv4 address (the route a LAN headset would use)."""
    found: list[IpAddress] = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))  # TEST-NET-1: picks the default route, sends nothing
            found.append(ipaddress.ip_address(s.getsockname()[0]))
        except OSError:
            pass  # no default route: fall back to the host name below
    if not found:
        # nothing resolvable: only the loopback entries go in
        with contextlib.suppress(OSError, ValueError):
            found.append(ipaddress.ip_address(socket.gethostbyname(socket.gethostname())))
    return [ip for ip in found if not ip.is_loopback]


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``astro-teleop certs``: the CA, the station's server certificate, the Zenoh certificates."""
    parser.add_argument(
        "--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})"
    )
    parser.add_argument(
        "--ip",
        action="append",
        default=[],
        help="station IP address the headset connects to (repeatable; default: detected)",
    )
    parser.add_argument("--dns", action="append", default=[], help="station host name (repeatable)")
    parser.add_argument(
        "--new-ca",
        action="store_true",
        help="retire the CA in --out (moved to retired-<timestamp>/ with everything it signed) "
        "and make a new one: every headset and machine must trust it again",
    )
    parser.add_argument(
        "--ca-days",
        metavar="N",
        help=f"validity of a new CA [days] (default {CA_DAYS}; an existing CA keeps its own)",
    )
    parser.add_argument(
        "--server-days",
        metavar="N",
        help=f"validity of the WebXR server certificate [days] (default {SERVER_DAYS}, "
        "Apple's limit)",
    )
    zenoh = parser.add_argument_group("Zenoh mutual TLS (docs/security.md)")
    zenoh.add_argument(
        "--zenoh",
        action="store_true",
        help="issue or reuse the router certificate and one certificate per role in --out/zenoh/ "
        "(alone it leaves the WebXR server certificate alone; --ip, --dns or --webxr add it)",
    )
    zenoh.add_argument(
        "--webxr",
        action="store_true",
        help="with --zenoh: also issue the WebXR server certificate",
    )
    zenoh.add_argument(
        "--role",
        action="append",
        default=[],
        metavar="ROLE",
        help=f"with --zenoh: only this role (repeatable; default all: {', '.join(pki.ROLES)}); "
        "the router certificate is always made",
    )
    zenoh.add_argument(
        "--router-host",
        action="append",
        default=[],
        metavar="H",
        help="with --zenoh: a DNS name or IP address clients reach the router at (repeatable; "
        "localhost, 127.0.0.1 and ::1 are always in it)",
    )
    zenoh.add_argument(
        "--days",
        metavar="N",
        help=f"with --zenoh: validity of newly issued Zenoh certificates [days] "
        f"(default {pki.DEFAULT_ZENOH_DAYS})",
    )
    zenoh.add_argument(
        "--list",
        action="store_true",
        help="list every certificate in --out (file, role, common name, expiry) and exit",
    )
    zenoh.add_argument(
        "--revoke",
        metavar="CN",
        help="revoke the Zenoh certificate with this common name (restart the router to apply)",
    )


class _UsageError(Exception):
    """Bad command-line input: printed as one line, exit 2."""


def _days(value: str | None, flag: str, default: int) -> int:
    if value is None:
        return default
    try:
        days = int(value)
    except ValueError:
        raise _UsageError(f"{flag} must be a whole number of days, got {value!r}") from None
    if days < 1:
        raise _UsageError(f"{flag} must be >= 1 day, got {days}")
    return days


def _check_usage(args: argparse.Namespace) -> None:
    issuing = {
        "--zenoh": args.zenoh,
        "--webxr": args.webxr,
        "--new-ca": args.new_ca,
        "--ip": args.ip,
        "--dns": args.dns,
        "--role": args.role,
        "--router-host": args.router_host,
        "--days": args.days is not None,
        "--ca-days": args.ca_days is not None,
        "--server-days": args.server_days is not None,
    }
    given = [flag for flag, value in issuing.items() if value]
    if args.list and args.revoke is not None:
        raise _UsageError("--list and --revoke do not go together")
    action = "--list" if args.list else "--revoke" if args.revoke is not None else None
    if action and given:
        raise _UsageError(f"{action} does not go with {given[0]} (it issues nothing)")
    if not args.zenoh:
        for flag in ("--webxr", "--role", "--router-host", "--days"):
            if issuing[flag]:
                raise _UsageError(f"{flag} applies to Zenoh certificates: add --zenoh")
    for role in args.role:
        if role not in pki.ROLES:
            raise _UsageError(f"--role {role!r}: unknown role; valid: {', '.join(pki.ROLES)}")


def run(args: argparse.Namespace) -> int:
    try:
        _check_usage(args)
        if args.list:
            return _run_list(args.out)
        if args.revoke is not None:
            return _run_revoke(args.out, args.revoke)
        return _run_issue(args)
    except _UsageError as exc:
        print(f"certs: {exc}", file=sys.stderr)
        return 2
    except (pki.PkiError, OSError, ValueError) as exc:
        print(f"certs: {exc}", file=sys.stderr)
        return 2


def _run_issue(args: argparse.Namespace) -> int:
    days = _days(args.days, "--days", pki.DEFAULT_ZENOH_DAYS)
    ca_days = _days(args.ca_days, "--ca-days", CA_DAYS)
    server_days = _days(args.server_days, "--server-days", SERVER_DAYS)
    webxr = not args.zenoh or args.webxr or bool(args.ip) or bool(args.dns)
    ips: list[IpAddress] = []
    dns: list[str] = []
    if webxr:
        try:
            ips = [ipaddress.ip_address(a) for a in args.ip]
        except ValueError as exc:
            raise _UsageError(str(exc)) from None
        if not ips:
            ips = station_addresses()
        ips += [
            ip
            for ip in (ipaddress.ip_address("127.0.0.1"), ipaddress.ip_address("::1"))
            if ip not in ips
        ]
        dns = list(dict.fromkeys([*args.dns, "localhost"]))
    if args.zenoh:
        pki.check_hosts(args.router_host)  # bad input fails before anything is written
    out: Path = args.out
    outcome = pki.ensure_ca(out, days=ca_days, new=args.new_ca)
    ca = outcome.ca
    if outcome.retired is not None:
        what = "previous CA" if args.new_ca else "certificates of an earlier CA"
        print(
            f"!!! NEW CA: the {what} and everything it signed moved to {outcome.retired}; every "
            f"headset and machine must now trust the new CA {ca.files.cert_crt} (headsets: "
            "install it again, docs/webxr.md) and use certificates it issued"
        )
    if webxr:
        cert_file, key_file = write_server_cert(out, ca, ips, dns, server_days)
        names = ", ".join([*dns, *(str(ip) for ip in ips)])
        print(f"server certificate for {names}:\n  {cert_file}\n  {key_file}")
    elif outcome.retired is not None and (outcome.retired / SERVER_CERT).exists():
        print(
            f"the WebXR server certificate was retired with the old CA: run astro-teleop certs "
            f"--out {out} (with --ip/--dns) to issue a new one"
        )
    print(f"CA ({'new' if outcome.created else 'reused'}): {ca.files.cert} (= {ca.files.cert_crt})")
    if outcome.created:
        print("Install the CA on each headset once: see docs/webxr.md 'Trusting the station'.")
    elif args.ca_days is not None:
        print(f"--ca-days ignored: the existing CA is reused (it expires {ca.not_after:%Y-%m-%d})")
    left = (ca.not_after - pki.now_utc()) // dt.timedelta(days=1)
    if left < CA_WARN_DAYS:
        print(
            f"warning: the CA expires in {left} days ({ca.not_after:%Y-%m-%d}); certificates "
            "cannot outlive it: plan a --new-ca"
        )
    if webxr:
        print(
            "Gateway config, [source.options]:\n"
            f'  certfile = "{out / SERVER_CERT}"\n  keyfile = "{out / SERVER_KEY}"'
        )
    if args.zenoh:
        roles = args.role or list(pki.ROLES)
        # a short validity renews earlier than the default window, not at every run
        renew_days = min(pki.DEFAULT_RENEW_WITHIN_DAYS, days / 3)
        results = pki.ensure_zenoh_certs_detailed(
            out, roles, days, args.router_host, renew_days, ca=ca
        )
        print(f"Zenoh certificates in {out / pki.ZENOH_DIR} (CA {ca.files.cert}):")
        rows = [
            (
                r.role,
                r.cert.common_name,
                "reused" if r.reused else f"new ({r.reason})",
                f"expires {r.cert.not_after:%Y-%m-%d}",
                str(r.files.cert),
            )
            for r in results
        ]
        for row in _columns(rows):
            print(f"  {row}")
        if any(not r.reused for r in results):
            print(
                "The router's access control is read at start: restart the Zenoh router to "
                "admit the new common names."
            )
    return 0


def _run_revoke(out: Path, common_name: str) -> int:
    before = {c.common_name: c.revoked for c in pki.inventory(out)}
    cert = pki.revoke(out, common_name)
    if before.get(common_name):
        print(f"{common_name} ({cert.role}) was already revoked.")
    else:
        print(f"revoked {common_name} (role {cert.role}, serial {cert.serial:x}).")
    print(
        "Restart the Zenoh router to apply it: its access control is read at start. Issue a "
        f"replacement with: astro-teleop certs --out {out} --zenoh --role {cert.role}"
        if cert.role != pki.ROUTER
        else "Restart the Zenoh router to apply it; issue a new router certificate with: "
        f"astro-teleop certs --out {out} --zenoh"
    )
    return 0


def _run_list(out: Path) -> int:
    if not out.is_dir():
        raise _UsageError(f"{out} is not a folder (make certificates with astro-teleop certs)")
    now = pki.now_utc()
    listing = pki.list_certificates(out)
    ca = next((c for c in listing if c.role == "ca"), None)
    if ca is None:
        print(f"no CA in {out}")
    else:
        state = " EXPIRED" if ca.expired(now) else ""
        print(
            f"CA {ca.file}: {ca.common_name!r}, expires {ca.not_after:%Y-%m-%d} "
            f"({ca.days_left(now)} days left){state}"
        )
    rows = [("FILE", "ROLE", "COMMON NAME", "EXPIRES", "DAYS LEFT", "FLAGS")]
    for c in listing:
        file = "(replaced)" if c.file is None else str(c.file.relative_to(out))
        role = c.role or ("webxr-server" if file == SERVER_CERT else "?")
        flags = []
        if c.expired(now):
            flags.append("EXPIRED")
        if c.revoked:
            flags.append("REVOKED")
        if not c.from_ca:
            flags.append("OTHER-CA")
        if c.file is not None and c.file.parent.name == pki.ZENOH_DIR and not c.in_inventory:
            flags.append("NOT-IN-INVENTORY")
        rows.append(
            (
                file,
                role,
                c.common_name,
                f"{c.not_after:%Y-%m-%d}",
                str(c.days_left(now)),
                " ".join(flags),
            )
        )
    if len(rows) == 1:
        print(f"no certificates in {out}")
    else:
        for row in _columns(rows):
            print(row)
    retired = pki.retired_folders(out)
    if retired:
        print(f"retired CAs: {', '.join(p.name for p in retired)}")
    return 0


def _columns(rows: list[tuple[str, ...]]) -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return ["  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip() for r in rows]
