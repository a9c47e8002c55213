"""``astro-teleop up``: the whole stack in simulation on this machine, with the browser preview.

Hosts a Zenoh router in this process on a loopback port (no zenohd, no multicast), then starts
the four services as child processes connected to it, prints the preview URL, and on Ctrl-C
(SIGINT/SIGTERM) stops them all: SIGINT to each child, then SIGKILL for any still running after
``--stop-timeout-s``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import zenoh

from astro_teleop.common.config import ConfigError, load_toml
from astro_teleop.common.pki import ROLES, role_files
from astro_teleop.common.runtime import ServiceBase
from astro_teleop.common.tls import ZenohTls
from astro_teleop.common.zenoh_session import DEFAULT_ROUTER_ENDPOINT, ZenohConfig
from astro_teleop.services.router import RouterConfig, RouterSecurity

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
class UpSecurity:
    """The ``[security]`` table: the stack over mutual TLS with access control.

    Attributes:
        enabled: make or reuse the certificates in ``certs_dir`` (router and one per role),
            run the embedded router on ``tls/`` only with access control made from the key
            table, and connect every service to it as a client over ``tls/`` (``--secure``).
        certs_dir: the certificates folder (``astro-teleop certs``; the CA is reused).
        days: lifetime of certificates issued here [days].
    """

    enabled: bool = False
    certs_dir: str = ".astro-teleop/certs"
    days: int = 365

    def __post_init__(self) -> None:
        if self.days < 1:
            raise ConfigError("days", f"must be >= 1, got {self.days}")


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
        robot_config: robot config TOML (or built-in robot name) for all four services, passed
            as their ``--robot-config`` ("" = each service's own ``robot_config``).
        configs: a config file per service.
        duration_s: stop by itself after this long (0: run until Ctrl-C) [s].
        stop_timeout_s: grace period before children are killed on stop [s].
        startup_timeout_s: warn when a service is not up after this long [s].
        security: mutual TLS and access control (``[security]``, ``--secure``).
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
    startup_timeout_s: float = 60.0
    security: UpSecurity = field(default_factory=UpSecurity)

    def __post_init__(self) -> None:
        if not self.zenoh.listen:
            raise ConfigError("zenoh.listen", "the embedded router needs a listen endpoint")
        if self.source == "replay" and not self.replay_file:
            raise ConfigError("replay_file", "required with source = 'replay'")
        if self.security.enabled and not self.zenoh.tls.enabled:
            # The router serves its certificate on tls/ endpoints only: plain tcp/ is refused.
            files = role_files(Path(self.security.certs_dir), "router")
            tls = ZenohTls(str(files.ca), str(files.cert), str(files.key))
            listen = ["tls/" + e.split("/", 1)[-1] for e in self.zenoh.listen]
            self.zenoh = dataclasses.replace(self.zenoh, listen=listen, tls=tls)

    def router(self) -> RouterConfig:
        """The embedded router's config (virtual trackers: the preview may put trackers)."""
        security = RouterSecurity(
            certs_dir=self.security.certs_dir if self.security.enabled else "",
            virtual_trackers=self.source == "virtual",
        )
        return RouterConfig(network=self.network, zenoh=self.zenoh, security=security)

    @property
    def endpoint(self) -> str:
        """The endpoint the services connect to."""
        return self.zenoh.listen[0].replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/[::1]:")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from astro_teleop.common.runtime import add_common_arguments

    add_common_arguments(parser)
    # Quiet by default: a line per service and the URL; the services log warnings and errors.
    parser.set_defaults(log_level="WARNING")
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
        "--secure",
        action="store_true",
        default=None,
        help="mutual TLS + access control: make or reuse the certificates in --certs-dir, "
        "the router on tls/ only, every service a client over tls/",
    )
    parser.add_argument(
        "--certs-dir", help="certificates folder for --secure (default .astro-teleop/certs)"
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
    security: dict[str, object] = {}
    if args.secure:
        security["enabled"] = True
    if args.certs_dir:
        security["certs_dir"] = args.certs_dir
    if security:
        over["security"] = security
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
    if cfg.security.enabled:
        # Clients of the router only, each with its role's certificate: every message passes
        # the router's access control, and no service listens anywhere.
        links = ["--certs", cfg.security.certs_dir, "--connect", cfg.endpoint]
    else:
        # Local services talk on loopback only (a peer listens on every interface by default,
        # and peers that meet at the router link to each other directly).
        links = ["--mode", "peer", "--connect", cfg.endpoint, "--listen", "tcp/127.0.0.1:0"]
    common = [
        *links,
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
        gateway = [*service("gateway"), *robot, "--source", cfg.source]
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
    from astro_teleop.common.keys import SERVICES
    from astro_teleop.common.pki import ensure_zenoh_certs
    from astro_teleop.common.runtime import setup_logging, shutdown_event
    from astro_teleop.common.startup import require_free_tcp_port
    from astro_teleop.services.router import open_router

    setup_logging(args.log_level)
    cfg = load_config(args)
    # Fail in one line, before anything starts, rather than join someone else's network or
    # serve the preview on another port: the router's bind below fails the same way.
    require_free_tcp_port(cfg.preview_host, cfg.preview_port, "preview")
    cmds = child_commands(cfg, args.log_level)
    procs: dict[str, subprocess.Popen[bytes]] = {}
    came_up: queue.SimpleQueue[str] = queue.SimpleQueue()
    if cfg.security.enabled:
        # Every role, the recorder's too: a `record --certs` may join this stack.
        ensure_zenoh_certs(Path(cfg.security.certs_dir), ROLES, days=cfg.security.days)
    with shutdown_event() as stop, open_router(cfg.router()) as router:
        keys = cfg.network.keys()

        def on_alive(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                came_up.put(str(sample.key_expr).rsplit("/", 1)[-1])

        watch = router.liveliness().declare_subscriber(keys.all_alive, on_alive, history=True)
        try:
            for name, cmd in cmds.items():
                log.info("starting %s: %s", name, " ".join(cmd))
                # Services speak through their diagnostics and the log (stderr, warnings and
                # errors by default); their own banners on stdout would bury the URL.
                procs[name] = subprocess.Popen(
                    cmd,
                    stdout=subprocess.DEVNULL,
                    start_new_session=True,
                    preexec_fn=die_with_parent,
                )
            return _supervise(cfg, procs, came_up, stop, [s for s in SERVICES if s in cmds])
        finally:
            watch.undeclare()
            stop_children(procs, cfg.stop_timeout_s)


def _supervise(
    cfg: UpConfig,
    procs: dict[str, subprocess.Popen[bytes]],
    came_up: queue.SimpleQueue[str],
    stop: threading.Event,
    services: list[str],
) -> int:
    """Print a line per service as it comes up, then the preview URL; run until stopped.

    Returns 1 when a service exits on its own (the rest are stopped), 0 otherwise.
    """
    waiting = list(services)
    t0 = time.monotonic()
    deadline = t0 + cfg.duration_s if cfg.duration_s > 0 else None
    late_warned = False
    while not stop.is_set():
        now = time.monotonic()
        if deadline is not None and now >= deadline:
            break
        dead = {n: p.returncode for n, p in procs.items() if p.poll() is not None}
        if dead:
            log.error("service exited: %s; stopping the stack", dead)
            return 1
        try:
            name = came_up.get(timeout=0.2)
        except queue.Empty:
            if waiting and not late_warned and now - t0 > cfg.startup_timeout_s:
                log.warning("still waiting for %s after %.0f s", ", ".join(waiting), now - t0)
                late_warned = True
            continue
        if name in waiting:
            waiting.remove(name)
            print(f"astro-teleop up: {name} up", flush=True)
            if not waiting:
                print(
                    f"astro-teleop up: preview at http://{cfg.preview_host}:{cfg.preview_port}"
                    f"  (Zenoh router {', '.join(cfg.zenoh.listen)}"
                    f"{', mutual TLS + access control' if cfg.security.enabled else ''}"
                    "; Ctrl-C stops the stack)",
                    flush=True,
                )
    return 0


def stop_children(
    procs: dict[str, subprocess.Popen[bytes]],
    timeout_s: float,
    first: tuple[str, ...] = ("bridge",),
) -> None:
    """SIGINT every child, the ``first`` ones first (the robot brakes to rest and says it
    disconnected while its command stream still runs), then the rest; SIGKILL whatever still
    runs ``timeout_s`` after the start."""
    deadline = time.monotonic() + timeout_s
    order = [n for n in first if n in procs] + [n for n in procs if n not in first]
    for name in order:
        p = procs[name]
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
        if name in first:
            with contextlib.suppress(subprocess.TimeoutExpired):  # killed below with the rest
                p.wait(max(0.0, deadline - time.monotonic()) / 2)
    for name, p in procs.items():
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop in %.1f s: killing it", name, timeout_s)
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
