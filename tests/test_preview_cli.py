"""``astro-teleop preview`` as a subprocess: help, bad config, serving the page, clean SIGINT."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest
from netutil import free_port

from astro_teleop.common.zenoh_session import ZenohConfig, open_session
from astro_teleop.services.launcher import die_with_parent

CLI = [sys.executable, "-m", "astro_teleop.services.cli"]


def test_preview_help() -> None:
    script = Path(sys.executable).parent / "astro-teleop"  # the installed console script
    cmd = [str(script)] if script.exists() else CLI
    out = subprocess.run([*cmd, "preview", "--help"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    for flag in ("--port", "--host", "--virtual-trackers", "--connect", "--config"):
        assert flag in out.stdout


def test_bad_config_exits_2_naming_the_key(tmp_path: Path) -> None:
    cfg = tmp_path / "preview.toml"
    cfg.write_text("ghost_opacity = 2.0\n")
    out = subprocess.run(
        [*CLI, "preview", "--config", str(cfg)], capture_output=True, text=True, timeout=30
    )
    assert out.returncode == 2
    assert "ghost_opacity" in out.stderr and "0..1" in out.stderr


def test_serves_the_page_and_stops_on_sigint_within_2s() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    with open_session(ZenohConfig(mode="router", connect=[], listen=[endpoint])):
        proc = subprocess.Popen(
            [*CLI, "preview", "--port", str(port), "--connect", endpoint, "--log-level", "WARNING"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            preexec_fn=die_with_parent,
        )
        try:
            line = proc.stdout.readline() if proc.stdout else ""
            assert f"http://127.0.0.1:{port}" in line, line
            deadline = time.monotonic() + 30.0
            body = b""
            while time.monotonic() < deadline:
                try:
                    with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as r:
                        body = r.read()
                    break
                except OSError:
                    threading.Event().wait(0.1)
            assert b"<html" in body[:200].lower()
            t0 = time.monotonic()
            proc.send_signal(signal.SIGINT)
            rc = proc.wait(timeout=10)
            elapsed = time.monotonic() - t0
            assert rc == 0, proc.stderr.read() if proc.stderr else ""
            assert elapsed < 2.0, f"took {elapsed:.2f} s to exit"
            print(f"exit after SIGINT: {elapsed * 1000:.0f} ms")
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
                pytest.fail("preview did not exit on SIGINT")
