"""docker-compose.yml cannot rot: parse it and run every service's command as a local process.

No Docker engine runs here, so the test replaces the container network by loopback (the router's
``tcp/0.0.0.0:7447`` and everyone's ``tcp/router:7447`` become one free loopback port) and runs
each service's ``command`` through the image's entry point, ``astro-teleop``.
"""

from __future__ import annotations

from pathlib import Path

import yaml
from netutil import free_port
from stackutil import CLI, all_services_alive, interrupt_and_wait, observe, robot_moves, spawn

from astro_teleop.common.keys import SERVICES

ROOT = Path(__file__).resolve().parents[1]


def _compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_compose_wires_every_service_by_explicit_tcp_endpoints() -> None:
    services = _compose()["services"]
    assert set(services) == {"router", *SERVICES}
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert 'ENTRYPOINT ["astro-teleop"]' in dockerfile
    assert services["router"]["command"][:3] == ["router", "--listen", "tcp/0.0.0.0:7447"]
    for name in SERVICES:
        cmd = services[name]["command"]
        assert cmd[0] == name
        assert cmd[cmd.index("--connect") + 1] == "tcp/router:7447", name
        assert "--multicast-scouting" not in cmd
        assert services[name]["build"] == "." and services[name]["depends_on"] == ["router"]


def _localise(cmd: list[str], router_port: int, web_port: int) -> list[str]:
    out = []
    for arg in cmd:
        arg = arg.replace("tcp/router:7447", f"tcp/127.0.0.1:{router_port}")
        arg = arg.replace("tcp/0.0.0.0:7447", f"tcp/127.0.0.1:{router_port}")
        out.append(arg)
    if "--port" in out:
        out[out.index("--port") + 1] = str(web_port)
    if "--host" in out:
        out[out.index("--host") + 1] = "127.0.0.1"
    return out


def test_compose_commands_bring_up_a_working_stack() -> None:
    services = _compose()["services"]
    port, web = free_port(), free_port()
    procs = {"router": spawn([*CLI, *_localise(services["router"]["command"], port, web)])}
    try:
        for name in SERVICES:
            procs[name] = spawn([*CLI, *_localise(services[name]["command"], port, web)])
        with observe(f"tcp/127.0.0.1:{port}") as obs:
            assert obs.wait(lambda: all_services_alive(obs), 60.0), obs.alive
            assert obs.wait(lambda: robot_moves(obs), 30.0)
    finally:
        # Services first, then the router they talk through.
        results = {name: interrupt_and_wait(p, 10.0) for name, p in reversed(procs.items())}
    for name, (took_s, out) in results.items():
        assert took_s < 2.0, f"{name} took {took_s:.2f} s to stop\n{out[-2000:]}"
        assert procs[name].returncode == 0, f"{name}\n{out[-2000:]}"
