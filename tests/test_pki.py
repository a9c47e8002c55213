"""The deployment's CA and the Zenoh mutual-TLS certificates (``common/pki.py``, ``certs``)."""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import json
import os
import shutil
import stat
import threading
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
from netutil import free_port

from astro_teleop.common import pki
from astro_teleop.services.tracker_gateway import certs

NOW = dt.datetime.now(dt.UTC)
DAY = dt.timedelta(days=1)


def run_cli(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    certs.add_arguments(parser)
    return certs.run(parser.parse_args(list(argv)))


def leaf(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificates(path.read_bytes())[0]


def snapshot(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.fixture
def zdir(tmp_path: Path) -> Path:
    """A folder with a CA, the router certificate and every role's certificate."""
    d = tmp_path / "certs"
    pki.ensure_zenoh_certs(d, pki.ROLES, router_hosts=["robot.lan", "10.0.0.7"])
    return d


# --------------------------------------------------------------------------- files


def test_every_file_is_0600_and_every_folder_0700(tmp_path: Path) -> None:
    d = tmp_path / "a" / "certs"
    old = os.umask(0o022)
    try:
        assert run_cli("--out", str(d), "--ip", "192.168.7.42") == 0
        assert run_cli("--out", str(d), "--zenoh") == 0
        pki.revoke(d, pki.certificate_common_name(d / "zenoh" / "ik.pem"))
        assert run_cli("--out", str(d), "--zenoh", "--new-ca") == 0
    finally:
        os.umask(old)
    files = [p for p in d.rglob("*") if p.is_file()]
    folders = [d, *(p for p in d.rglob("*") if p.is_dir())]
    names = {p.name for p in files}
    assert {"ca.pem", "ca.crt", "ca-key.pem", "router.pem", "ik-key.pem", "issued.json"} <= names
    assert any(p.parent.name.startswith("retired-") for p in folders)
    for p in files:
        assert stat.S_IMODE(p.stat().st_mode) == 0o600, f"{p} {oct(p.stat().st_mode)}"
    for p in folders:
        assert stat.S_IMODE(p.stat().st_mode) == 0o700, f"{p} {oct(p.stat().st_mode)}"
    assert not [p for p in files if p.name.endswith(".tmp")]  # atomic writes left nothing


def test_role_files_are_paths_only_and_check_the_role(tmp_path: Path) -> None:
    f = pki.role_files(tmp_path / "nowhere", "operator")
    assert f == pki.RoleFiles(
        ca=tmp_path / "nowhere" / "ca.pem",
        cert=tmp_path / "nowhere" / "zenoh" / "operator.pem",
        key=tmp_path / "nowhere" / "zenoh" / "operator-key.pem",
    )
    assert pki.role_files(tmp_path, "router").cert == tmp_path / "zenoh" / "router.pem"
    assert not (tmp_path / "nowhere").exists()
    with pytest.raises(pki.UnknownRoleError, match="valid: router, operator, ik"):
        pki.role_files(tmp_path, "../ca")
    assert pki.ROLES == ("operator", "ik", "bridge", "preview", "recorder")


def test_certificates_chain_to_the_ca_with_the_right_usages(zdir: Path) -> None:
    ca = x509.load_pem_x509_certificate((zdir / "ca.pem").read_bytes())
    issued = {c.common_name: c for c in pki.inventory(zdir)}
    for role in pki.CERT_ROLES:
        files = pki.role_files(zdir, role)
        cert, chained_ca = x509.load_pem_x509_certificates(files.cert.read_bytes())
        assert chained_ca == ca
        cert.verify_directly_issued_by(ca)
        assert isinstance(cert.public_key(), ec.EllipticCurvePublicKey)
        assert isinstance(cert.public_key().curve, ec.SECP256R1)
        assert isinstance(cert.signature_hash_algorithm, hashes.SHA256)
        cn = pki.certificate_common_name(files.cert)
        assert cn.startswith(f"{role}-") and len(cn) == len(role) + 9
        int(cn[-8:], 16)
        entry = issued[cn]
        assert (entry.role, entry.serial, entry.revoked) == (role, cert.serial_number, False)
        assert entry.not_after == cert.not_valid_after_utc
        ou = cert.subject.get_attributes_for_oid(NameOID.ORGANIZATIONAL_UNIT_NAME)
        assert ou[0].value == role
        eku = set(cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value)
        basic = cert.extensions.get_extension_for_class(x509.BasicConstraints).value
        assert not basic.ca
        if role == "router":
            assert eku == {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH}
            san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
            assert set(san.get_values_for_type(x509.DNSName)) == {"localhost", "robot.lan"}
            assert set(san.get_values_for_type(x509.IPAddress)) == {
                ipaddress.ip_address(a) for a in ("127.0.0.1", "::1", "10.0.0.7")
            }
        else:
            assert eku == {ExtendedKeyUsageOID.CLIENT_AUTH}
        days = (cert.not_valid_after_utc - cert.not_valid_before_utc) / DAY
        assert days == pytest.approx(pki.DEFAULT_ZENOH_DAYS, abs=1e-3)


# --------------------------------------------------------------------------- reuse


def test_valid_certificates_are_reused_byte_for_byte(zdir: Path) -> None:
    before = snapshot(zdir)
    again = pki.ensure_zenoh_certs(zdir, ["ik", "operator"])
    assert list(again) == ["router", "ik", "operator"]
    assert again["ik"] == pki.role_files(zdir, "ik")
    assert snapshot(zdir) == before
    assert run_cli("--out", str(zdir), "--zenoh") == 0
    assert snapshot(zdir) == before


def test_expired_revoked_or_soon_expiring_certificates_are_reissued(
    zdir: Path, tmp_path: Path
) -> None:
    cn = {r: pki.certificate_common_name(pki.role_files(zdir, r).cert) for r in pki.CERT_ROLES}
    pki.issue_role_cert(zdir, "ik", not_after=NOW - DAY)  # expired
    pki.revoke(zdir, cn["bridge"])
    pki.issue_role_cert(zdir, "preview", not_after=NOW + 10 * DAY)  # within 30 days
    other = tmp_path / "other"
    pki.issue_role_cert(other, "recorder")  # another CA's, copied over
    for suffix in (".pem", "-key.pem"):
        shutil.copy(other / "zenoh" / f"recorder{suffix}", zdir / "zenoh" / f"recorder{suffix}")
    expired_ik = pki.certificate_common_name(pki.role_files(zdir, "ik").cert)
    operator_bytes = pki.role_files(zdir, "operator").cert.read_bytes()

    results = {r.role: r for r in pki.ensure_zenoh_certs_detailed(zdir, pki.ROLES)}

    assert {r: (o.reused, o.reason) for r, o in results.items()} == {
        "router": (True, "valid"),
        "operator": (True, "valid"),
        "ik": (False, "expired"),
        "bridge": (False, "revoked"),
        "preview": (False, "expires within 30 days"),
        "recorder": (False, "not issued by this CA"),
    }
    now_cn = {r: pki.certificate_common_name(pki.role_files(zdir, r).cert) for r in pki.ROLES}
    assert now_cn["operator"] == cn["operator"]
    assert pki.role_files(zdir, "operator").cert.read_bytes() == operator_bytes
    for role in ("ik", "bridge", "preview", "recorder"):
        assert now_cn[role] != cn[role]
        assert results[role].cert.common_name == now_cn[role]
        assert leaf(pki.role_files(zdir, role).cert).not_valid_after_utc > NOW + 300 * DAY
    assert now_cn["ik"] != expired_ik
    names = [c.common_name for c in pki.inventory(zdir)]
    assert len(names) == len(set(names))  # every issuance a new common name


def test_router_certificate_is_reissued_for_a_new_host_and_keeps_the_old_ones(
    zdir: Path,
) -> None:
    before = pki.certificate_common_name(zdir / "zenoh" / "router.pem")
    pki.ensure_zenoh_certs(zdir, [], router_hosts=["robot.lan"])  # already named: reused
    assert pki.certificate_common_name(zdir / "zenoh" / "router.pem") == before
    pki.ensure_zenoh_certs(zdir, [], router_hosts=["10.0.0.8"])
    cert = leaf(zdir / "zenoh" / "router.pem")
    assert pki.common_name_of(cert) != before
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    ips = {str(ip) for ip in san.get_values_for_type(x509.IPAddress)}
    assert ips == {"127.0.0.1", "::1", "10.0.0.7", "10.0.0.8"}
    assert "robot.lan" in san.get_values_for_type(x509.DNSName)


# --------------------------------------------------------------------------- inventory


def test_expired_and_revoked_certificates_are_not_admitted(zdir: Path) -> None:
    allowed = pki.allowed_common_names(zdir)
    assert list(allowed) == list(pki.CERT_ROLES)
    ik = pki.certificate_common_name(zdir / "zenoh" / "ik.pem")
    assert allowed["ik"] == [ik]
    pki.issue_role_cert(zdir, "preview", not_after=NOW - DAY)
    old = pki.certificate_common_name(zdir / "zenoh" / "preview.pem")
    assert old not in pki.allowed_common_names(zdir)["preview"]
    assert old in pki.allowed_common_names(zdir, now=NOW - 2 * DAY)["preview"]
    (expired,) = [c for c in pki.inventory(zdir) if c.common_name == old]
    assert expired.not_after < NOW and expired.role == "preview" and not expired.revoked
    # the replaced (still valid, not revoked) preview certificate stays admitted
    assert len(pki.allowed_common_names(zdir)["preview"]) == 1

    assert run_cli("--out", str(zdir), "--revoke", ik) == 0
    assert "ik" not in pki.allowed_common_names(zdir)
    (entry,) = [c for c in pki.inventory(zdir) if c.common_name == ik]
    assert entry.revoked
    assert pki.revoke(zdir, ik) == entry  # idempotent
    doc = json.loads((zdir / "zenoh" / "issued.json").read_text())
    assert doc["version"] == 1 and len(doc["certificates"]) == len(pki.inventory(zdir))


def test_revoke_says_to_restart_the_router_and_names_unknown_common_names(
    zdir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cn = pki.certificate_common_name(zdir / "zenoh" / "bridge.pem")
    assert run_cli("--out", str(zdir), "--revoke", cn) == 0
    out = capsys.readouterr().out
    assert f"revoked {cn} (role bridge" in out
    assert "Restart the Zenoh router" in out and "--role bridge" in out
    before = snapshot(zdir)
    assert run_cli("--out", str(zdir), "--revoke", "bridge-00000000") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'bridge-00000000'" in err and cn in err
    assert snapshot(zdir) == before
    with pytest.raises(KeyError) as info:
        pki.revoke(zdir, "nobody")
    assert str(info.value).startswith("no certificate with common name 'nobody'")


# --------------------------------------------------------------------------- the CA


def test_new_ca_retires_the_old_one_and_everything_it_signed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "certs"
    assert run_cli("--out", str(d), "--ip", "192.168.7.42", "--zenoh") == 0
    assert (d / "server.pem").is_file()
    old = snapshot(d)
    assert run_cli("--out", str(d), "--zenoh") == 0  # a re-run never replaces the CA
    assert (d / "ca.pem").read_bytes() == old["ca.pem"]
    assert (d / "ca-key.pem").read_bytes() == old["ca-key.pem"]
    capsys.readouterr()

    assert run_cli("--out", str(d), "--zenoh", "--new-ca") == 0
    out = capsys.readouterr().out
    (retired,) = pki.retired_folders(d)
    assert retired.name.startswith("retired-") and retired.name.endswith("Z")
    assert "NEW CA" in out and str(retired) in out and "must now trust the new CA" in out
    assert "WebXR server certificate was retired" in out
    moved = snapshot(retired)
    for name in ("ca.pem", "ca.crt", "ca-key.pem", "server.pem", "zenoh/issued.json"):
        assert moved[name] == old[name]
    assert not (d / "server.pem").exists()  # --zenoh alone issues no WebXR certificate
    new_ca = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
    assert (d / "ca.pem").read_bytes() != old["ca.pem"]
    old_names = {c.common_name for c in pki.inventory(retired)}
    assert not old_names & {c.common_name for c in pki.inventory(d)}
    for role in pki.CERT_ROLES:
        leaf(pki.role_files(d, role).cert).verify_directly_issued_by(new_ca)

    assert run_cli("--out", str(d), "--new-ca") == 0  # twice within a second: a second folder
    assert len(pki.retired_folders(d)) == 2
    assert (d / "server.pem").is_file()


@pytest.mark.parametrize("damage", ["other_key", "garbage_key", "no_key", "no_cert"])
def test_a_broken_ca_is_an_error_naming_the_file(
    tmp_path: Path, damage: str, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "certs"
    pki.ensure_ca(d)
    if damage == "other_key":
        pki.ensure_ca(tmp_path / "other")
        shutil.copy(tmp_path / "other" / "ca-key.pem", d / "ca-key.pem")
    elif damage == "garbage_key":
        (d / "ca-key.pem").write_bytes(b"-----BEGIN PRIVATE KEY-----\nnope\n")
    elif damage == "no_key":
        (d / "ca-key.pem").unlink()
    else:
        (d / "ca.pem").unlink()
    before = snapshot(d)
    for argv in (["--zenoh"], ["--ip", "10.0.0.1"]):
        assert run_cli("--out", str(d), *argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1, err
        named = "ca.pem" if damage == "no_cert" else "ca-key.pem"
        assert f"{d / named}:" in err
        assert "--new-ca" in err
        assert snapshot(d) == before  # nothing replaced, nothing issued
    if damage == "other_key":
        assert "does not match" in err
    with pytest.raises(pki.CAError) as info:
        pki.ensure_zenoh_certs(d, ["ik"])
    assert info.value.path.name == ("ca.pem" if damage == "no_cert" else "ca-key.pem")
    assert run_cli("--out", str(d), "--zenoh", "--new-ca") == 0  # the way out


def test_days_set_the_validity_of_new_certificates_and_of_a_new_ca(tmp_path: Path) -> None:
    d = tmp_path / "certs"
    argv = ["--out", str(d), "--zenoh", "--role", "ik", "--days", "12", "--ca-days", "400"]
    assert run_cli(*argv) == 0
    ca = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
    assert (ca.not_valid_after_utc - ca.not_valid_before_utc) / DAY == pytest.approx(400)
    ik = leaf(d / "zenoh" / "ik.pem")
    assert (ik.not_valid_after_utc - ik.not_valid_before_utc) / DAY == pytest.approx(12)
    assert not (d / "zenoh" / "operator.pem").exists()
    before = snapshot(d)
    assert run_cli(*argv) == 0  # a 12-day certificate is not renewed at every run
    assert snapshot(d) == before
    assert run_cli("--out", str(d), "--ip", "10.0.0.1", "--server-days", "30") == 0
    server = leaf(d / "server.pem")
    assert (server.not_valid_after_utc - server.not_valid_before_utc) / DAY == pytest.approx(30)
    assert (d / "zenoh" / "ik.pem").read_bytes() == before["zenoh/ik.pem"]


def test_zenoh_alone_leaves_the_webxr_certificate_alone(tmp_path: Path) -> None:
    d = tmp_path / "certs"
    assert run_cli("--out", str(d), "--ip", "10.0.0.1") == 0
    server = (d / "server.pem").read_bytes()
    assert run_cli("--out", str(d), "--zenoh") == 0
    assert (d / "server.pem").read_bytes() == server
    assert run_cli("--out", str(d), "--zenoh", "--webxr") == 0
    assert (d / "server.pem").read_bytes() != server


def test_older_world_readable_ca_files_are_tightened(tmp_path: Path) -> None:
    d = tmp_path / "certs"
    pki.ensure_ca(d)
    os.chmod(d / "ca.pem", 0o644)
    os.chmod(d, 0o755)
    pki.ensure_zenoh_certs(d, [])
    assert stat.S_IMODE((d / "ca.pem").stat().st_mode) == 0o600
    assert stat.S_IMODE(d.stat().st_mode) == 0o700


# --------------------------------------------------------------------------- CLI


def test_list_shows_every_certificate_with_expiry_and_flags(
    zdir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run_cli("--out", str(zdir), "--ip", "10.0.0.1", "--zenoh") == 0
    revoked = pki.certificate_common_name(zdir / "zenoh" / "bridge.pem")
    pki.revoke(zdir, revoked)
    replaced = pki.certificate_common_name(zdir / "zenoh" / "ik.pem")
    pki.issue_role_cert(zdir, "ik", not_after=NOW - 3 * DAY)
    expired = pki.certificate_common_name(zdir / "zenoh" / "ik.pem")
    capsys.readouterr()

    assert run_cli("--out", str(zdir), "--list") == 0
    lines = capsys.readouterr().out.splitlines()
    ca = x509.load_pem_x509_certificate((zdir / "ca.pem").read_bytes())
    assert lines[0].startswith(f"CA {zdir / 'ca.pem'}: 'astro-teleop operator station CA'")
    assert f"expires {ca.not_valid_after_utc:%Y-%m-%d}" in lines[0]
    assert " ".join(lines[1].split()) == "FILE ROLE COMMON NAME EXPIRES DAYS LEFT FLAGS"
    rows = {line.split()[0] + " " + line.split()[2]: line.split() for line in lines[2:]}
    for role in pki.CERT_ROLES:
        cert = leaf(pki.role_files(zdir, role).cert)
        cn = pki.common_name_of(cert)
        row = rows[f"zenoh/{role}.pem {cn}"]
        assert row[1] == role and row[3] == f"{cert.not_valid_after_utc:%Y-%m-%d}"
        days_left = int((cert.not_valid_after_utc - dt.datetime.now(dt.UTC)) / DAY)
        assert int(row[4]) == days_left
    assert rows[f"zenoh/ik.pem {expired}"][4:] == ["-3", "EXPIRED"]
    assert rows[f"zenoh/bridge.pem {revoked}"][5:] == ["REVOKED"]
    assert rows[f"(replaced) {replaced}"][1] == "ik"
    assert rows[f"(replaced) {replaced}"][5:] == []
    assert rows["server.pem localhost"][1] == "webxr-server"
    assert rows["ca.pem astro-teleop"][1] == "ca"
    assert not any("-key.pem" in line or "issued.json" in line for line in lines)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--zenoh", "--role", "pilot"], "'pilot': unknown role; valid: operator, ik"),
        (["--zenoh", "--days", "0"], "--days must be >= 1"),
        (["--zenoh", "--days", "soon"], "--days must be a whole number"),
        (["--ca-days", "-5"], "--ca-days must be >= 1"),
        (["--zenoh", "--router-host", "a b"], "neither an IP address nor a DNS name"),
        (["--role", "ik"], "--role applies to Zenoh certificates: add --zenoh"),
        (["--days", "30"], "--days applies to Zenoh certificates"),
        (["--list", "--zenoh"], "--list does not go with --zenoh"),
        (["--list", "--revoke", "ik-1"], "do not go together"),
        (["--ip", "not-an-ip"], "does not appear to be an IPv4 or IPv6 address"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    tmp_path: Path, argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "certs"
    assert run_cli("--out", str(d), *argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("certs: ") and err.count("\n") == 1 and message in err, err
    assert not d.exists()  # nothing was written


def test_list_of_a_missing_folder_is_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run_cli("--out", str(tmp_path / "none"), "--list") == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_command_line_entry_point(tmp_path: Path) -> None:
    from astro_teleop.services.cli import main

    assert main(["certs", "--out", str(tmp_path), "--zenoh", "--role", "ik"]) == 0
    assert set(pki.allowed_common_names(tmp_path)) == {"router", "ik"}


# --------------------------------------------------------------------------- real Zenoh


def _tls_config(files: pki.RoleFiles, endpoint: str, router: bool, ca: Path) -> zenoh.Config:
    tls: dict[str, object] = {
        "root_ca_certificate": str(ca),
        "enable_mtls": True,
        "connect_certificate": str(files.cert),
        "connect_private_key": str(files.key),
        "verify_name_on_connect": True,
    }
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("router" if router else "client"))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if router:
        tls |= {"listen_certificate": str(files.cert), "listen_private_key": str(files.key)}
        conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
        conf.insert_json5("connect/endpoints", "[]")
    else:
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("connect/timeout_ms", "2000")
    conf.insert_json5("transport/link/tls", json.dumps(tls))
    return conf


def test_zenoh_mutual_tls_admits_this_cas_certificates_only(zdir: Path, tmp_path: Path) -> None:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    ca = zdir / "ca.pem"
    router = pki.role_files(zdir, "router")
    operator = pki.role_files(zdir, "operator")
    ik = pki.role_files(zdir, "ik")
    stranger = pki.issue_role_cert(tmp_path / "other", "operator")  # another CA's
    got = threading.Event()
    payloads: list[bytes] = []

    def on_sample(sample: zenoh.Sample) -> None:
        payloads.append(sample.payload.to_bytes())
        got.set()

    with zenoh.open(_tls_config(router, endpoint, True, ca)):
        with (
            zenoh.open(_tls_config(operator, endpoint, False, ca)) as pub,
            zenoh.open(_tls_config(ik, endpoint, False, ca)) as sub,
        ):
            subscriber = sub.declare_subscriber("pki/test", on_sample)
            for _ in range(100):  # until the subscription has reached the router
                pub.put("pki/test", b"over mutual TLS")
                if got.wait(0.05):
                    break
            subscriber.undeclare()
        assert payloads and payloads[0] == b"over mutual TLS"
        with pytest.raises(zenoh.ZError), zenoh.open(_tls_config(stranger, endpoint, False, ca)):
            pass
