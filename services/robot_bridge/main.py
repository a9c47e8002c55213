"""``astro-teleop bridge``: run the robot bridge (simulated Astro by default).

Module-level imports stay light: the CLI imports this module to build ``--help``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from typing import Any

from astro_teleop.common.runtime import add_common_arguments, common_overrides

log = logging.getLogger("astro_teleop.bridge")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The bridge's flags: the shared ones plus driver, robot config and rate overrides."""
    add_common_arguments(parser)
    g = parser.add_argument_group("bridge")
    g.add_argument("--driver", metavar="NAME", help="robot driver (sim_astro, astro_hardware)")
    g.add_argument("--robot-config", metavar="TOML", help="robot config (default: builtin Astro)")
    g.add_argument("--rate-hz", type=float, help="control loop and joint_state rate [Hz]")
    g.add_argument(
        "--watchdog-timeout-ms", type=float, help="hold after this long without a command [ms]"
    )


def bridge_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The config overrides given on the command line."""
    out = common_overrides(args)
    if getattr(args, "driver", None):
        out["driver"] = {"type": args.driver}
    if getattr(args, "robot_config", None):
        out["robot_config"] = args.robot_config
    if getattr(args, "rate_hz", None) is not None:
        out["rate_hz"] = args.rate_hz
    if getattr(args, "watchdog_timeout_ms", None) is not None:
        out["watchdog_timeout_ms"] = args.watchdog_timeout_ms
    return out


def run(args: argparse.Namespace) -> int:
    """Serve until SIGINT/SIGTERM. Exit codes: 0 stopped, 2 bad config, 3 driver unavailable."""
    from astro_teleop.common.config import ConfigError, load_toml
    from astro_teleop.common.realtime import apply_realtime
    from astro_teleop.common.robot_model import load_robot, resolve_robot_config
    from astro_teleop.common.runtime import setup_logging, shutdown_event
    from astro_teleop.services.robot_bridge.bridge import SWITCH_INTERVAL_S, RobotBridge
    from astro_teleop.services.robot_bridge.config import BridgeConfig
    from astro_teleop.services.robot_bridge.drivers import DriverError

    setup_logging(args.log_level)
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        config = load_toml(BridgeConfig, args.config, bridge_overrides(args))
        robot = load_robot(resolve_robot_config(config.robot_config, config.network.robot_id))
        bridge = RobotBridge(config, robot)
    except ConfigError as exc:
        log.error("bad configuration: %s", exc)
        return 2
    # After start-up, before Zenoh's threads exist: they inherit the scheduling.
    bridge.realtime = apply_realtime(config.realtime, "bridge")
    with shutdown_event() as stop:
        try:
            bridge.run(stop)
        except DriverError as exc:
            log.error("%s", exc)
            return 3
    return 0
