"""The simulated head camera: render and encode cost, frame size, achieved rate, and what it
costs the bridge's control loop.

1. Offline, one thread: the simulator's renderer on Astro with the right arm sweeping through
   the view, then the bridge's stamp + JPEG encode of each image.
2. The bridge as a process (``astro-teleop bridge``, simulator) on a loopback router, in
   alternating rounds with the camera on (this process subscribes, so it renders) and off
   (``[camera] enabled = false``): the control loop's period from the ``joint_state`` stamps
   (the driver state's sensing time, one per tick), its overruns, and the camera's achieved
   rate and frame size.

    python benchmarks/bench_camera.py --seconds 10 --rounds 2
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from astro_teleop.common import frame_stamp
from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import Diagnostics, JointState, decode
from astro_teleop.common.robot_model import builtin_robot_config, load_robot
from astro_teleop.common.zenoh_session import ZenohConfig, open_session
from astro_teleop.services.launcher import die_with_parent
from astro_teleop.services.robot_bridge.camera import encode_jpeg
from astro_teleop.services.robot_bridge.config import CameraConfig
from astro_teleop.services.robot_bridge.drivers.sim_camera import SimCameraRenderer


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _p(values: list[float] | np.ndarray) -> str:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return "n/a"
    return f"{np.percentile(a, 50):6.2f} / {np.percentile(a, 99):6.2f} / {a.max():6.2f}"


def offline(frames: int, cam: CameraConfig) -> None:
    robot = load_robot(builtin_robot_config("astro"))
    renderer = SimCameraRenderer(robot, cam.width_px, cam.height_px)
    render_ms, encode_ms, sizes, tris = [], [], [], []
    for k in range(frames):
        s = 0.5 - 0.5 * np.cos(2 * np.pi * k / frames)  # rest -> raised -> rest
        q = robot.q_from_dict(
            {"right_shoulder_pitch": -0.3 - 1.1 * s, "right_elbow": 1.4 - 0.8 * s}
        )
        t0 = time.perf_counter()
        rgb = renderer.render(q)
        t1 = time.perf_counter()
        frame_stamp.encode(rgb, frame_stamp.stamp_ms_of(time.time_ns()))
        data = encode_jpeg(rgb, cam.jpeg_quality)
        t2 = time.perf_counter()
        render_ms.append((t1 - t0) * 1e3)
        encode_ms.append((t2 - t1) * 1e3)
        sizes.append(len(data) / 1e3)
        tris.append(renderer.last_triangles)
    print(
        f"offline, {frames} frames {cam.width_px}x{cam.height_px}, JPEG quality "
        f"{cam.jpeg_quality} (p50 / p99 / max):"
    )
    print(f"  render [ms]            {_p(render_ms)}   ({np.median(tris):.0f} polygons)")
    print(f"  stamp + encode [ms]    {_p(encode_ms)}")
    print(f"  frame size [kB]        {_p(sizes)}")
    total = np.median(render_ms) + np.median(encode_ms)
    print(f"  one core could make   {1e3 / total:6.1f} frames/s")


def bridge_round(endpoint: str, camera_on: bool, seconds: float, rate_hz: float) -> dict:
    keys = Keys()
    stamps: list[int] = []
    frames: list[tuple[int, int]] = []
    diags: list[Diagnostics] = []
    lock = threading.Lock()

    def on_state(sample) -> None:
        msg = decode(sample.payload.to_bytes(), JointState)
        with lock:
            stamps.append(msg.header.origin_ns)

    def on_frame(sample) -> None:
        with lock:
            frames.append((time.time_ns(), len(sample.payload.to_bytes())))

    def on_diag(sample) -> None:
        with lock:
            diags.append(decode(sample.payload.to_bytes(), Diagnostics))

    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "bridge.toml"
        cfg.write_text(
            f"[camera]\nenabled = {'true' if camera_on else 'false'}\nrate_hz = {rate_hz}\n"
        )
        cmd = [sys.executable, "-m", "astro_teleop.services.cli", "bridge", "--config", str(cfg)]
        cmd += ["--mode", "peer", "--connect", endpoint, "--log-level", "WARNING"]
        with open_session(ZenohConfig(mode="peer", connect=[endpoint])) as s:
            subs = [
                s.declare_subscriber(keys.joint_state, on_state),
                s.declare_subscriber(keys.camera("head"), on_frame),
                s.declare_subscriber(keys.diagnostics("bridge"), on_diag),
            ]
            proc = subprocess.Popen(cmd, preexec_fn=die_with_parent, start_new_session=True)
            try:
                deadline = time.monotonic() + 60.0
                while time.monotonic() < deadline:
                    with lock:
                        n = len(stamps)
                    if n > 500:
                        break
                    time.sleep(0.1)
                time.sleep(2.0)  # warm-up: the first frames build the renderer
                with lock:
                    stamps.clear()
                    frames.clear()
                    diags.clear()
                time.sleep(seconds)
                with lock:
                    st, fr, dg = list(stamps), list(frames), list(diags)
            finally:
                os.killpg(proc.pid, signal.SIGINT)
                proc.wait(15.0)
                for sub in subs:
                    sub.undeclare()
    period_ms = np.diff(np.asarray(st, dtype=np.int64)) * 1e-6
    out = {"period_ms": period_ms, "frames": fr, "diag": dg[-1] if dg else None}
    if len(fr) > 1:
        out["camera_hz"] = (len(fr) - 1) / ((fr[-1][0] - fr[0][0]) * 1e-9)
        out["frame_kb"] = float(np.median([n for _, n in fr])) / 1e3
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="per bridge round [s]")
    parser.add_argument("--rounds", type=int, default=2, help="camera on/off pairs")
    parser.add_argument("--frames", type=int, default=200, help="offline frames")
    parser.add_argument("--rate-hz", type=float, default=CameraConfig().rate_hz)
    args = parser.parse_args()
    cam = CameraConfig()
    offline(args.frames, cam)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    results: dict[bool, list[dict]] = {True: [], False: []}
    with open_session(ZenohConfig(mode="router", connect=[], listen=[endpoint])):
        for _ in range(args.rounds):
            for on in (False, True):
                results[on].append(bridge_round(endpoint, on, args.seconds, args.rate_hz))
    load = os.getloadavg()
    print(
        f"\nbridge process (simulator, 500 Hz, holding), {args.rounds} x {args.seconds:.0f} s "
        f"per variant, load {load[0]:.1f}; loop period from joint_state stamps [ms] "
        "p50 / p99 / max:"
    )
    for on in (False, True):
        periods = np.concatenate([r["period_ms"] for r in results[on]])
        late = float(np.mean(periods > 3.0)) * 100 if periods.size else 0.0
        over = sum(
            r["diag"].counters.get("overruns", 0) for r in results[on] if r["diag"] is not None
        )
        line = f"  camera {'on ' if on else 'off'}  {_p(periods)}   periods > 3 ms: {late:.2f} %"
        line += f"   overruns (last diagnostics): {over}"
        print(line)
        if on:
            hz = [r.get("camera_hz", 0.0) for r in results[on]]
            kb = [r.get("frame_kb", 0.0) for r in results[on]]
            d = results[on][-1]["diag"]
            stages = {s.stage: s for s in d.latencies} if d is not None else {}
            print(
                f"  camera: {np.mean(hz):.1f} frames/s (asked {args.rate_hz:.0f}), "
                f"{np.mean(kb):.1f} kB/frame"
                + "".join(
                    f", {k} p50 {stages[k].p50_ms:.1f} ms"
                    for k in ("camera_capture", "camera_encode", "camera_capture->sent")
                    if k in stages
                )
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
