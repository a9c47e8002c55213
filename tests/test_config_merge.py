"""Partial overrides merge onto the field's default instance: a key not given keeps its default.

The property runs over every top-level config class (each subcommand's, each driver's and each
tracker source's options): any subset of keys, at any depth, given with its default value must
give back exactly the default config. Rebuilding a nested table from the nested class's own
defaults (the old bug: ``{"zenoh": {"mode": "router"}}`` dropped the router's ``listen``) breaks
it at once.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from astro_teleop.common.config import from_mapping, load_toml, to_mapping
from astro_teleop.services.ik_server.config import IkServerConfig
from astro_teleop.services.launcher import UpConfig
from astro_teleop.services.mr_preview.config import PreviewConfig
from astro_teleop.services.robot_bridge.config import BridgeConfig
from astro_teleop.services.robot_bridge.drivers import DRIVERS
from astro_teleop.services.router import RouterConfig
from astro_teleop.services.tracker_gateway.config import GatewayConfig
from astro_teleop.services.tracker_gateway.sources import KNOWN_SOURCES, source_config

SERVICES_DIR = Path(__file__).resolve().parents[1] / "services"

SERVICE_CONFIGS: list[type] = [
    UpConfig,
    RouterConfig,
    IkServerConfig,
    BridgeConfig,
    GatewayConfig,
    PreviewConfig,
]
OPTION_CONFIGS: list[type] = [
    *(entry.config_cls for entry in DRIVERS.values()),
    *(type(source_config(name, {})) for name in KNOWN_SOURCES),
]
CONFIG_CLASSES = SERVICE_CONFIGS + OPTION_CONFIGS


def _leaf_paths(obj: Any, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Dotted paths (as tuples) of every non-table key of a config instance."""
    out: list[tuple[str, ...]] = []
    for f in dataclasses.fields(obj):
        if not f.init:
            continue
        value = getattr(obj, f.name)
        path = (*prefix, f.name)
        out += _leaf_paths(value, path) if dataclasses.is_dataclass(value) else [path]
    return out


def _partial(default: Any, paths: list[tuple[str, ...]]) -> dict[str, Any]:
    """A nested mapping giving only ``paths``, each with its value in ``default``."""
    data: dict[str, Any] = {}
    for path in paths:
        value: Any = default
        for name in path:
            value = getattr(value, name)
        table = data
        for name in path[:-1]:
            table = table.setdefault(name, {})
        table[path[-1]] = to_mapping(value)
    return data


@pytest.mark.parametrize("cls", CONFIG_CLASSES, ids=lambda c: c.__name__)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_keys_not_given_keep_their_documented_default(cls: type, data: st.DataObject) -> None:
    default = cls()
    paths = _leaf_paths(default)
    chosen = data.draw(st.lists(st.sampled_from(paths), unique=True), label="given keys")
    assert from_mapping(cls, _partial(default, chosen)) == default


def test_partial_zenoh_table_keeps_the_parents_own_default() -> None:
    router = load_toml(RouterConfig, None, {"zenoh": {"mode": "router"}})
    assert router.zenoh.connect == [] and router.zenoh.listen == ["tcp/127.0.0.1:7447"]
    moved = load_toml(RouterConfig, None, {"zenoh": {"listen": ["tcp/127.0.0.1:17447"]}})
    assert moved.zenoh.listen == ["tcp/127.0.0.1:17447"]
    assert moved.zenoh.connect == [], "a router connects nowhere unless told"
    up = load_toml(UpConfig, None, {"zenoh": {"mode": "router"}, "source": "virtual"})
    assert up.zenoh.listen == ["tcp/127.0.0.1:7447"] and up.source == "virtual"
    assert up.configs == UpConfig().configs and up.network == UpConfig().network


def _documented(obj: Any) -> Any:
    """``to_mapping``, with a registry entry's free-form ``options`` replaced by its typed,
    defaulted ``parsed`` form (the example file spells every option out)."""
    if dataclasses.is_dataclass(obj):
        out = {f.name: _documented(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
        if "options" in out and hasattr(obj, "parsed"):  # [driver]
            out["options"] = to_mapping(obj.parsed)
        elif "options" in out and out.keys() >= {"type", "read_timeout_s"}:  # [source]
            out["options"] = to_mapping(source_config(obj.type, obj.options))
        return out
    return to_mapping(obj)


@pytest.mark.parametrize(
    ("path", "cls"),
    [
        ("up.toml", UpConfig),
        ("ik_server/ik.toml", IkServerConfig),
        ("robot_bridge/bridge.toml", BridgeConfig),
        ("mr_preview/preview.toml", PreviewConfig),
        ("tracker_gateway/gateway.toml", GatewayConfig),
    ],
)
def test_shipped_example_config_is_the_documented_default(path: str, cls: type) -> None:
    """Each example says it shows every key with its default: hold it to that."""
    assert _documented(load_toml(cls, SERVICES_DIR / path)) == _documented(cls())
