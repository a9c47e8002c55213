"""`astro-teleop up`: the whole stack in simulation, as the quick start runs it."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
from pathlib import Path

import numpy as np
from netutil import free_port
from stackutil import (
    CLI,
    all_services_alive,
    http_ok,
    interrupt_and_wait,
    observe,
    robot_moves,
    spawn,
)


def test_up_runs_the_whole_stack_moves_the_robot_and_stops_within_2s() -> None:
    port, web = free_port(), free_port()
    proc = spawn([*CLI, "up", "--port", str(port), "--preview-port", str(web)])
    try:
        with observe(f"tcp/127.0.0.1:{port}") as obs:
            assert obs.wait(lambda: all_services_alive(obs), 60.0), obs.alive
            assert obs.wait(lambda: robot_moves(obs), 30.0), "scripted operator never moved it"
            assert obs.wait(lambda: http_ok(f"http://127.0.0.1:{web}/"), 30.0)
            # A service's first diagnostics go out as its loop starts, before a rate is measured.
            assert obs.wait(
                lambda: all(
                    name in obs.diagnostics and obs.diagnostics[name].header.seq >= 1
                    for name in ("ik", "bridge")
                ),
                5.0,
            ), obs.diagnostics.keys()
            ik, bridge = obs.diagnostics["ik"], obs.diagnostics["bridge"]
            # Rates are measured in benchmarks; here only a gross stall fails (shared 2-core VMs).
            assert ik.rate_hz > 50.0, ik
            assert bridge.rate_hz > 100.0, bridge
            # One sample per command applied while following (a holding bridge repeats the
            # last one); latency itself is the benchmark's, here only a gross stall fails.
            applied = {
                s.last_command_seq: s.end_to_end_latency_ms
                for s in obs.states[-500:]
                if s.mode == "following" and s.end_to_end_latency_ms > 0
            }
            e2e = list(applied.values())
            assert e2e and np.median(e2e) < 100.0, sorted(e2e)[-20:]
            print(
                f"\nend-to-end latency tracker->robot: p50 {np.median(e2e):.1f} ms, "
                f"IK {ik.rate_hz:.0f} Hz, bridge {bridge.rate_hz:.0f} Hz"
            )
            q = obs.positions()
            assert np.all(np.isfinite(q))
    finally:
        took_s, out = interrupt_and_wait(proc, timeout_s=10.0)
    assert took_s < 2.0, f"stopping took {took_s:.2f} s\n{out[-3000:]}"
    assert proc.returncode == 0, out[-3000:]
    assert f"http://127.0.0.1:{web}" in out


def _running_with(marker: str) -> list[str]:
    out = subprocess.run(["pgrep", "-f", marker], capture_output=True, text=True)
    return out.stdout.split()


def test_a_killed_up_leaves_no_service_running() -> None:
    port, web = free_port(), free_port()
    marker = f"tcp/127.0.0.1:{port}"
    proc = spawn([*CLI, "up", "--port", str(port), "--preview-port", str(web)])
    try:
        with observe(marker) as obs:
            assert obs.wait(lambda: all_services_alive(obs), 60.0), obs.alive
        assert len(_running_with(marker)) >= 4
    finally:
        os.kill(proc.pid, signal.SIGKILL)  # no chance to stop its children itself
        proc.wait(10)
        proc.stdout.close()  # type: ignore[union-attr]
    wait = threading.Event()
    for _ in range(300):  # within 15 s (each stops cleanly: with a core busy, once > 5 s)
        if not _running_with(marker):
            break
        wait.wait(0.05)
    survivors = _running_with(marker)
    for pid in survivors:  # do not leak them into the rest of the run
        os.kill(int(pid), signal.SIGKILL)
    assert survivors == [], "services outlived a killed launcher"


def test_up_with_another_robot_config_reaches_all_four_services() -> None:
    """``up --robot-config`` (twin7: other joints, frames, one grasp type, no head_camera) runs
    every service on that robot: the bridge and IK on its joints, the gateway calibrated to
    its frames and cycling its grasp types only, the preview drawing it."""
    from astro_teleop.common.robot_model import load_robot

    toml = Path(__file__).resolve().parent / "robots" / "twin7" / "twin7.toml"
    twin7 = load_robot(toml)
    port, web = free_port(), free_port()
    proc = spawn(
        [*CLI, "up", "--port", str(port), "--preview-port", str(web), "--robot-config", str(toml)]
    )
    grasp_types: set[str] = set()
    try:
        with observe(f"tcp/127.0.0.1:{port}") as obs:

            def on_frame(rec) -> None:  # type: ignore[no-untyped-def]
                grasp_types.update(g.grasp_type for g in rec.msg.operator.grasps)

            obs.trackers.on_message = on_frame
            assert obs.wait(lambda: all_services_alive(obs), 60.0), obs.alive
            assert obs.wait(lambda: robot_moves(obs), 30.0), "scripted operator never moved it"
            assert obs.wait(lambda: http_ok(f"http://127.0.0.1:{web}/"), 30.0)
            # The scripted demo flicks the right hand's grasp type every 8 s: to the next of the
            # robot's grasp types (twin7 has one; Astro's gateway would cycle to "pinch").
            threading.Event().wait(12.0)
            assert all_services_alive(obs), obs.alive
            with obs.lock:
                names = {tuple(s.names) for s in obs.states}
            preview = obs.preview.latest()
    finally:
        _, out = interrupt_and_wait(proc, timeout_s=10.0)
    assert names == {tuple(twin7.joint_names)}
    assert preview is not None and preview.msg.names == twin7.joint_names
    assert grasp_types == {"power"}, grasp_types
    assert proc.returncode == 0, out[-3000:]
    assert "Traceback" not in out and " ERROR " not in out, out[-3000:]
