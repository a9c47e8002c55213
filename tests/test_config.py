"""Typed TOML configs: unknown keys, wrong types and bad choices name the key and the choices."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from astro_teleop.common.config import ConfigError, from_mapping, load_toml
from astro_teleop.common.runtime import ServiceBase
from astro_teleop.common.zenoh_session import ZenohConfig


@dataclass
class Inner:
    rate_hz: float = 250.0
    mode: Literal["a", "b"] = "a"


@dataclass
class Outer:
    inner: Inner = field(default_factory=Inner)
    names: list[str] = field(default_factory=list)
    gains: dict[str, float] = field(default_factory=dict)
    pair: tuple[float, float] = (0.0, 1.0)


def test_builds_nested_dataclasses_and_converts_ints_to_floats() -> None:
    cfg = from_mapping(
        Outer, {"inner": {"rate_hz": 500}, "names": ["x"], "gains": {"k": 2}, "pair": [1, 2]}
    )
    assert cfg.inner.rate_hz == 500.0 and isinstance(cfg.inner.rate_hz, float)
    assert cfg.names == ["x"] and cfg.gains == {"k": 2.0} and cfg.pair == (1.0, 2.0)


@pytest.mark.parametrize(
    ("data", "key", "text"),
    [
        ({"inner": {"rate_hzz": 1}}, "inner.rate_hzz", "valid keys: mode, rate_hz"),
        ({"inner": {"mode": "c"}}, "inner.mode", "valid choices: 'a', 'b'"),
        ({"inner": {"rate_hz": "fast"}}, "inner.rate_hz", "expected a number"),
        ({"inner": {"rate_hz": True}}, "inner.rate_hz", "expected a number"),
        ({"names": "x"}, "names", "expected an array"),
        ({"names": [1]}, "names[0]", "expected a string"),
        ({"gains": {"k": "x"}}, "gains.k", "expected a number"),
        ({"pair": [1]}, "pair", "expected 2 items"),
        ({"inner": 3}, "inner", "expected a table"),
    ],
)
def test_errors_name_the_key_and_the_valid_choices(data: dict, key: str, text: str) -> None:
    with pytest.raises(ConfigError) as err:
        from_mapping(Outer, data)
    assert err.value.key == key
    assert text in str(err.value)


def test_load_toml_names_the_file_and_applies_overrides(tmp_path: Path) -> None:
    path = tmp_path / "svc.toml"
    path.write_text('[network]\nrobot_id = "astro-2"\n[zenoh]\nmode = "client"\n')
    cfg = load_toml(ServiceBase, path, {"zenoh": {"connect": ["tcp/127.0.0.1:9"]}})
    assert cfg.network.robot_id == "astro-2"
    assert cfg.zenoh == ZenohConfig(mode="client", connect=["tcp/127.0.0.1:9"])
    path.write_text('[zenoh]\nmode = "mesh"\n')
    with pytest.raises(ConfigError) as err:
        load_toml(ServiceBase, path)
    assert str(path) in str(err.value) and "zenoh.mode" in str(err.value)
    assert "'peer', 'client', 'router'" in str(err.value)


def test_load_toml_reports_syntax_errors_and_missing_files(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[zenoh\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_toml(ServiceBase, bad)
    with pytest.raises(ConfigError, match="not found"):
        load_toml(ServiceBase, tmp_path / "missing.toml")
