"""``astro-teleop ik``: run the IK server."""

from __future__ import annotations

import argparse
import logging

from astro_teleop.common.runtime import add_common_arguments

log = logging.getLogger("astro_teleop.ik")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser)
    parser.add_argument(
        "--robot-config", metavar="TOML", help="robot config (default: the built-in Astro)"
    )
    parser.add_argument("--rate-hz", type=float, help="control rate [Hz] (default 250)")


def load_config(args: argparse.Namespace):
    from astro_teleop.common.config import load_toml
    from astro_teleop.common.runtime import common_overrides
    from astro_teleop.services.ik_server.config import IkServerConfig

    over = common_overrides(args)
    if args.robot_config:
        over["robot_config"] = args.robot_config
    if args.rate_hz:
        over["rate_hz"] = args.rate_hz
    return load_toml(IkServerConfig, args.config, over)


def run(args: argparse.Namespace) -> int:
    from astro_teleop.common.realtime import apply_realtime
    from astro_teleop.common.robot_model import load_robot, resolve_robot_config
    from astro_teleop.common.runtime import setup_logging, shutdown_event
    from astro_teleop.common.zenoh_session import open_session
    from astro_teleop.services.ik_server.server import IkServer

    setup_logging(args.log_level)
    config = load_config(args)
    robot = load_robot(resolve_robot_config(config.robot_config, config.network.robot_id))
    server = IkServer(config, robot)
    # After start-up, before Zenoh's threads exist: they inherit the scheduling.
    server.realtime = apply_realtime(config.realtime, "IK")
    with shutdown_event() as stop, open_session(config.zenoh) as session:
        server.run(session, stop)
    log.info("IK server stopped")
    return 0
