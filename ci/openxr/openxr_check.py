"""The checks of ``./teleop openxr-test``, run inside the Monado image (ci/openxr/Dockerfile).

``python3 openxr_check.py --out DIR``: Monado 25 headless (remote driver: a head and two Index
controllers whose poses and inputs this script sets over TCP; null compositor), the gateway's
OpenXR source on it through the real OpenXR loader, session and action system, and the
simulated robot behind it over Zenoh on loopback. One ``ok``/``FAIL`` line per check with its
duration, exit 1 if any failed:

1. ``monado``: monado-service up (its IPC socket and the remote driver's port answer).
2. ``record``: the source alone; for each case of :data:`CASES` the script sets the devices,
   waits, and keeps the raw snapshot the source read (poses located in the stage space, the
   interaction profile, every action's state); each is checked against what was set (z-up
   positions and axes, layout buttons and axes). Written to ``DIR/monado_recording.json``
   (tests/fixtures/openxr/ holds a copy).
3. ``stack``: router, bridge, IK and the gateway with ``--source openxr`` as processes; the
   gateway reports ``source_running`` (session created) in its diagnostics.
4. ``drive``: calibrate (hold left B), deadman (squeeze both grips), move the hands: the
   TrackerFrames carry the Index controllers and the operator state, joint_state follows.
5. ``restart``: stop monado-service: the gateway stays up, says the runtime is lost
   (``source_running`` 0, ``source_runtime_losses`` 1, one warning); start it again: the source
   reconnects on its own (``source_reconnects`` 1) and joint_state follows again.

Every process is stopped at the end (SIGINT, then SIGKILL), also on failure; logs in DIR.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from monado_remote import Controller, MonadoRemote, set_pose

from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import (
    Diagnostics,
    JointState,
    MessageError,
    TrackerFrame,
    decode,
)
from astro_teleop.common.zenoh_session import ZenohConfig, open_session

CLI = [sys.executable, "-m", "astro_teleop.services.cli"]
MONADO_MANIFEST = "/usr/share/openxr/1/openxr_monado.json"
# Monado 25's remote driver listens on 0.0.0.0:4242 whatever config_v0.json says (its
# "remote": {"port": N} is read, not used by this version's builder): checked free first.
REMOTE_PORT = 4242
IDENTITY = (0.0, 0.0, 0.0, 1.0)
S2 = math.sqrt(0.5)

# What the recording sets on the remote devices. Poses: OpenXR stage space (y up, -z forward).
CASES: list[dict[str, Any]] = [
    {
        "name": "neutral_nothing_pressed",
        "why": "the operator standing, hands forward at chest height, no input",
        "head": ((0.0, 1.7, 0.0), IDENTITY),
        "left": {"pose": ((-0.2, 1.2, -0.35), IDENTITY)},
        "right": {"pose": ((0.2, 1.2, -0.35), IDENTITY)},
    },
    {
        "name": "head_yaw_left_right_hand_up_grips_squeezed",
        "why": "head turned +90 deg about y (to the left); right controller pitched +90 deg "
        "about x (pointing at the ceiling); both grips squeezed (the deadman)",
        "head": ((0.0, 1.65, 0.1), (0.0, S2, 0.0, S2)),
        "left": {"pose": ((-0.25, 1.1, -0.4), IDENTITY), "squeeze_value": 0.9},
        "right": {"pose": ((0.3, 1.3, -0.5), (S2, 0.0, 0.0, S2)), "squeeze_value": 0.75},
    },
    {
        "name": "buttons_sticks_trigger_trackpad",
        "why": "every Index input the layout names: a, b, trigger click and value, stick "
        "(+x right, +y forward) and click, trackpad and its force; left hand rolled "
        "-90 deg about z",
        "head": ((0.05, 1.7, -0.05), IDENTITY),
        "left": {
            "pose": ((-0.3, 1.0, -0.3), (0.0, 0.0, -S2, S2)),
            "b_click": True,
            "thumbstick": (0.0, 1.0),
            "thumbstick_click": True,
            "trackpad": (-0.5, 0.25),
            "trackpad_force": 0.8,
            "trigger_value": 0.3,
        },
        "right": {
            "pose": ((0.3, 1.0, -0.3), IDENTITY),
            "a_click": True,
            "trigger_value": 1.0,
            "trigger_click": True,
            "thumbstick": (0.7, -0.2),
            "squeeze_value": 0.5,
        },
    },
]


def say(msg: str) -> None:
    print(f"[openxr-test] {msg}", flush=True)


class Checks:
    def __init__(self) -> None:
        self.failed = 0
        self.t = time.monotonic()

    def check(self, ok: bool, what: str, detail: str) -> bool:
        say(f"{'ok  ' if ok else 'FAIL'} {what}: {detail}")
        self.failed += not ok
        return ok

    def part(self, name: str) -> None:
        self.t = time.monotonic()
        say(f"--- {name}")

    def took(self, name: str) -> None:
        say(f"  ... {name} ({time.monotonic() - self.t:.1f} s)")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def port_open(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def wait_for(cond: Callable[[], bool], timeout_s: float, period_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(period_s)
    return cond()


class Monado:
    """monado-service with the remote driver on ``port`` and the null compositor."""

    def __init__(self, out: Path, port: int) -> None:
        self.out = out
        self.port = port
        self.runtime_dir = Path("/tmp/openxr-test-xdg")
        self.runtime_dir.mkdir(mode=0o700, exist_ok=True)
        config_home = out / "config"
        (config_home / "monado").mkdir(parents=True, exist_ok=True)
        (config_home / "monado" / "config_v0.json").write_text(
            json.dumps({"active": "remote", "remote": {"version": 0, "port": port}})
        )
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as Monado binds it
            try:
                s.bind(("0.0.0.0", port))
            except OSError as exc:
                raise RuntimeError(
                    f"port {port} (Monado's remote driver, host network) is taken: {exc}"
                ) from None
        self.env = {
            **os.environ,
            "XDG_RUNTIME_DIR": str(self.runtime_dir),
            "XDG_CONFIG_HOME": str(config_home),
            "XRT_COMPOSITOR_NULL": "1",
            "XRT_NO_STDIN": "1",
            "XR_RUNTIME_JSON": MONADO_MANIFEST,
        }
        self.proc: subprocess.Popen[bytes] | None = None
        self.starts = 0

    def start(self) -> float:
        t0 = time.monotonic()
        self.starts += 1
        log = open(self.out / f"monado-{self.starts}.log", "wb")  # noqa: SIM115 (child owns it)
        self.proc = subprocess.Popen(
            ["monado-service"], env=self.env, stdout=log, stderr=subprocess.STDOUT
        )
        sock = self.runtime_dir / "monado_comp_ipc"

        def up() -> bool:
            if self.proc is not None and self.proc.poll() is not None:
                raise RuntimeError(f"monado-service exited {self.proc.returncode}: see {log.name}")
            text = Path(log.name).read_text(errors="replace")
            return sock.exists() and "The Monado service has started" in text

        if not wait_for(up, 20.0):
            raise RuntimeError(f"monado-service not up within 20 s: see {log.name}")
        return time.monotonic() - t0

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None


def apply_case(remote: MonadoRemote, case: dict[str, Any]) -> None:
    d = remote.data
    set_pose(d.head.center, *case["head"])
    for side in ("left", "right"):
        spec = case[side]
        c: Controller = getattr(d, side)
        ctrl = Controller()  # every input released, then what the case sets
        ctrl.active = True
        ctrl.hand_tracking_active = c.hand_tracking_active
        set_pose(ctrl.pose, *spec["pose"])
        for key, value in spec.items():
            if key == "pose":
                continue
            if isinstance(value, tuple):
                getattr(ctrl, key)[0], getattr(ctrl, key)[1] = value
            else:
                setattr(ctrl, key, value)
        setattr(d, side, ctrl)
    remote.send()


def snapshot_json(snap: Any) -> dict[str, Any]:
    return {
        "time_ns": snap.time_ns,
        "poses": {n: {"p": list(p), "q": list(q)} for n, (p, q) in sorted(snap.poses.items())},
        "hands": {
            side: {
                "profile": h.profile,
                "bools": dict(sorted(h.bools.items())),
                "floats": dict(sorted(h.floats.items())),
                "vec2": {k: list(v) for k, v in sorted(h.vec2.items())},
            }
            for side, h in sorted(snap.hands.items())
        },
    }


def sent_json(case: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {"head": {"p": list(case["head"][0]), "q": list(case["head"][1])}}
    for side in ("left", "right"):
        spec = dict(case[side])
        p, q = spec.pop("pose")
        out[side] = {"p": list(p), "q": list(q), "inputs": {k: v for k, v in spec.items()}}
    return out


def xr_to_zup(p: list[float], q: list[float]) -> tuple[list[float], list[float]]:
    """docs/webxr.md's change of basis, written out: x_zup = -z, y_zup = -x, z_zup = y."""
    return [-p[2], -p[0], p[1]], [-q[2], -q[0], q[1], q[3]]


