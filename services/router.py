"""``astro-teleop router``: a Zenoh router inside this process (no zenohd binary needed).

For multi-machine setups: run it on the robot-side machine with ``--listen tcp/0.0.0.0:7447``
and point every service at it with ``--connect tcp/<that machine>:7447``.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass, field

from astro_teleop.common.zenoh_session import DEFAULT_ROUTER_ENDPOINT, ZenohConfig

log = logging.getLogger("astro_teleop.router")


def _router_zenoh() -> ZenohConfig:
    return ZenohConfig(mode="router", connect=[], listen=[DEFAULT_ROUTER_ENDPOINT])


@dataclass
class RouterConfig:
    """Router settings: only the ``[zenoh]`` table (mode is forced to ``router``)."""

    zenoh: ZenohConfig = field(default_factory=_router_zenoh)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from astro_teleop.common.runtime import add_common_arguments

    add_common_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from astro_teleop.common.config import load_toml
    from astro_teleop.common.runtime import setup_logging, shutdown_event
    from astro_teleop.common.zenoh_session import open_session, zenoh_overrides

    setup_logging(args.log_level)
    over = zenoh_overrides(args)
    over["mode"] = "router"
    config = load_toml(RouterConfig, args.config, {"zenoh": over})
    with shutdown_event() as stop, open_session(config.zenoh) as session:
        log.info("Zenoh router %s listening on %s", session.zid(), ", ".join(config.zenoh.listen))
        print(f"router listening on {', '.join(config.zenoh.listen)}", flush=True)
        stop.wait()
    return 0
