"""Loopback Zenoh for tests: a free port, an in-process router and peer configs pointing at it."""

from __future__ import annotations

import contextlib
import socket
from collections.abc import Iterator

import zenoh

from astro_teleop.common.zenoh_session import ZenohConfig, open_session


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def loopback_router(port: int | None = None) -> Iterator[tuple[zenoh.Session, str]]:
    """An in-process Zenoh router on 127.0.0.1; yields (session, its endpoint)."""
    endpoint = f"tcp/127.0.0.1:{port or free_port()}"
    with open_session(ZenohConfig(mode="router", connect=[], listen=[endpoint])) as router:
        yield router, endpoint


def peer_config(endpoint: str) -> ZenohConfig:
    """A peer that reaches the router at ``endpoint`` (multicast scouting off) and listens on
    loopback only: by default a peer listens on every interface, and the peers it meets at the
    router would link to it over the machine's external address."""
    return ZenohConfig(mode="peer", connect=[endpoint], listen=["tcp/127.0.0.1:0"])
