"""``astro-teleop health <service>``: is a service (or the router) up and working, within a bound.

- A service (``gateway``, ``ik``, ``bridge``, ``preview``) is healthy when a valid ``Diagnostics``
  message from it arrives on its own key ``<prefix>/<robot>/<service>/diagnostics`` within
  ``--timeout-s`` (services publish them at 2 Hz, so the default 1 s sees at least one). A payload
  that does not decode, or that names another service, is unhealthy. The liveliness token
  ``alive/<service>`` alone is not enough (a process hung in Python keeps it) and only sharpens
  the reason given when no diagnostics arrive.
- ``router`` is healthy when a Zenoh *client* session opens to the ``--connect`` endpoint and
  finds a router there.

Exit status: 0 healthy (one line on stdout), 1 unhealthy (one line on stderr saying why), 2 bad
arguments or configuration. That is what container health checks expect (see the Dockerfile).

The check's session is a Zenoh client unless ``--mode`` says otherwise: it talks through the
router only and does not join the peer mesh. The whole check, opening the session included, is
bounded by ``--timeout-s`` (``connect/timeout_ms`` and the transport's open timeout are set to it).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import queue
import re
import sys
import time
from dataclasses import dataclass, field

import zenoh

from astro_teleop.common.keys import SERVICES
from astro_teleop.common.messages import Diagnostics, MessageError, decode
from astro_teleop.common.runtime import NetworkConfig, add_common_arguments, common_overrides
from astro_teleop.common.zenoh_session import ZenohConfig, build_zenoh_config

TARGETS: tuple[str, ...] = ("router", *SERVICES)


def _client_zenoh() -> ZenohConfig:
    return ZenohConfig(mode="client")


@dataclass
class HealthConfig:
    """What ``--config`` may hold: the ``[network]`` and ``[zenoh]`` tables (mode: client)."""

    network: NetworkConfig = field(default_factory=NetworkConfig)
    zenoh: ZenohConfig = field(default_factory=_client_zenoh)


class UnhealthyError(Exception):
    """Why the target is not healthy, in one line."""


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser)
    g = parser.add_argument_group("health")
    g.add_argument("service", choices=TARGETS, help="what to check: the router or a service")
    g.add_argument(
        "--timeout-s",
        type=_seconds,
        default=1.0,
        metavar="S",
        help="answer within this bound: unhealthy if nothing valid arrived by then [s] (1.0)",
    )


def _one_line(exc: BaseException) -> str:
    """Zenoh's error text without its source location, on one line."""
    text = " ".join(str(exc).split())
    return re.sub(r"\s+at \S+\.rs:\d+\.?$", "", text) or type(exc).__name__


def _bounded_config(cfg: ZenohConfig, timeout_s: float) -> zenoh.Config:
    conf = build_zenoh_config(cfg)
    ms = json.dumps(max(1, round(timeout_s * 1000)))
    conf.insert_json5("connect/timeout_ms", ms)
    conf.insert_json5("transport/unicast/open_timeout", ms)
    return conf


def _open(cfg: ZenohConfig, timeout_s: float) -> zenoh.Session:
    if not cfg.connect:
        raise UnhealthyError("no endpoint to connect to (give --connect)")
    try:
        return zenoh.open(_bounded_config(cfg, timeout_s))
    except zenoh.ZError as exc:
        raise UnhealthyError(
            f"no Zenoh session to {', '.join(cfg.connect)} ({_one_line(exc)})"
        ) from None


def check_router(cfg: ZenohConfig, timeout_s: float) -> str:
    """One line if a router answers a client session at ``cfg.connect``, else UnhealthyError."""
    t0 = time.monotonic()
    client = dataclasses.replace(cfg, mode="client", listen=[])
    with _open(client, timeout_s) as session:
        routers = [str(z) for z in session.info.routers_zid()]
    where = ", ".join(client.connect)
    if not routers:
        raise UnhealthyError(f"{where} answers, but not as a Zenoh router")
    return f"router: healthy, {routers[0]} at {where} ({time.monotonic() - t0:.2f} s)"


def check_service(service: str, config: HealthConfig, timeout_s: float) -> str:
    """One line if ``service``'s diagnostics arrive within ``timeout_s``, else UnhealthyError."""
    t0 = time.monotonic()
    keys = config.network.keys()
    key = keys.diagnostics(service)
    first: queue.Queue[Diagnostics | MessageError] = queue.Queue()
    alive: list[bool] = []

    def on_diagnostics(sample: zenoh.Sample) -> None:
        try:
            first.put(decode(sample.payload.to_bytes(), Diagnostics))
        except MessageError as exc:
            first.put(exc)

    def on_alive(sample: zenoh.Sample) -> None:
        alive.append(sample.kind == zenoh.SampleKind.PUT)

    with _open(config.zenoh, timeout_s) as session:
        subs = [
            session.declare_subscriber(key, on_diagnostics),
            session.liveliness().declare_subscriber(keys.alive(service), on_alive, history=True),
        ]
        try:
            got = first.get(timeout=max(0.0, t0 + timeout_s - time.monotonic()))
        except queue.Empty:
            got = None
        finally:
            for sub in subs:
                sub.undeclare()
    took_s = time.monotonic() - t0
    if got is None:
        if alive and alive[-1]:
            why = "its liveliness token is there: the process runs but does not publish"
        else:
            where = ", ".join(config.zenoh.connect)
            why = f"no liveliness token either: not running, or not reachable through {where}"
        raise UnhealthyError(f"no diagnostics on {key} within {timeout_s:g} s ({why})")
    if isinstance(got, MessageError):
        raise UnhealthyError(f"invalid diagnostics on {key}: {' '.join(str(got).split())}")
    if got.service != service:
        raise UnhealthyError(f"diagnostics on {key} are from service {got.service!r}")
    status = " ".join(got.status.split())[:80]
    return (
        f"{service}: healthy, diagnostics after {took_s:.2f} s "
        f"({got.rate_hz:.1f} Hz, {got.header.source}, status: {status or '-'})"
    )


def run(args: argparse.Namespace) -> int:
    from astro_teleop.common.config import load_toml

    config = load_toml(HealthConfig, args.config, common_overrides(args))
    if config.zenoh.mode == "router":
        print(f"{args.service}: --mode router: a check is a client or a peer", file=sys.stderr)
        return 2
    try:
        if args.service == "router":
            line = check_router(config.zenoh, args.timeout_s)
        else:
            line = check_service(args.service, config, args.timeout_s)
    except UnhealthyError as exc:
        print(f"{args.service}: unhealthy: {exc}", file=sys.stderr, flush=True)
        return 1
    except ValueError as exc:  # an invalid key segment (--robot-id, --key-prefix)
        print(f"{args.service}: bad arguments: {exc}", file=sys.stderr, flush=True)
        return 2
    print(line, flush=True)
    return 0
