"""docker-compose.yml and its host-network override cannot rot: parse them, check their shape,
and run every service's command and health check as local processes.

The local run uses the host override (docker-compose.host.yml), where every endpoint is on
loopback, with its ``${ASTRO_TELEOP_*_PORT}`` variables set to free ports, and the commands go
through the image's entry point, ``astro-teleop``. The override is checked to be the base file
with its endpoints moved to loopback, so the base file's wiring is what runs here too.
``./teleop compose-test`` (ci/compose_test.sh) runs both files in a real Docker engine.
"""

from __future__ import annotations

import re
import shlex
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from netutil import free_port
from stackutil import (
    CLI,
    all_services_alive,
    interrupt_and_wait,
    observe,
    read_until,
    robot_moves,
    spawn,
)

from astro_teleop.common.keys import SERVICES
from astro_teleop.services.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
ROUTER_PORT = "${ASTRO_TELEOP_ROUTER_PORT:-7447}"
PREVIEW_PORT = "${ASTRO_TELEOP_PREVIEW_PORT:-8080}"


@dataclass(frozen=True)
class Reset:
    """Compose's ``!reset`` tag: the merged value is replaced by ``value``."""

    value: Any


class ComposeLoader(yaml.SafeLoader):
    """PyYAML's safe loader plus Compose's ``!reset`` tag."""


def _reset(loader: yaml.SafeLoader, node: yaml.Node) -> Reset:
    if isinstance(node, yaml.SequenceNode):
        return Reset(loader.construct_sequence(node))
    if isinstance(node, yaml.MappingNode):
        return Reset(loader.construct_mapping(node))
    return Reset(loader.construct_scalar(node))  # type: ignore[arg-type]


ComposeLoader.add_constructor("!reset", _reset)


def _load(name: str) -> dict[str, Any]:
    return yaml.load((ROOT / name).read_text(), Loader=ComposeLoader)


def _base() -> dict[str, Any]:
    return _load("docker-compose.yml")["services"]


def _host() -> dict[str, Any]:
    return _load("docker-compose.host.yml")["services"]


def _health(service: dict[str, Any]) -> list[str]:
    return shlex.split(service["environment"]["ASTRO_TELEOP_HEALTH"])


def _interpolate(text: str, env: dict[str, str]) -> str:
    """Compose's ``${VAR}`` and ``${VAR:-default}``."""

    def sub(m: re.Match[str]) -> str:
        return env.get(m.group(1)) or (m.group(2) or "")

    return re.sub(r"\$\{(\w+)(?::-([^}]*))?\}", sub, text)


def test_one_image_built_once_and_the_services_wait_for_a_healthy_router() -> None:
    services = _base()
    assert set(services) == {"router", *SERVICES}
    assert [n for n, s in services.items() if "build" in s] == ["router"]
    assert {s["image"] for s in services.values()} == {"astro-teleop:latest"}
    assert services["router"]["depends_on"] == {}
    for name in SERVICES:
        assert services[name]["depends_on"] == {"router": {"condition": "service_healthy"}}
        assert services[name]["restart"] == "unless-stopped"


def test_compose_wires_every_service_by_explicit_tcp_endpoints() -> None:
    services = _base()
    assert services["router"]["command"][:3] == ["router", "--listen", "tcp/0.0.0.0:7447"]
    for name in SERVICES:
        cmd = services[name]["command"]
        assert cmd[0] == name
        assert cmd[cmd.index("--connect") + 1] == "tcp/router:7447", name
        assert "--multicast-scouting" not in cmd


