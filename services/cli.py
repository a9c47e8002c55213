"""``astro-teleop``: one console entry point, one subcommand per service.

Each service module exposes ``add_arguments(parser)`` and ``run(args) -> int``; they are imported
only when their subcommand runs, so ``astro-teleop gateway`` on an operator laptop does not load
the IK stack.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS: dict[str, tuple[str, str]] = {
    "gateway": ("astro_teleop.services.tracker_gateway.main", "tracker gateway (operator station)"),
    "ik": ("astro_teleop.services.ik_server.main", "IK server"),
    "bridge": (
        "astro_teleop.services.robot_bridge.main",
        "robot bridge (Astro driver or simulator)",
    ),
    "preview": ("astro_teleop.services.mr_preview.main", "mixed-reality preview (viser, browser)"),
    "up": ("astro_teleop.services.launcher", "all four services in simulation on this machine"),
    "router": ("astro_teleop.services.router", "a Zenoh router in-process (no zenohd needed)"),
    "robot": (
        "astro_teleop.services.robot_info",
        "what a robot config means: joints, operator joint sets, grasp types, pairs",
    ),
    "health": ("astro_teleop.services.health", "is a service (or the router) healthy? exit 0/1"),
    "record": (
        "astro_teleop.services.recorder.record",
        "record every key of one robot to an MCAP file (until Ctrl-C)",
    ),
    "replay": (
        "astro_teleop.services.recorder.replay",
        "republish a recording's keys with their recorded timing",
    ),
    "rerun": (
        "astro_teleop.services.recorder.rerun",
        "re-run the IK offline on a recording's inputs and compare with its commands",
    ),
    "export": (
        "astro_teleop.services.recorder.export",
        "export a recording as episodes of observation and action (npz) for learning",
    ),
    "webxr-assets": (
        "astro_teleop.services.tracker_gateway.webxr_vendor",
        "fetch and verify the WebXR page's pinned JavaScript (three.js, msgpack) into its cache",
    ),
    "certs": (
        "astro_teleop.services.tracker_gateway.certs",
        "make a local CA and a server certificate for the WebXR page (HTTPS)",
    ),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="astro-teleop",
        description="Distributed VR teleoperation of upper-body humanoids over Zenoh.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        mod = importlib.import_module(module)
        mod.add_arguments(p)
        p.set_defaults(_module=mod)
    return parser


def main(argv: list[str] | None = None) -> int:
    from astro_teleop.common.config import ConfigError
    from astro_teleop.common.startup import StartupError

    args = build_parser().parse_args(argv)
    try:
        return int(args._module.run(args) or 0)
    except ConfigError as exc:
        print(f"astro-teleop {args.command}: configuration error: {exc}", file=sys.stderr)
        return 2
    except StartupError as exc:
        print(f"astro-teleop {args.command}: cannot start: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
