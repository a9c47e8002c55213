"""``astro-teleop bridge`` as a process: help, clean SIGINT stop, clear failures."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from helpers_bridge import Probe
from netutil import free_port, loopback_router, peer_config

from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import JointState
from astro_teleop.common.zenoh_session import open_session
from astro_teleop.services.launcher import die_with_parent

CLI = [sys.executable, "-m", "astro_teleop.services.cli", "bridge"]


def spawn(args: list[str]) -> subprocess.Popen[str]:
    """A bridge process in its own process group (SIGINT reaches only it), output captured."""
    return subprocess.Popen(
        [*CLI, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        preexec_fn=die_with_parent,
    )


def test_help_lists_the_bridge_flags() -> None:
    out = subprocess.run([*CLI, "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    for flag in ("--driver", "--robot-config", "--rate-hz", "--watchdog-timeout-ms", "--connect"):
        assert flag in out.stdout


def test_bridge_process_publishes_and_stops_cleanly_on_sigint_within_2s() -> None:
    keys = Keys(robot="cli-test")
    with loopback_router() as (_router, endpoint), open_session(peer_config(endpoint)) as s:
        states = Probe(JointState)
        sub = s.declare_subscriber(keys.joint_state, states.on_sample)
        proc = spawn(["--connect", endpoint, "--robot-id", "cli-test", "--log-level", "INFO"])
        try:
            first = states.wait_for(lambda m: True, 30.0)
            assert first is not None, "no joint_state from the bridge process"
            assert first.mode == "holding"
            t0 = time.monotonic()
            os.killpg(proc.pid, signal.SIGINT)
            out, _ = proc.communicate(timeout=10.0)
            took_s = time.monotonic() - t0
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.communicate()
            sub.undeclare()
    assert proc.returncode == 0, out
    assert took_s < 2.0, f"took {took_s:.2f} s to stop"
    assert "bridge stopped" in out
    assert states.wait_for(lambda m: m.mode == "disconnected", 0.5) is not None


def test_hardware_driver_exits_with_its_clear_message() -> None:
    port = free_port()
    proc = spawn(["--driver", "astro_hardware", "--connect", f"tcp/127.0.0.1:{port}"])
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 3, out
    assert "Astro hardware driver cannot connect" in out
    assert "Apptronik" in out
    assert "Traceback" not in out


def test_bad_config_names_the_key_and_the_choices(tmp_path: Path) -> None:
    config = tmp_path / "bridge.toml"
    config.write_text('[driver]\ntype = "astro_v2"\n')
    proc = spawn(["--config", str(config), "--connect", f"tcp/127.0.0.1:{free_port()}"])
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2, out
    assert "driver.type" in out
    assert "'astro_hardware', 'sim_astro'" in out
    assert str(config) in out
