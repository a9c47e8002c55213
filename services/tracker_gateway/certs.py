"""A local certificate authority and a server certificate for the operator station's page.

WebXR only runs in a secure context, so a standalone headset must load the page over HTTPS
with a certificate it trusts. ``astro-teleop certs`` makes, in ``--out``:

- ``ca.pem`` / ``ca.crt`` (the same CA certificate, PEM; ``.crt`` is the name Android/Quest
  and Pico settings look for): install it **once** on each headset (docs/webxr.md);
- ``ca-key.pem``: the CA's private key (mode 0600; keep it on the station, never copy it);
- ``server.pem``: the server certificate for the given IP addresses and host names followed
  by the CA certificate (the chain the gateway sends); ``server-key.pem``: its key (0600).

An existing CA in ``--out`` is reused, so when the station's address changes only the server
certificate is re-issued and the headsets keep trusting it. Keys are ECDSA P-256, signatures
SHA-256; the server certificate lives 825 days (Apple's limit for user-trusted CAs) and has
the ``serverAuth`` extended key usage and every address in its subject alternative names.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import ipaddress
import os
import socket
import sys
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

CA_DAYS = 3650
SERVER_DAYS = 825
DEFAULT_OUT = Path(".astro-teleop") / "certs"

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


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def generate_ca(
    common_name: str = "astro-teleop operator station CA", days: int = CA_DAYS
) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """A self-signed CA certificate (path length 0: it can only sign server certificates)."""
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name(
        [
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "astro-teleop"),
        ]
    )
    start = _now() - dt.timedelta(minutes=5)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(start + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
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
    return cert, key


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
    start = _now() - dt.timedelta(minutes=5)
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
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    return cert, key


def _pem_cert(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _write(path: Path, data: bytes, private: bool = False) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    if private:
        os.chmod(path, 0o600)


def write_certs(
    out_dir: Path, ips: list[IpAddress], dns_names: list[str], new_ca: bool = False
) -> CertPaths:
    """Make (or reuse) the CA in ``out_dir`` and issue a server certificate for the names."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = CertPaths(
        ca_cert=out_dir / "ca.pem",
        ca_cert_crt=out_dir / "ca.crt",
        ca_key=out_dir / "ca-key.pem",
        server_cert=out_dir / "server.pem",
        server_key=out_dir / "server-key.pem",
        reused_ca=False,
    )
    if not new_ca and paths.ca_cert.is_file() and paths.ca_key.is_file():
        ca_cert = x509.load_pem_x509_certificate(paths.ca_cert.read_bytes())
        loaded = serialization.load_pem_private_key(paths.ca_key.read_bytes(), password=None)
        if not isinstance(loaded, ec.EllipticCurvePrivateKey):
            raise ValueError(f"{paths.ca_key} is not an EC key; pass --new-ca to replace it")
        ca_key = loaded
        paths.reused_ca = True
    else:
        ca_cert, ca_key = generate_ca()
        _write(paths.ca_key, _pem_key(ca_key), private=True)
        _write(paths.ca_cert, _pem_cert(ca_cert))
        _write(paths.ca_cert_crt, _pem_cert(ca_cert))
    if not paths.ca_cert_crt.is_file():
        _write(paths.ca_cert_crt, _pem_cert(ca_cert))
    cert, key = issue_server_cert(ca_cert, ca_key, ips, dns_names)
    _write(paths.server_key, _pem_key(key), private=True)
    _write(paths.server_cert, _pem_cert(cert) + _pem_cert(ca_cert))
    return paths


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
    """``astro-teleop certs``: make the CA and the station's server certificate."""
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
        help="make a new CA even if one exists in --out (headsets must trust it again)",
    )


def run(args: argparse.Namespace) -> int:
    try:
        ips: list[IpAddress] = [ipaddress.ip_address(a) for a in args.ip]
    except ValueError as exc:
        print(f"certs: {exc}", file=sys.stderr)
        return 2
    if not ips:
        ips = station_addresses()
    ips += [
        ip
        for ip in (ipaddress.ip_address("127.0.0.1"), ipaddress.ip_address("::1"))
        if ip not in ips
    ]
    dns = list(dict.fromkeys([*args.dns, "localhost"]))
    try:
        paths = write_certs(args.out, ips, dns, new_ca=args.new_ca)
    except (OSError, ValueError) as exc:
        print(f"certs: {exc}", file=sys.stderr)
        return 2
    names = ", ".join([*dns, *(str(ip) for ip in ips)])
    print(f"server certificate for {names}:\n  {paths.server_cert}\n  {paths.server_key}")
    print(f"CA ({'reused' if paths.reused_ca else 'new'}): {paths.ca_cert} (= {paths.ca_cert_crt})")
    if not paths.reused_ca:
        print("Install the CA on each headset once: see docs/webxr.md 'Trusting the station'.")
    print(
        "Gateway config, [source.options]:\n"
        f'  certfile = "{paths.server_cert}"\n  keyfile = "{paths.server_key}"'
    )
    return 0