TOUCH = "/interaction_profiles/oculus/touch_controller"
# Index inputs as Monado emulates Touch on them: a/b of the left hand are Touch's x/y.
TOUCH_FACE = {"left": {"a_click": "x_click", "b_click": "y_click"}, "right": {}}


def record_pass(
    checks: Checks, remote: MonadoRemote, only: str | None, label: str
) -> list[dict[str, Any]]:
    """Open the source (suggesting only ``only``'s bindings when given), record every case."""
    from astro_teleop.services.tracker_gateway.sources import create_source
    from astro_teleop.services.tracker_gateway.sources import openxr as oxr

    saved = dict(oxr.BINDINGS)
    if only is not None:  # Monado then binds the Index controllers through that profile
        oxr.BINDINGS.clear()
        oxr.BINDINGS[only] = saved[only]
    source: Any = create_source("openxr", {"startup_timeout_s": 15.0})
    captured: list[Any] = []
    publish = source._publish

    def keep(snap: Any) -> None:
        captured.append(snap)
        del captured[:-5]
        publish(snap)

    source._publish = keep
    apply_case(remote, CASES[0])
    t0 = time.monotonic()
    cases = []
    try:
        source.open()
        status = source.status()
        checks.check(
            status["running"] and status["graphics"] == "headless",
            f"{label}: session created",
            f"instance + headless session running in {time.monotonic() - t0:.2f} s; "
            f"state {status['session_state']}, waist extension: {status['waist_tracker']}",
        )
        for case in CASES:
            apply_case(remote, case)
            time.sleep(0.3)  # several frames: the remote packet is in, actions synced
            captured.clear()
            if not wait_for(lambda: len(captured) >= 2, 3.0):
                checks.check(False, f"{label}: {case['name']}", "no frames")
                continue
            snap = captured[-1]
            sent = sent_json(case)
            problems = []
            for name in ("head", "left", "right"):
                if name not in snap.poses:
                    problems.append(f"{name} not located")
                    continue
                p, q = snap.poses[name]
                if not np.allclose(p, sent[name]["p"], atol=1e-5):
                    problems.append(f"{name} p {p} != set {sent[name]['p']}")
                if abs(abs(float(np.dot(q, sent[name]["q"]))) - 1.0) > 1e-5:
                    problems.append(f"{name} q {q} != set {sent[name]['q']}")
            for side in ("left", "right"):
                h = snap.hands[side]
                inputs = sent[side]["inputs"]
                got = h.floats.get("squeeze_value", -1.0)
                if abs(got - inputs.get("squeeze_value", 0.0)) > 1e-6:
                    problems.append(f"{side} squeeze_value {got} != {inputs.get('squeeze_value')}")
                for sent_name in ("a_click", "b_click"):
                    name = sent_name if only is None else TOUCH_FACE[side].get(sent_name, sent_name)
                    if bool(h.bools.get(name)) != bool(inputs.get(sent_name, False)):
                        problems.append(f"{side} {name} {h.bools.get(name)} (set {sent_name})")
            profiles = sorted({snap.hands[s].profile for s in ("left", "right")})
            checks.check(
                not problems,
                f"{label}: {case['name']}",
                "; ".join(problems)
                or f"poses as set (stage space, y up), inputs via actions, profile {profiles}",
            )
            cases.append(
                {
                    "name": f"{label}_{case['name']}",
                    "why": case["why"],
                    "suggested_profiles": sorted(oxr.BINDINGS),
                    "sent": sent,
                    "snapshot": snapshot_json(snap),
                }
            )
    finally:
        source.close()
        oxr.BINDINGS.clear()
        oxr.BINDINGS.update(saved)
    return cases


