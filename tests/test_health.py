"""``astro-teleop health``: real Zenoh on loopback, the real command as a process.

Healthy means one line on stdout and exit 0; unhealthy one line on stderr and exit 1, within the
``--timeout-s`` bound (plus the interpreter's start-up, measured loosely).
"""

from __future__ import annotations

import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from netutil import free_port, loopback_router
from stackutil import CLI, interrupt_and_wait, spawn

from astro_teleop.common.keys import SERVICES, Keys
from astro_teleop.common.messages import Diagnostics, Header, encode
from astro_teleop.common.zenoh_session import ZenohConfig, open_session

SLACK_S = 5.0  # interpreter start-up and teardown on a loaded 2-core machine
# Peers listen on loopback only: by default a peer listens on every interface, and peers that
# meet at the router then link directly over whatever address they advertise.
LOOPBACK_PEER = ["--listen", "tcp/127.0.0.1:0"]


def health(*args: str, timeout_s: float = 1.0) -> tuple[int, str, str, float]:
    """Run ``astro-teleop health``; return (exit status, stdout, stderr, seconds it took)."""
    t0 = time.monotonic()
    out = subprocess.run(
        [*CLI, "health", *args, "--timeout-s", str(timeout_s)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    return out.returncode, out.stdout, out.stderr, time.monotonic() - t0


def one_line(text: str) -> str:
    lines = text.splitlines()
    assert len(lines) == 1, text
    return lines[0]


@contextmanager
def publishing(endpoint: str, key: str, payload: bytes, period_s: float = 0.05) -> Iterator[None]:
    """Put ``payload`` on ``key`` every ``period_s`` from a peer session, until the block ends."""
    stop = threading.Event()
    peer = ZenohConfig(mode="peer", connect=[endpoint], listen=["tcp/127.0.0.1:0"])
    with open_session(peer) as session:
        pub = session.declare_publisher(key)

        def loop() -> None:
            while not stop.wait(period_s):
                pub.put(payload)

        thread = threading.Thread(target=loop, daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join()
            pub.undeclare()


def test_targets_are_the_router_and_every_service() -> None:
    out = subprocess.run([*CLI, "health", "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    assert "{" + ",".join(("router", *SERVICES)) + "}" in out.stdout
    bad_args = (
        ["nosuch"],
        ["bridge", "--timeout-s", "0"],
        ["bridge", "--timeout-s", "nan"],
        ["bridge", "--mode", "router"],
    )
    for bad in bad_args:
        out = subprocess.run([*CLI, "health", *bad], capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, bad


def test_a_running_service_is_healthy() -> None:
    with loopback_router() as (_, endpoint):
        bridge = spawn([*CLI, "bridge", "--connect", endpoint, *LOOPBACK_PEER])
        try:
            deadline = time.monotonic() + 60.0  # the bridge starts up meanwhile
            rc, out, err, _ = health("bridge", "--connect", endpoint)
            while rc != 0 and time.monotonic() < deadline:
                rc, out, err, _ = health("bridge", "--connect", endpoint)
            assert rc == 0, err
            line = one_line(out)
            assert line.startswith("bridge: healthy, diagnostics after"), line
            assert "bridge/0" in line and err == ""
            # Another robot id is another set of keys: nothing answers there.
            rc, _, err, _ = health("bridge", "--connect", endpoint, "--robot-id", "other")
            assert rc == 1 and "astro_teleop/other/bridge/diagnostics" in err
        finally:
            took_s, log = interrupt_and_wait(bridge, 10.0)
        assert took_s < 5.0, log[-2000:]


@pytest.mark.parametrize("timeout_s", [0.5, 1.5])
def test_an_absent_service_is_unhealthy_within_the_timeout(timeout_s: float) -> None:
    with loopback_router() as (_, endpoint):
        rc, out, err, took_s = health("ik", "--connect", endpoint, timeout_s=timeout_s)
    assert rc == 1 and out == ""
    line = one_line(err)
    assert line.startswith("ik: unhealthy: no diagnostics on astro_teleop/astro/ik/diagnostics")
    assert "no liveliness token" in line
    assert timeout_s <= took_s < timeout_s + SLACK_S, took_s


def test_a_live_token_without_diagnostics_is_unhealthy_and_said_so() -> None:
    with loopback_router() as (router, endpoint):
        token = router.liveliness().declare_token(Keys().alive("gateway"))
        try:
            rc, _, err, _ = health("gateway", "--connect", endpoint)
        finally:
            token.undeclare()
    assert rc == 1
    assert "liveliness token is there: the process runs but does not publish" in one_line(err)


def test_undecodable_or_misattributed_diagnostics_are_unhealthy() -> None:
    key = Keys().diagnostics("preview")
    with loopback_router() as (_, endpoint):
        with publishing(endpoint, key, b"\xc1 not msgpack"):
            rc, _, err, _ = health("preview", "--connect", endpoint)
        assert rc == 1 and "invalid diagnostics on " + key in one_line(err)

        other = encode(Diagnostics(header=Header(source="ik/0", run_id=7), service="ik"))
        with publishing(endpoint, key, other):
            rc, _, err, _ = health("preview", "--connect", endpoint)
        assert rc == 1 and "from service 'ik'" in one_line(err)

        good = encode(Diagnostics(header=Header(source="preview/0", run_id=7), service="preview"))
        with publishing(endpoint, key, good):
            rc, out, err, _ = health(
                "preview", "--connect", endpoint, "--mode", "peer", *LOOPBACK_PEER
            )
        assert rc == 0 and one_line(out).startswith("preview: healthy"), err


def test_router_healthy_when_a_router_answers() -> None:
    with loopback_router() as (router, endpoint):
        rc, out, err, _ = health("router", "--connect", endpoint)
    assert rc == 0, err
    assert one_line(out).startswith(f"router: healthy, {router.zid()} at {endpoint}")


def test_router_unhealthy_when_nothing_listens_or_only_a_peer_does() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rc, out, err, took_s = health("router", "--connect", endpoint)
    assert rc == 1 and out == ""
    assert one_line(err).startswith(f"router: unhealthy: no Zenoh session to {endpoint}")
    assert took_s < 1.0 + SLACK_S

    peer = ZenohConfig(mode="peer", connect=[], listen=[endpoint])
    with open_session(peer):
        rc, _, err, _ = health("router", "--connect", endpoint)
    assert rc == 1 and "answers, but not as a Zenoh router" in one_line(err)


def test_a_router_that_accepts_but_never_answers_is_unhealthy_within_the_timeout() -> None:
    with socket.socket() as silent:  # accepts TCP connections, never speaks Zenoh
        silent.bind(("127.0.0.1", 0))
        silent.listen(8)
        endpoint = f"tcp/127.0.0.1:{silent.getsockname()[1]}"
        for target in ("router", "bridge"):
            rc, _, err, took_s = health(target, "--connect", endpoint)
            assert rc == 1 and one_line(err).startswith(f"{target}: unhealthy: no Zenoh session")
            assert 1.0 <= took_s < 1.0 + SLACK_S, (target, took_s)
