"""``astro-teleop certs``: a CA and a station certificate the WebXR source serves over HTTPS."""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import json
import ssl
import stat
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.verification import PolicyBuilder, Store, VerificationError
from websockets.asyncio.client import connect
from websockets.typing import Origin

from astro_teleop.services.tracker_gateway import certs
from astro_teleop.services.tracker_gateway.sources.base import TrackerSourceError
from astro_teleop.services.tracker_gateway.sources.webxr import WebXRConfig, WebXRSource

TOKEN = "pytest-certs-token-0123456789"


def run_cli(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    certs.add_arguments(parser)
    return certs.run(parser.parse_args(list(argv)))


@pytest.fixture(scope="module")
def cert_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("certs")
    assert run_cli("--out", str(out), "--ip", "192.168.7.42", "--dns", "station.lan") == 0
    return out


def load_chain(path: Path) -> list[x509.Certificate]:
    return x509.load_pem_x509_certificates(path.read_bytes())


def test_server_certificate_names_every_address_and_chains_to_the_ca(cert_dir: Path) -> None:
    leaf, chained_ca = load_chain(cert_dir / "server.pem")
    ca = x509.load_pem_x509_certificate((cert_dir / "ca.pem").read_bytes())
    assert chained_ca == ca
    san = leaf.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    ips = set(san.get_values_for_type(x509.IPAddress))
    assert ips == {ipaddress.ip_address(a) for a in ("192.168.7.42", "127.0.0.1", "::1")}
    assert set(san.get_values_for_type(x509.DNSName)) == {"station.lan", "localhost"}
    assert (leaf.not_valid_after_utc - leaf.not_valid_before_utc).days <= 825
    store = Store([ca])
    for name in (x509.IPAddress(ipaddress.ip_address("192.168.7.42")), x509.DNSName("station.lan")):
        verifier = PolicyBuilder().store(store).build_server_verifier(name)
        chain = verifier.verify(leaf, [])
        assert chain[-1] == ca
    other = x509.IPAddress(ipaddress.ip_address("10.0.0.9"))
    with pytest.raises(VerificationError):
        PolicyBuilder().store(store).build_server_verifier(other).verify(leaf, [])


def test_every_file_is_owner_only(cert_dir: Path) -> None:
    for name in ("ca.pem", "ca.crt", "ca-key.pem", "server.pem", "server-key.pem"):
        mode = stat.S_IMODE((cert_dir / name).stat().st_mode)
        assert mode == 0o600, f"{name} has mode {oct(mode)}"
    assert stat.S_IMODE(cert_dir.stat().st_mode) == 0o700


def test_rerun_reuses_the_ca_so_headsets_keep_trusting(cert_dir: Path, tmp_path: Path) -> None:
    ca_before = (cert_dir / "ca.pem").read_bytes()
    leaf_before = load_chain(cert_dir / "server.pem")[0]
    assert run_cli("--out", str(cert_dir), "--ip", "192.168.7.43") == 0
    assert (cert_dir / "ca.pem").read_bytes() == ca_before
    leaf = load_chain(cert_dir / "server.pem")[0]
    assert leaf.serial_number != leaf_before.serial_number
    san = leaf.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert ipaddress.ip_address("192.168.7.43") in san.get_values_for_type(x509.IPAddress)
    assert run_cli("--out", str(cert_dir), "--ip", "192.168.7.42", "--dns", "station.lan") == 0
    assert run_cli("--out", str(tmp_path), "--ip", "not-an-ip") == 2


def test_https_page_and_wss_with_the_generated_ca(cert_dir: Path) -> None:
    cfg = WebXRConfig(
        host="127.0.0.1",
        port=0,
        certfile=cert_dir / "server.pem",
        keyfile=cert_dir / "server-key.pem",
        token=TOKEN,
    )
    trusting = ssl.create_default_context(cafile=str(cert_dir / "ca.pem"))
    with WebXRSource(cfg) as src:
        assert src.url.startswith("https://")
        with urllib.request.urlopen(f"https://localhost:{src.port}/", context=trusting) as r:
            assert b"app.js" in r.read()

        async def client() -> dict:
            async with connect(
                f"wss://127.0.0.1:{src.port}/ws",
                ssl=trusting,
                origin=Origin(f"https://127.0.0.1:{src.port}"),
            ) as ws:
                hello = {"v": 1, "type": "hello", "client": "pytest", "token": TOKEN}
                await ws.send(json.dumps(hello))
                return json.loads(await asyncio.wait_for(ws.recv(), 2.0))

        assert asyncio.run(client())["type"] == "welcome"
        default = ssl.create_default_context()  # does not trust our CA
        with pytest.raises(urllib.error.URLError, match="CERTIFICATE_VERIFY_FAILED"):
            urllib.request.urlopen(f"https://localhost:{src.port}/", context=default)


def test_missing_certificate_fails_at_open_with_the_fix(tmp_path: Path) -> None:
    cfg = WebXRConfig(
        host="127.0.0.1", port=0, certfile=tmp_path / "no.pem", keyfile=tmp_path / "k.pem"
    )
    with pytest.raises(TrackerSourceError, match="astro-teleop certs"):
        WebXRSource(cfg).open()
