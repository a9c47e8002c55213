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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from astro_teleop.common.config import ConfigError, load_toml
from astro_teleop.common.runtime import ServiceBase
from astro_teleop.common.zenoh_session import DEFAULT_ROUTER_ENDPOINT, ZenohConfig

log = logging.getLogger("astro_teleop.up")

TRACKER_SOURCES = ("scripted", "virtual", "webxr", "replay")
TrackerSourceName = Literal["scripted", "virtual", "webxr", "replay"]


def _up_router() -> ZenohConfig:
    return ZenohConfig(mode="router", connect=[], listen=[DEFAULT_ROUTER_ENDPOINT])


@dataclass
class ServiceConfigs:
    """Config file handed to each service as ``--config`` ("" = that service's defaults)."""

    gateway: str = ""
    ik: str = ""
    bridge: str = ""
    preview: str = ""


@dataclass
class UpConfig(ServiceBase):
    """``astro-teleop up``.

    Attributes:
        zenoh: the embedded router (mode is always ``router``); the services connect to its
            first ``listen`` endpoint (an unspecified address ``0.0.0.0`` is reached on
            ``127.0.0.1``). Listen on ``tcp/0.0.0.0:7447`` to let a remote gateway join.
        source: what drives the robot: ``scripted`` demo motions, the preview's ``virtual``
            trackers, a ``webxr`` headset, or a ``replay`` of ``replay_file``.
        preview_host / preview_port: where the browser preview is served.
        robot_config: robot config TOML for every service ("" = the built-in Astro).
        configs: a config file per service.
        duration_s: stop by itself after this long (0: run until Ctrl-C) [s].
        stop_timeout_s: grace period before children are killed on stop [s].
    """

    zenoh: ZenohConfig = field(default_factory=_up_router)
    source: TrackerSourceName = "scripted"
    replay_file: str = ""
    preview_host: str = "127.0.0.1"
    preview_port: int = 8080
    robot_config: str = ""
    configs: ServiceConfigs = field(default_factory=ServiceConfigs)
    duration_s: float = 0.0
    stop_timeout_s: float = 1.5

    def __post_init__(self) -> None:
        if not self.zenoh.listen:
            raise ConfigError("zenoh.listen", "the embedded router needs a listen endpoint")
        if self.source == "replay" and not self.replay_file:
            raise ConfigError("replay_file", "required with source = 'replay'")

    @property
    def endpoint(self) -> str:
        """The endpoint the services connect to."""
        return self.zenoh.listen[0].replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/[::1]:")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from astro_teleop.common.runtime import add_common_arguments

    add_common_arguments(parser)
    parser.add_argument(
        "--port",
        type=int,
        help="loopback TCP port of the embedded Zenoh router (default 7447); or give --listen",
    )
    parser.add_argument("--preview-host", help="address the preview binds (default 127.0.0.1)")
    parser.add_argument("--preview-port", type=int, help="port of the browser preview (8080)")
    parser.add_argument(
        "--source",
        choices=TRACKER_SOURCES,
        help="what drives the robot: scripted demo motions (default), the "
        "preview's virtual trackers, a WebXR headset, or a recording",
    )
    parser.add_argument("--replay-file", help="recording for --source replay")
    parser.add_argument("--robot-config", help="robot config TOML (default: built-in Astro)")
    parser.add_argument(
        "--duration-s", type=float, help="stop by itself after this long (0: run until Ctrl-C) [s]"
    )
    parser.add_argument(
        "--stop-timeout-s",
        type=float,
        help="grace period before children are killed on stop [s] (1.5)",
    )


def load_config(args: argparse.Namespace) -> UpConfig:
    from astro_teleop.common.runtime import common_overrides

    over = common_overrides(args)
    zenoh = over.setdefault("zenoh", {})
    zenoh["mode"] = "router"
    if args.port:
        zenoh["listen"] = [f"tcp/127.0.0.1:{args.port}"]
    for key in (
        "preview_host",
        "preview_port",
        "source",
        "replay_file",
        "robot_config",
        "duration_s",
        "stop_timeout_s",
    ):
        value = getattr(args, key, None)
        if value is not None:
            over[key] = value
    return load_toml(UpConfig, args.config, over)


def die_with_parent() -> None:
    """In a child before exec: get SIGTERM when the launcher dies, even by SIGKILL (Linux), so
    a killed ``up`` never leaves services running."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)


def child_commands(cfg: UpConfig, log_level: str) -> dict[str, list[str]]:
    """The command line of each service (same flags as running them by hand)."""
    base = [sys.executable, "-m", "astro_teleop.services.cli"]
    common = [
        "--mode",
        "peer",
        "--connect",
        cfg.endpoint,
        "--robot-id",
        cfg.network.robot_id,
        "--key-prefix",
        cfg.network.prefix,
        "--log-level",
        log_level,
    ]
    robot = ["--robot-config", cfg.robot_config] if cfg.robot_config else []

    def service(name: str) -> list[str]:
        own = getattr(cfg.configs, name)
        return [*base, name, *(["--config", own] if own else []), *common]

    cmds = {
        "bridge": [*service("bridge"), *robot],
        "ik": [*service("ik"), *robot],
        "preview": [
            *service("preview"),
            *robot,
            "--host",
            cfg.preview_host,
            "--port",
            str(cfg.preview_port),
        ],
    }
    if cfg.source == "virtual":
        cmds["preview"].append("--virtual-trackers")
    else:
        gateway = [*service("gateway"), "--source", cfg.source]
        if cfg.source == "scripted":
            # The demo operator calibrates itself; keep that away from a real operator's file.
            gateway += [
                "--calibration-file",
                str(
                    Path(tempfile.gettempdir())
                    / f"astro-teleop-demo-calibration-{os.getpid()}.json"
                ),
            ]
        if cfg.source == "replay":
            gateway += ["--replay-file", cfg.replay_file]
        cmds["gateway"] = gateway
    return cmds


def run(args: argparse.Namespace) -> int:
    from astro_teleop.common.runtime import setup_logging, shutdown_event
    from astro_teleop.common.zenoh_session import open_session

    setup_logging(args.log_level)
    cfg = load_config(args)
    procs: dict[str, subprocess.Popen[bytes]] = {}
    with shutdown_event() as stop, open_session(cfg.zenoh):
        try:
            for name, cmd in child_commands(cfg, args.log_level).items():
                log.info("starting %s: %s", name, " ".join(cmd))
                procs[name] = subprocess.Popen(
                    cmd, start_new_session=True, preexec_fn=die_with_parent
                )
            print(
                f"astro-teleop up: preview at http://{cfg.preview_host}:{cfg.preview_port}"
                f"  (Zenoh router {', '.join(cfg.zenoh.listen)}; Ctrl-C to stop)",
                flush=True,
            )
            deadline = time.monotonic() + cfg.duration_s if cfg.duration_s > 0 else None
            while not stop.is_set():
                if deadline is not None and time.monotonic() >= deadline:
                    break
                dead = {n: p.returncode for n, p in procs.items() if p.poll() is not None}
                if dead:
                    log.error("service exited: %s; stopping the stack", dead)
                    return 1
                stop.wait(0.2)
        finally:
            stop_children(procs, cfg.stop_timeout_s)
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