def record(checks: Checks, remote: MonadoRemote, out: Path) -> None:
    cases = record_pass(checks, remote, None, "index")
    cases += record_pass(checks, remote, TOUCH, "touch_emulated")
    recording = {
        "description": "Snapshots (openxr_mapping.OpenXRSnapshot) recorded by ci/openxr/"
        "openxr_check.py from Monado: the gateway's OpenXR source read them through the "
        "OpenXR loader, a headless session and its action system; 'sent' is what the "
        "script set on Monado's remote driver (stage space, y up, -z forward; Index "
        "controller inputs) just before. 'touch_emulated' cases: only the Touch bindings "
        "were suggested, and Monado bound its Index controllers through them",
        "runtime": runtime_version(),
        "recorded_with": "./teleop openxr-test (writes monado_recording.json in its log folder)",
        "cases": cases,
    }
    (out / "monado_recording.json").write_text(json.dumps(recording, indent=1) + "\n")
    say(f"  recording: {out / 'monado_recording.json'} ({len(cases)} cases)")


def runtime_version() -> str:
    try:
        v = subprocess.run(
            ["dpkg-query", "-W", "-f", "${Version}", "monado-service"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        v = "unknown"
    return (
        f"Monado {v} (Debian trixie monado-service), remote driver, null compositor, "
        f"XR_MND_headless session"
    )


class Watch:
    """TrackerFrames, joint_state and the gateway's diagnostics over one Zenoh client session."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.frames: list[TrackerFrame] = []
        self.frame_count = 0
        self.following: list[list[float]] = []
        self.joint_names: list[str] = []
        self.diag: Diagnostics | None = None
        self.invalid = 0

    def on_frame(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), TrackerFrame)
        except MessageError:
            self.invalid += 1
            return
        with self.lock:
            self.frame_count += 1
            self.frames.append(msg)
            del self.frames[:-200]

    def on_joints(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), JointState)
        except MessageError:
            self.invalid += 1
            return
        with self.lock:
            self.joint_names = msg.names
            if msg.mode == "following":
                self.following.append(msg.position_rad)
                del self.following[:-2000]

    def on_diag(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), Diagnostics)
        except MessageError:
            self.invalid += 1
            return
        with self.lock:
            self.diag = msg

    def value(self, key: str) -> float | None:
        with self.lock:
            return None if self.diag is None else self.diag.values.get(key)

    def travel(self) -> tuple[float, str]:
        """The largest range of one joint over the following samples kept [rad], its name."""
        with self.lock:
            q = np.array(self.following)
            names = list(self.joint_names)
        if len(q) < 20:
            return 0.0, ""
        span = q.max(axis=0) - q.min(axis=0)
        i = int(np.argmax(span))
        return float(span[i]), names[i] if i < len(names) else str(i)


def move_hands(remote: MonadoRemote, seconds: float, grips: bool = True) -> None:
    """Both hands on slow circles (5 cm, 0.5 Hz), grips squeezed, at 60 Hz."""
    t0 = time.monotonic()
    while (t := time.monotonic() - t0) < seconds:
        a = 2 * math.pi * 0.5 * t
        d = remote.data
        set_pose(
            d.left.pose, (-0.2 + 0.05 * math.cos(a), 1.2 + 0.05 * math.sin(a), -0.35), IDENTITY
        )
        set_pose(
            d.right.pose, (0.2 + 0.05 * math.sin(a), 1.2, -0.35 - 0.05 * math.cos(a)), IDENTITY
        )
        d.left.squeeze_value = d.right.squeeze_value = 0.9 if grips else 0.0
        remote.send()
        time.sleep(1 / 60)


def neutral(remote: MonadoRemote) -> None:
    apply_case(remote, CASES[0])


def drive(checks: Checks, remote: MonadoRemote, watch: Watch, label: str) -> None:
    neutral(remote)
    time.sleep(0.5)
    calibrated = False
    with watch.lock:
        last = watch.frames[-1] if watch.frames else None
    calibrated = bool(last and last.operator.calibrated)
    if not calibrated:  # hold left B 1 s (the index layout's calibrate), then release
        remote.data.left.b_click = True
        remote.send()
        time.sleep(1.5)
        remote.data.left.b_click = False
        remote.send()

        def is_calibrated() -> bool:
            with watch.lock:
                return bool(watch.frames and watch.frames[-1].operator.calibrated)

        calibrated = wait_for(is_calibrated, 3.0)
    checks.check(calibrated, f"{label}: calibrated", "hold left B 1 s (index layout)")
    with watch.lock:
        watch.following.clear()  # travel counts from here
    move_hands(remote, 1.0)
    with watch.lock:
        last = watch.frames[-1] if watch.frames else None
    ctrls = {c.side: c for c in last.controllers} if last else {}
    detail = (
        f"layouts {sorted((s, c.layout) for s, c in ctrls.items())}, "
        f"grip buttons {[ctrls[s].buttons.get('grip') for s in sorted(ctrls)]}, "
        f"grip axes {[round(ctrls[s].axes.get('grip', -1), 2) for s in sorted(ctrls)]}, "
        f"enabled {last.operator.enabled if last else None}, "
        f"trackers {sorted(t.name for t in last.trackers) if last else []}"
    )
    ok = (
        last is not None
        and set(ctrls) == {"left", "right"}
        and all(c.layout == "index" and c.buttons.get("grip") for c in ctrls.values())
        and last.operator.enabled
        and {"head", "left", "right"} <= {t.name for t in last.trackers}
    )
    checks.check(ok, f"{label}: TrackerFrame from the runtime's actions", detail)
    move_hands(remote, 4.0)

    def moved() -> bool:
        return watch.travel()[0] > 0.05

    wait_for(moved, 5.0)
    travel, joint = watch.travel()
    checks.check(
        travel > 0.05,
        f"{label}: joint_state follows",
        f"{joint or 'no joint'} travelled {travel:.3f} rad (> 0.05) while following",
    )
    move_hands(remote, 0.2, grips=False)


def start_stack(out: Path, router_port: int, calib: Path) -> dict[str, subprocess.Popen[bytes]]:
    ep = f"tcp/127.0.0.1:{router_port}"
    common = ["--mode", "peer", "--connect", ep, "--robot-id", "astro"]
    gw_toml = out / "gateway-openxr.toml"
    gw_toml.write_text(
        "[source]\n"
        'type = "openxr"\n'
        "[source.options]\n"
        'torso_yaw_source = "headset_yaw_filtered"\n'
        "startup_timeout_s = 15.0\n"
        "[calibration]\n"
        "load_on_start = false\n"
    )
    cmds = {
        "router": ["router", "--listen", ep],
        "bridge": ["bridge", *common],
        "ik": ["ik", *common],
        "gateway": [
            "gateway",
            "-c",
            str(gw_toml),
            *common,
            "--source",
            "openxr",
            "--calibration-file",
            str(calib),
        ],
    }
    procs = {}
    for name, cmd in cmds.items():
        log = open(out / f"{name}.log", "wb")  # noqa: SIM115 (the child owns it)
        procs[name] = subprocess.Popen([*CLI, *cmd], stdout=log, stderr=subprocess.STDOUT)
        if name == "router":
            time.sleep(0.5)
    return procs


def stop_all(procs: dict[str, subprocess.Popen[bytes]]) -> None:
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs.values():
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="logs and the recording go here")
    args = ap.parse_args()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    os.environ["XR_RUNTIME_JSON"] = MONADO_MANIFEST
    checks = Checks()
    procs: dict[str, subprocess.Popen[bytes]] = {}
    try:
        monado = Monado(out, REMOTE_PORT)
    except RuntimeError as exc:
        checks.check(False, "monado", str(exc))
        return 1
    os.environ.update({k: monado.env[k] for k in ("XDG_RUNTIME_DIR", "XDG_CONFIG_HOME")})
    remote = MonadoRemote(monado.port)
    try:
        checks.part("monado")
        took = monado.start()
        remote.connect()
        checks.check(
            True,
            "monado-service",
            f"up in {took:.1f} s: remote driver on 127.0.0.1:{monado.port} (Index controllers)"
            ", null compositor (XRT_COMPOSITOR_NULL)",
        )
        checks.took("monado")

        checks.part("record")
        record(checks, remote, out)
        checks.took("record")

        checks.part("stack")
        router_port = free_port()
        procs = start_stack(out, router_port, out / "calibration.json")
        watch = Watch()
        keys = Keys(robot="astro")
        zcfg = ZenohConfig(mode="client", connect=[f"tcp/127.0.0.1:{router_port}"])
        wait_for(lambda: port_open(router_port), 30.0, 0.1)
        with open_session(zcfg) as session:
            subs = [
                session.declare_subscriber(keys.trackers, watch.on_frame),
                session.declare_subscriber(keys.joint_state, watch.on_joints),
                session.declare_subscriber(keys.diagnostics("gateway"), watch.on_diag),
            ]
            try:
                running = wait_for(lambda: watch.value("source_running") == 1.0, 60.0, 0.2)
                checks.check(
                    running,
                    "gateway: OpenXR session created",
                    f"source_running = {watch.value('source_running')}, "
                    f"{watch.frame_count} TrackerFrames so far",
                )
                # The IK is the last up (it loads its compiled kernels; with a core busy that
                # took 10 s): the robot follows it only from then on.
                t_ik = time.monotonic()
                following = wait_for(lambda: bool(watch.following), 120.0, 0.2)
                checks.check(
                    following,
                    "ik: the bridge follows its commands",
                    f"after {time.monotonic() - t_ik:.1f} s",
                )
                checks.took("stack")
                if not (running and following):
                    return 1
                checks.part("drive")
                drive(checks, remote, watch, "drive")
                checks.took("drive")

                checks.part("restart")
                t0 = time.monotonic()
                monado.stop()
                remote.close()
                lost = wait_for(lambda: watch.value("source_running") == 0.0, 10.0, 0.1)
                lost_s = time.monotonic() - t0
                frames_then = watch.frame_count
                time.sleep(1.5)
                still = procs["gateway"].poll() is None
                checks.check(
                    lost
                    and still
                    and (watch.value("source_runtime_losses") or 0) >= 1
                    and watch.frame_count - frames_then < 5,
                    "runtime gone: clear status, gateway up",
                    f"source_running 0 after {lost_s:.1f} s, source_runtime_losses "
                    f"{watch.value('source_runtime_losses')}, gateway running: {still}, "
                    f"{watch.frame_count - frames_then} frames in 1.5 s; log: "
                    + grep(out / "gateway.log", "OpenXR runtime lost"),
                )
                t1 = time.monotonic()
                monado.start()
                remote.connect()
                neutral(remote)
                back = wait_for(lambda: watch.value("source_running") == 1.0, 20.0, 0.1)
                checks.check(
                    back and (watch.value("source_reconnects") or 0) >= 1,
                    "runtime back: the source reconnects",
                    f"source_running 1 {time.monotonic() - t1:.1f} s after monado-service "
                    f"restarted, source_reconnects {watch.value('source_reconnects')}; log: "
                    + grep(out / "gateway.log", "running again"),
                )
                drive(checks, remote, watch, "after restart")
                for name, p in procs.items():
                    checks.check(p.poll() is None, f"{name} alive", f"pid {p.pid}")
                checks.took("restart")
            finally:
                for s in subs:
                    s.undeclare()
    except Exception as exc:  # a failed step, said in one line (details in the logs)
        checks.check(False, "step", f"{type(exc).__name__}: {exc}")
    finally:
        remote.close()
        stop_all(procs)
        monado.stop()
    say("all checks passed" if not checks.failed else f"{checks.failed} check(s) FAILED")
    return 1 if checks.failed else 0


def grep(path: Path, needle: str) -> str:
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines() if needle in ln]
    except OSError:
        return "(no log)"
    return lines[-1].split(": ", 1)[-1][:160] if lines else f"(no line with {needle!r})"


if __name__ == "__main__":
    sys.exit(main())
