"""``astro-teleop up --secure``: the whole stack over mutual TLS with access control, one command.

Run as a user runs it (its own ports aside), watched from a client with the ``recorder``
certificate the command made: every service comes up as a client of the router, the robot
moves, the trackers come from the one role allowed to put them, and plain TCP is refused.
"""

from __future__ import annotations

import queue
import stat
import subprocess
import threading
from pathlib import Path

import pytest
import zenoh
from netutil import free_port
from stackutil import CLI, all_services_alive, interrupt_and_wait, observe, robot_moves, spawn

from astro_teleop.common import pki
from astro_teleop.common.tls import ZenohTls
from astro_teleop.common.zenoh_session import ZenohConfig


def _lines(proc: subprocess.Popen[str]) -> queue.SimpleQueue[str]:
    out: queue.SimpleQueue[str] = queue.SimpleQueue()

    def pump() -> None:
        for line in proc.stdout:  # type: ignore[union-attr]
            out.put(line)
        out.put("")

    threading.Thread(target=pump, daemon=True).start()
    return out


def _wait_for(lines: queue.SimpleQueue[str], text: str, timeout_s: float = 60.0) -> str:
    seen = []
    while True:
        line = lines.get(timeout=timeout_s)
        seen.append(line)
        if text in line or line == "":
            assert text in line, "".join(seen)
            return line


@pytest.mark.parametrize(
    ("source", "tracker_role"), [("scripted", "gateway/"), ("virtual", "preview/")]
)
def test_up_secure_runs_the_stack_over_mutual_tls(
    tmp_path: Path, source: str, tracker_role: str
) -> None:
    certs = tmp_path / "certs"
    port = free_port()
    cmd = [*CLI, "up", "--secure", "--certs-dir", str(certs), "--port", str(port)]
    proc = spawn([*cmd, "--preview-port", str(free_port()), "--source", source])
    try:
        lines = _lines(proc)
        _wait_for(lines, " up")  # the router is open before any service starts
        endpoint = f"tls/127.0.0.1:{port}"
        watcher = pki.role_files(certs, "recorder")
        tls = ZenohTls(str(watcher.ca), str(watcher.cert), str(watcher.key))
        config = ZenohConfig(mode="client", connect=[endpoint], tls=tls)
        with observe(endpoint, config=config) as obs:
            services = {"bridge", "ik", "preview"} | (
                {"gateway"} if source == "scripted" else set()
            )

            def up() -> bool:
                with obs.lock:
                    return services <= obs.alive and "ik" in obs.diagnostics

            assert obs.wait(up, 60.0), f"alive: {obs.alive}"
            if source == "scripted":  # the demo operator drives the arm through trackers
                assert obs.wait(lambda: all_services_alive(obs) and robot_moves(obs), 60.0)
            assert obs.wait(
                lambda: obs.diagnostics["ik"].leases.get("trackers", "").startswith(tracker_role),
                30.0,
            ), obs.diagnostics["ik"].leases
        line = _wait_for(lines, "preview at")
        assert "mutual TLS + access control" in line
        plain = zenoh.Config()
        plain.insert_json5("mode", '"client"')
        plain.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
        with pytest.raises(zenoh.ZError):
            zenoh.open(plain).close()
    finally:
        _, out = interrupt_and_wait(proc, 10.0)
    for path in [p for p in certs.rglob("*") if p.is_file()]:
        mode = stat.S_IMODE(path.stat().st_mode)
        assert mode == 0o600, f"{path} has mode {oct(mode)}"
    assert "Traceback" not in out, out[-3000:]
