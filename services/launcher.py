"""``astro-teleop up``: the whole stack in simulation on this machine, with the browser preview.

Hosts a Zenoh router in this process on a loopback port (no zenohd, no multicast), then starts
the four services as child processes connected to it, prints the preview URL, and on Ctrl-C
(SIGINT/SIGTERM) stops them all: SIGINT to each child, then SIGKILL for any still running after
``--stop-timeout-s``.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

log = logging.getLogger("astro_teleop.up")

TRACKER_SOURCES = ("scripted", "virtual", "webxr", "replay")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--port",
        type=int,
        default=7447,
        help="loopback TCP port of the embedded Zenoh router (default 7447)",
    )
    parser.add_argument(
        "--preview-host",
        default="127.0.0.1",
        help="address the preview's web server binds (default 127.0.0.1)",
    )
    parser.add_argument(
        "--preview-port", type=int, default=8080, help="port of the browser preview (default 8080)"
    )
    parser.add_argument(
        "--source",
        choices=TRACKER_SOURCES,
        default="scripted",
        help="what drives the robot: scripted demo motions (default), the "
        "preview's virtual trackers, a WebXR headset, or a recording",
    )
    parser.add_argument("--replay-file", help="recording for --source replay")
    parser.add_argument("--robot-id", default="astro", help="robot id (default astro)")
    parser.add_argument("--robot-config", help="robot config TOML (default: built-in Astro)")
    parser.add_argument(
        "--duration-s",
        type=float,
        default=0.0,
        help="stop by itself after this long (0: run until Ctrl-C) [s]",
    )
    parser.add_argument(
        "--stop-timeout-s",
        type=float,
        default=1.5,
        help="grace period before children are killed on stop [s]",
    )
    parser.add_argument(
        "--log-level",
        default="INFO",
        choices=["DEBUG", "INFO", "WARNING", "ERROR"],
        help="log level",
    )


def die_with_parent() -> None:
    """In a child before exec: get SIGTERM when the launcher dies, even by SIGKILL (Linux), so
    a killed ``up`` never leaves services running."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)


def child_commands(args: argparse.Namespace, endpoint: str) -> dict[str, list[str]]:
    """The command line of each service (same flags as running them by hand)."""
    base = [sys.executable, "-m", "astro_teleop.services.cli"]
    common = [
        "--mode",
        "peer",
        "--connect",
        endpoint,
        "--robot-id",
        args.robot_id,
        "--log-level",
        args.log_level,
    ]
    robot = ["--robot-config", args.robot_config] if args.robot_config else []
    cmds = {
        "bridge": [*base, "bridge", *common, *robot],
        "ik": [*base, "ik", *common, *robot],
        "preview": [
            *base,
            "preview",
            *common,
            *robot,
            "--host",
            args.preview_host,
            "--port",
            str(args.preview_port),
        ],
    }
    if args.source == "virtual":
        cmds["preview"].append("--virtual-trackers")
    else:
        gateway = [*base, "gateway", *common, "--source", args.source]
        if args.source == "scripted":
            # The demo operator calibrates itself; keep that away from a real operator's file.
            gateway += [
                "--calibration-file",
                str(
                    Path(tempfile.gettempdir())
                    / f"astro-teleop-demo-calibration-{os.getpid()}.json"
                ),
            ]
        if args.source == "replay":
            if not args.replay_file:
                raise SystemExit("--source replay needs --replay-file")
            gateway += ["--replay-file", args.replay_file]
        cmds["gateway"] = gateway
    return cmds


def run(args: argparse.Namespace) -> int:
    from astro_teleop.common.runtime import setup_logging, shutdown_event
    from astro_teleop.common.zenoh_session import ZenohConfig, open_session

    setup_logging(args.log_level)
    endpoint = f"tcp/127.0.0.1:{args.port}"
    router = ZenohConfig(mode="router", connect=[], listen=[endpoint])
    procs: dict[str, subprocess.Popen[bytes]] = {}
    with shutdown_event() as stop, open_session(router):
        try:
            for name, cmd in child_commands(args, endpoint).items():
                log.info("starting %s: %s", name, " ".join(cmd))
                procs[name] = subprocess.Popen(
                    cmd, start_new_session=True, preexec_fn=die_with_parent
                )
            print(
                f"astro-teleop up: preview at http://{args.preview_host}:{args.preview_port}"
                f"  (Zenoh router {endpoint}; Ctrl-C to stop)",
                flush=True,
            )
            deadline = time.monotonic() + args.duration_s if args.duration_s > 0 else None
            while not stop.is_set():
                if deadline is not None and time.monotonic() >= deadline:
                    break
                dead = {n: p.returncode for n, p in procs.items() if p.poll() is not None}
                if dead:
                    log.error("service exited: %s; stopping the stack", dead)
                    return 1
                stop.wait(0.2)
        finally:
            stop_children(procs, args.stop_timeout_s)
    return 0


def stop_children(procs: dict[str, subprocess.Popen[bytes]], timeout_s: float) -> None:
    """SIGINT every child, wait up to ``timeout_s``, then SIGKILL the rest."""
    for p in procs.values():
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    deadline = time.monotonic() + timeout_s
    for name, p in procs.items():
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop in %.1f s: killing it", name, timeout_s)
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