def test_the_image_runs_unprivileged_and_checks_the_health_its_container_names() -> None:
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert 'ENTRYPOINT ["astro-teleop"]' in dockerfile
    assert "libgomp1" in dockerfile
    user = re.findall(r"^USER (\S+)", dockerfile, re.M)
    assert user and user[-1] not in ("root", "0"), user
    health = r"^HEALTHCHECK .*\\\n\s+CMD astro-teleop health \$ASTRO_TELEOP_HEALTH$"
    assert re.search(health, dockerfile, re.M), "the container's environment names the service"
    lines = (ROOT / ".dockerignore").read_text().splitlines()
    ignored = [line for line in lines if line and not line.startswith("#")]
    assert ignored[0] == "*", "the build context is an allowlist"
    assert {"!pyproject.toml", "!README.md", "!common", "!services"} <= set(ignored)


def test_every_service_health_check_asks_about_itself_where_it_runs() -> None:
    parser = build_parser()
    for name, service in _base().items():
        health = parser.parse_args(["health", *_health(service)])
        run = parser.parse_args(service["command"])
        assert health.service == name
        assert health.robot_id == run.robot_id
        if name == "router":
            assert health.connect == [e.replace("0.0.0.0", "127.0.0.1") for e in run.listen]
        else:
            assert health.connect == run.connect, name
            assert health.timeout_s >= 2.0, "diagnostics come at 2 Hz: leave them time"


def _to_loopback(args: list[str]) -> list[str]:
    """What the host override should make of a base command: every endpoint on loopback."""
    loopback = f"tcp/127.0.0.1:{ROUTER_PORT}"
    out = [re.sub(r"^tcp/(router|0\.0\.0\.0|127\.0\.0\.1):7447$", loopback, a) for a in args]
    if "--host" in out:
        out[out.index("--host") + 1] = "127.0.0.1"
    if "--port" in out:
        out[out.index("--port") + 1] = PREVIEW_PORT
    return out


def test_host_override_puts_every_endpoint_on_loopback() -> None:
    base, host = _base(), _host()
    assert set(host) == set(base)
    assert host["router"]["build"] == {"context": ".", "network": "host"}
    for name, over in host.items():
        assert over["network_mode"] == "host", name
        if "ports" in base[name]:
            assert over["ports"] == Reset([]), name
        peer = ["--listen", "tcp/127.0.0.1:0"] if name != "router" else []
        assert over["command"] == _to_loopback(base[name]["command"]) + peer, name
        assert _health(over) == _to_loopback(_health(base[name])), name
        for arg in [*over["command"], *_health(over)]:
            if arg.startswith("tcp/"):
                assert arg.startswith("tcp/127.0.0.1:"), (name, arg)


def test_compose_test_script_parses() -> None:
    subprocess.run(["bash", "-n", str(ROOT / "ci" / "compose_test.sh")], check=True)
    assert "compose-test)" in (ROOT / "teleop").read_text()


