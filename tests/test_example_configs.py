"""Every shipped example config loads with its service's config class (so none can rot)."""

from __future__ import annotations

from pathlib import Path

import pytest

from astro_teleop.common.config import load_toml
from astro_teleop.services.ik_server.config import IkServerConfig
from astro_teleop.services.mr_preview.config import PreviewConfig
from astro_teleop.services.robot_bridge.config import BridgeConfig
from astro_teleop.services.tracker_gateway.config import GatewayConfig

ROOT = Path(__file__).resolve().parents[1] / "services"


@pytest.mark.parametrize(
    ("path", "cls"),
    [
        ("ik_server/ik.toml", IkServerConfig),
        ("robot_bridge/bridge.toml", BridgeConfig),
        ("mr_preview/preview.toml", PreviewConfig),
        ("tracker_gateway/gateway.toml", GatewayConfig),
    ],
)
def test_example_config_loads(path: str, cls: type) -> None:
    config = load_toml(cls, ROOT / path)
    assert config.network == load_toml(cls, None).network
    assert config.zenoh.multicast_scouting is False
