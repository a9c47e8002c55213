"""A busy port is said in one line with a non-zero exit; nothing joins another stack silently.

``up`` is run exactly as the README writes it (no flags, so its default ports): the test holds
one default port with a plain listening socket and expects ``up`` to refuse before starting
anything.
"""

from __future__ import annotations

import socket
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from netutil import free_port
from stackutil import CLI

ROUTER_PORT, PREVIEW_PORT = 7447, 8080  # the README's defaults


@contextmanager
def held(port: int) -> Iterator[None]:
    """Someone else listens on 127.0.0.1:``port`` while inside."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            pytest.fail(f"port {port} is already taken on this machine; the test needs it free")
        s.listen()
        yield


def _run(args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize(("port", "what"), [(ROUTER_PORT, "7447"), (PREVIEW_PORT, "8080")])
def test_up_with_a_default_port_busy_says_so_in_one_line(port: int, what: str) -> None:
    with held(port):
        out = _run(["up"])
    assert out.returncode == 1, out
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert what in lines[0] and "already in use" in lines[0], lines[0]
    assert out.stdout == "", "nothing may start (no service line) when a port is busy"


def test_router_on_a_busy_port_fails_and_connects_nowhere() -> None:
    port = free_port()
    with held(port):
        out = _run(["router", "--listen", f"tcp/127.0.0.1:{port}"])
    assert out.returncode == 1
    assert f"tcp/127.0.0.1:{port} is already in use" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_preview_never_moves_to_another_port() -> None:
    port, router = free_port(), free_port()
    with held(port):
        out = _run(["preview", "--port", str(port), "--connect", f"tcp/127.0.0.1:{router}"])
    assert out.returncode == 1, out
    assert f"preview port 127.0.0.1:{port} is already in use" in out.stderr
