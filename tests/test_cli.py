"""Every subcommand has --help with the shared Zenoh flags; config errors exit 2 with the key."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from stackutil import CLI

from astro_teleop.services.cli import COMMANDS

SERVICE_COMMANDS = ("gateway", "ik", "bridge", "preview", "router", "up")


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_subcommand_has_help(command: str) -> None:
    out = subprocess.run([*CLI, command, "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "usage: astro-teleop " + command in out.stdout
    if command in SERVICE_COMMANDS:
        for flag in ("--mode", "--connect", "--listen", "--zenoh-config", "--config"):
            assert flag in out.stdout, f"{command} lacks {flag}"


@pytest.mark.parametrize("command", ["ik", "router", "up"])
def test_bad_config_names_the_key_and_choices(command: str, tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[zenoh]\nmode = "mesh"\n' if command == "ik" else "[zenoh]\nlisten = 3\n")
    out = subprocess.run(
        [*CLI, command, "--config", str(bad)], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 2
    assert "zenoh." in out.stderr and str(bad) in out.stderr
    if command == "ik":
        assert "'peer', 'client', 'router'" in out.stderr


def test_ik_config_unknown_key_lists_valid_keys(tmp_path: Path) -> None:
    bad = tmp_path / "ik.toml"
    bad.write_text("rate_hzz = 500\n")
    out = subprocess.run(
        [*CLI, "ik", "--config", str(bad)], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 2
    assert "rate_hzz: unknown key; valid keys:" in out.stderr and "rate_hz" in out.stderr
