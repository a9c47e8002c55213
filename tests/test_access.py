"""The key table is the one source of authority: the README shows it, the router's ACL is it."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from astro_teleop.common.access import (
    KEY_TABLE,
    AccessGrant,
    puts,
    readme_table,
    router_acl,
)
from astro_teleop.common.config import ConfigError
from astro_teleop.common.keys import Keys
from astro_teleop.common.pki import ROLES
from astro_teleop.common.tls import ZenohTls
from astro_teleop.common.zenoh_session import ZenohConfig, zenoh_overrides

README = Path(__file__).resolve().parents[1] / "README.md"
NAMES = {role: [f"{role}-0001"] for role in ROLES}


def _rules(acl: dict, role: str, message: str, flow: str) -> set[str]:
    """Key expressions the ACL allows ``role`` for ``message`` in ``flow``."""
    policy = next(p for p in acl["policies"] if p["subjects"] == [role])
    out: set[str] = set()
    for rule in acl["rules"]:
        if rule["id"] in policy["rules"] and message in rule["messages"] and flow in rule["flows"]:
            assert rule["permission"] == "allow"
            out |= set(rule["key_exprs"])
    return out


def test_the_readme_key_table_is_the_code_s_table() -> None:
    text = README.read_text()
    for row in readme_table():
        assert row in text, f"README's key table lacks (or differs from) the row:\n{row}"


def test_every_single_writer_key_has_exactly_one_role() -> None:
    for k in KEY_TABLE:
        assert len(k.put) == 1, k
        assert not set(k.put) & set(k.subscribe), k


def test_the_acl_denies_by_default_and_grants_each_role_only_its_puts() -> None:
    acl = router_acl(Keys(), NAMES)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    root = Keys().root
    assert _rules(acl, "operator", "put", "ingress") == {
        f"{root}/trackers",
        f"{root}/gateway/diagnostics",
    }
    assert _rules(acl, "ik", "put", "ingress") == {
        f"{root}/joint_command",
        f"{root}/grasp_command",
        f"{root}/ik/preview",
        f"{root}/ik/diagnostics",
    }
    assert _rules(acl, "bridge", "put", "ingress") == {
        f"{root}/joint_state",
        f"{root}/camera/*",
        f"{root}/bridge/diagnostics",
    }
    assert _rules(acl, "preview", "put", "ingress") == {f"{root}/preview/diagnostics"}
    assert _rules(acl, "recorder", "put", "ingress") == {
        f"{root}/recorder/diagnostics",
        f"{root}/replay/diagnostics",
    }
    for role in ROLES:  # its own liveliness token only; everyone's diagnostics read
        tokens = _rules(acl, role, "liveliness_token", "ingress")
        assert all(t.startswith(f"{root}/alive/") and "*" not in t for t in tokens)
        assert f"{root}/*/diagnostics" in _rules(acl, role, "declare_subscriber", "ingress") or (
            role == "recorder"
        )
    assert _rules(acl, "recorder", "declare_subscriber", "ingress") == {f"{root}/**"}


def test_a_key_family_grants_each_of_its_keys_and_nothing_else() -> None:
    """``camera/*`` in the table: the bridge may put every camera's key, nobody else any."""
    keys = Keys()
    bridge = AccessGrant("bridge", tuple(puts("bridge")), ())
    assert bridge.may_put(keys, keys.camera("head")) and bridge.may_put(keys, keys.camera("left"))
    assert bridge.may_put(keys, keys.joint_state)
    assert not bridge.may_put(keys, keys.trackers)
    assert not bridge.may_put(keys, f"{keys.root}/camera/head/extra")
    for role in ("operator", "ik", "preview", "recorder"):
        grant = AccessGrant(role, tuple(puts(role, virtual_trackers=True)), ())
        assert not grant.may_put(keys, keys.camera("head")), role
    acl = router_acl(keys, NAMES)
    for role in ("operator", "preview"):
        assert f"{keys.root}/camera/*" in _rules(acl, role, "put", "egress"), role
    assert f"{keys.root}/camera/*" not in _rules(acl, "ik", "put", "egress")


def test_virtual_trackers_let_only_the_preview_put_trackers() -> None:
    acl = router_acl(Keys(), NAMES, virtual_trackers=True)
    assert f"{Keys().root}/trackers" in _rules(acl, "preview", "put", "ingress")
    assert "trackers" not in puts("recorder", virtual_trackers=True)


def test_a_role_without_certificates_gets_no_rule() -> None:
    acl = router_acl(Keys(), {"ik": ["ik-0001"]})
    assert [s["id"] for s in acl["subjects"]] == ["ik"]
    assert all(r["id"].startswith("ik:") for r in acl["rules"])


def test_tls_needs_client_mode_and_tls_endpoints() -> None:
    tls = ZenohTls("ca.pem", "ik.pem", "ik-key.pem")
    with pytest.raises(ConfigError, match=r"mode.*client"):
        ZenohConfig(mode="peer", connect=["tls/127.0.0.1:7447"], tls=tls)
    with pytest.raises(ConfigError, match=r"connect.*plain tcp/ is refused"):
        ZenohConfig(mode="client", connect=["tcp/127.0.0.1:7447"], tls=tls)
    with pytest.raises(ConfigError, match=r"tls\.key_file"):
        ZenohTls("ca.pem", "ik.pem", "")
    ZenohConfig(mode="client", connect=["tls/127.0.0.1:7447"], tls=tls)


def test_certs_flag_picks_the_command_s_role_and_a_tls_client() -> None:
    args = argparse.Namespace(command="gateway", certs=Path("/c"), cert_role=None)
    over = zenoh_overrides(args)
    assert over["mode"] == "client" and over["connect"] == ["tls/127.0.0.1:7447"]
    assert over["tls"] == {
        "ca_file": "/c/ca.pem",
        "cert_file": "/c/zenoh/operator.pem",
        "key_file": "/c/zenoh/operator-key.pem",
    }
    router = zenoh_overrides(argparse.Namespace(command="router", certs=Path("/c"), cert_role=None))
    assert router["listen"] == ["tls/127.0.0.1:7447"] and "mode" not in router
    health = argparse.Namespace(
        command="health", service="bridge", certs=Path("/c"), cert_role=None
    )
    assert zenoh_overrides(health)["tls"]["cert_file"] == "/c/zenoh/bridge.pem"
    with pytest.raises(ConfigError, match="choose one of"):
        zenoh_overrides(argparse.Namespace(command="ik", certs=Path("/c"), cert_role="admin"))