def test_compose_commands_bring_up_a_working_stack_with_healthy_services() -> None:
    host = _host()
    port, web = free_port(), free_port()
    env = {"ASTRO_TELEOP_ROUTER_PORT": str(port), "ASTRO_TELEOP_PREVIEW_PORT": str(web)}

    def local(args: list[str]) -> list[str]:
        return [*CLI, *(_interpolate(a, env) for a in args)]

    procs = {"router": spawn(local(host["router"]["command"]))}
    try:
        for name in SERVICES:
            procs[name] = spawn(local(host[name]["command"]))
        with observe(f"tcp/127.0.0.1:{port}") as obs:
            assert obs.wait(lambda: all_services_alive(obs), 60.0), obs.alive
            assert obs.wait(lambda: robot_moves(obs), 30.0)
        checks = {
            name: subprocess.Popen(
                local(["health", *_health(host[name])]),
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for name in host
        }
        for name, check in checks.items():
            out, err = check.communicate(timeout=60)
            assert check.returncode == 0, f"{name}: {err}"
            assert out.startswith(f"{name}: healthy"), out
    finally:
        # Services first, then the router they talk through.
        results = {name: interrupt_and_wait(p, 10.0) for name, p in reversed(procs.items())}
    for name, (took_s, out) in results.items():
        assert took_s < 2.0, f"{name} took {took_s:.2f} s to stop\n{out[-2000:]}"
        assert procs[name].returncode == 0, f"{name}\n{out[-2000:]}"


def _secure() -> dict[str, Any]:
    return _load("docker-compose.secure.yml")["services"]


def test_the_secure_variant_mounts_the_certificates_read_only_and_uses_tls_only() -> None:
    base, secure = _base(), _secure()
    assert set(secure) == set(base)
    for name, over in secure.items():
        assert over["volumes"] == ["${ASTRO_TELEOP_CERTS:-./.astro-teleop/certs}:/certs:ro"]
        assert over["user"] == "${ASTRO_TELEOP_UID:-10001}:${ASTRO_TELEOP_GID:-10001}"
        for args in (over["command"], _health(over)):
            assert args[args.index("--certs") + 1] == "/certs", name
            assert not [a for a in args if a.startswith("tcp/")], name
            assert ("--mode" not in args and "--listen" not in args[1:]) or name == "router"
        # Everything else is the base file's: the same service, robot and options.
        assert _without_links(_interpolate_all(over["command"])) == _without_links(
            base[name]["command"]
        ), name


def _interpolate_all(args: list[str]) -> list[str]:
    return [_interpolate(a, {}) for a in args]


def _without_links(args: list[str]) -> list[str]:
    """A command without its Zenoh link flags (``--mode``, ``--connect``, ``--listen``,
    ``--certs`` and their values)."""
    out: list[str] = []
    skip = False
    for a in args:
        if skip:
            skip = False
        elif a in ("--mode", "--connect", "--listen", "--certs"):
            skip = True
        else:
            out.append(a)
    return out


def test_secure_compose_commands_bring_up_a_working_stack_over_mutual_tls(
    tmp_path: Path,
) -> None:
    from astro_teleop.common import pki
    from astro_teleop.common.tls import ZenohTls
    from astro_teleop.common.zenoh_session import ZenohConfig

    certs = tmp_path / "certs"
    assert subprocess.run([*CLI, "certs", "--out", str(certs), "--zenoh"]).returncode == 0
    secure = _secure()
    port, web = free_port(), free_port()
    env = {
        "ASTRO_TELEOP_ROUTER_PORT": str(port),
        "ASTRO_TELEOP_PREVIEW_PORT": str(web),
        "ASTRO_TELEOP_ROUTER_HOST": "127.0.0.1",
        "ASTRO_TELEOP_ROUTER_BIND": "127.0.0.1",
        "ASTRO_TELEOP_PREVIEW_BIND": "127.0.0.1",
    }

    def local(args: list[str]) -> list[str]:
        return [*CLI, *(str(certs) if a == "/certs" else _interpolate(a, env) for a in args)]

    procs = {"router": spawn(local(secure["router"]["command"]))}
    try:
        read_until(procs["router"], "router listening on tls/")  # clients need it up
        for name in SERVICES:
            procs[name] = spawn(local(secure[name]["command"]))
        files = pki.role_files(certs, "recorder")
        watcher = ZenohConfig(
            mode="client",
            connect=[f"tls/127.0.0.1:{port}"],
            tls=ZenohTls(str(files.ca), str(files.cert), str(files.key)),
        )
        with observe(f"tls/127.0.0.1:{port}", config=watcher) as obs:
            assert obs.wait(lambda: all_services_alive(obs), 60.0), obs.alive
            assert obs.wait(lambda: robot_moves(obs), 30.0)
        for name, service in secure.items():
            check = subprocess.run(
                local(["health", *_health(service)]), capture_output=True, text=True, timeout=60
            )
            assert check.returncode == 0, f"{name}: {check.stderr}"
            assert check.stdout.startswith(f"{name}: healthy"), check.stdout
    finally:
        results = {name: interrupt_and_wait(p, 10.0) for name, p in reversed(procs.items())}
    for name, (_took_s, out) in results.items():
        assert procs[name].returncode == 0, f"{name}\n{out[-2000:]}"
