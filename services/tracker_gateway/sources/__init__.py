"""Tracker sources by name, each imported only when chosen (WebXR/OpenXR deps stay optional).

``create_source("scripted", {"seed": 3})`` imports
``astro_teleop.services.tracker_gateway.sources.scripted`` (which registers itself with
:func:`~astro_teleop.services.tracker_gateway.sources.base.register_source`), builds its config
dataclass from the ``[source.options]`` table strictly and returns the source.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

from astro_teleop.common.config import ConfigError, from_mapping
from astro_teleop.services.tracker_gateway.sources.base import (
    SOURCES,
    TrackerSource,
    TrackerSourceError,
)

KNOWN_SOURCES = ("scripted", "replay", "webxr", "openxr")
"""Source names; module ``sources/<name>.py`` registers each."""


def source_config(name: str, options: Mapping[str, Any]) -> Any:
    """The typed config of source ``name`` built from ``options`` (errors name
    ``source.options.<key>``)."""
    if name not in KNOWN_SOURCES:
        raise ConfigError(
            "source.type",
            f"unknown tracker source {name!r}; valid choices: {', '.join(KNOWN_SOURCES)}",
        )
    if name not in SOURCES:
        try:
            importlib.import_module(f"{__name__}.{name}")
        except ImportError as exc:
            raise TrackerSourceError(
                f"tracker source {name!r} cannot be loaded ({exc}); is its dependency installed?"
            ) from exc
    if name not in SOURCES:
        raise ConfigError("source.type", f"module sources/{name}.py did not register {name!r}")
    config_cls, _ = SOURCES[name]
    return from_mapping(config_cls, options, prefix="source.options")


def create_source(name: str, options: Mapping[str, Any]) -> TrackerSource:
    """Build tracker source ``name`` with its options (``[source.options]`` table)."""
    config = source_config(name, options)
    _, factory = SOURCES[name]
    return factory(config)
