"""``astro-teleop gateway``: run the tracker gateway (imports stay light until ``run``)."""

from __future__ import annotations

import argparse
import logging
from typing import Any

from astro_teleop.common.config import ConfigError, deep_merge, load_toml
from astro_teleop.common.runtime import common_overrides, setup_logging, shutdown_event

log = logging.getLogger("astro_teleop.gateway")

KNOWN_SOURCES = ("scripted", "replay", "webxr", "openxr")  # = sources.KNOWN_SOURCES (light import)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from astro_teleop.common.runtime import add_common_arguments

    add_common_arguments(parser)
    g = parser.add_argument_group("gateway")
    g.add_argument(
        "--source", choices=KNOWN_SOURCES, help="tracker source (overrides [source] type)"
    )
    g.add_argument("--record", metavar="FILE", help="record every raw tracker sample to FILE")
    g.add_argument(
        "--replay",
        "--replay-file",
        dest="replay",
        metavar="FILE",
        help="shorthand for --source replay with this recording",
    )
    g.add_argument("--layout", help="controller layout of layouts.toml (default: as reported)")
    g.add_argument("--seed", type=int, help="scripted source: motion seed")
    g.add_argument("--calibration-file", metavar="JSON", help="where calibrations are stored")
    g.add_argument(
        "--robot-config",
        metavar="TOML",
        help="robot config TOML or built-in robot name (default: the built-in robot named "
        "--robot-id, else astro)",
    )


def overrides_from(args: argparse.Namespace) -> dict[str, Any]:
    """The config tables the command-line flags override."""
    out: dict[str, Any] = common_overrides(args)
    source: dict[str, Any] = {}
    if args.replay:
        source = {"type": "replay", "options": {"path": args.replay}}
    if args.source:
        source["type"] = args.source
    if args.seed is not None:
        source = deep_merge(source, {"options": {"seed": args.seed}})
    if source:
        out["source"] = source
    if args.record:
        out["record"] = args.record
    if args.layout:
        out["input"] = {"layout": args.layout}
    calibration: dict[str, Any] = {}
    if args.calibration_file:
        calibration["file"] = args.calibration_file
    if args.robot_config:
        out["robot_config"] = args.robot_config
    if calibration:
        out["calibration"] = calibration
    return out


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    from astro_teleop.common.realtime import apply_realtime
    from astro_teleop.services.tracker_gateway.config import GatewayConfig
    from astro_teleop.services.tracker_gateway.gateway import TrackerGateway
    from astro_teleop.services.tracker_gateway.sources import create_source
    from astro_teleop.services.tracker_gateway.sources.base import TrackerSourceError

    try:
        config = load_toml(GatewayConfig, args.config, overrides_from(args))
        source = create_source(config.source.type, config.source.options)
        gateway = TrackerGateway(config, source=source)
    except ConfigError as exc:
        log.error("configuration error: %s", exc)
        return 2
    except TrackerSourceError as exc:
        log.error("tracker source failed: %s", exc)
        return 1
    # After start-up, before Zenoh's threads exist: they inherit the scheduling.
    gateway.realtime = apply_realtime(config.realtime, "gateway")
    with shutdown_event() as stop:
        try:
            gateway.run(stop)
        except (TrackerSourceError, ConfigError) as exc:
            log.error("tracker source failed: %s", exc)
            return 1
    return 0
