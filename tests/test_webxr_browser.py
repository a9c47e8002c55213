"""The operator page in a real headless Chromium with Meta's WebXR emulator (iwer), end to end.

``tests/browser/webxr_driver.mjs`` (playwright-core driving Debian's /usr/bin/chromium) opens
the page the real WebXR source serves, at the operator URL the source logs (with its session
token, ``#token=...``), enters the immersive session on an emulated Quest 3 and then
moves/presses the emulated headset and controllers on command.

1. Source level: poses arrive converted to z-up, buttons and sticks are named for
   ``quest_touch``, the stream runs at the page's frame rate and the gateway's status shows up
   in the page (and its in-headset panel). A page without the token, or with a wrong one, is
   refused and cannot take over; a second page with the token takes over when asked.
2. Whole stack over a real Zenoh router: gateway (in-process, WebXR source), IK server and
   robot bridge (simulator) as processes. Holding Y calibrates, squeezing both grips enables
   (deadman), moving the emulated right controller moves the simulated robot's right arm,
   holding A clutches it (the arm holds while the controller moves), releasing the grips
   disables.

Skipped only when Chromium or the npm packages are missing (CI: ``apt-get install chromium``
and ``npm ci --prefix tests/browser``).
"""

from __future__ import annotations

import json
import math
import queue
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from astro_teleop.common.config import from_mapping
from astro_teleop.services.launcher import die_with_parent
from astro_teleop.services.tracker_gateway.sources.base import RawTrackerSample
from astro_teleop.services.tracker_gateway.sources.webxr import WebXRConfig, WebXRSource

BROWSER_DIR = Path(__file__).parent / "browser"
DRIVER = BROWSER_DIR / "webxr_driver.mjs"
CHROMIUM = Path("/usr/bin/chromium")
NODE = shutil.which("node")
C = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
S = math.sqrt(0.5)
LONG: dict[str, Any] = {"timeout_ms": 15000, "timeout_s": 20.0}
"""Generous waits for page events (a busy machine): the driver's and ours."""

pytestmark = pytest.mark.skipif(
    not CHROMIUM.exists()
    or NODE is None
    or not (BROWSER_DIR / "node_modules" / "playwright-core").is_dir()
    or not (BROWSER_DIR / "node_modules" / "iwer").is_dir(),
    reason="needs /usr/bin/chromium (apt-get install chromium), node and "
    "`npm ci --prefix tests/browser` (playwright-core, iwer)",
)


class EmulatedHeadset:
    """The node driver as a subprocess: one JSON command per line in, one JSON reply out;
    ``args`` go to the driver (``--mode ar``, ``--viewport WxH``)."""

    def __init__(self, url: str, *args: str) -> None:
        self.proc = subprocess.Popen(
            [str(NODE), str(DRIVER), url, *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=die_with_parent,
        )
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._stderr: list[str] = []
        threading.Thread(target=self._pump_out, daemon=True).start()
        threading.Thread(target=self._pump_err, daemon=True).start()
        self.ready = self._reply(30.0)

    def _pump_out(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._lines.put(line)
        self._lines.put(None)

    def _pump_err(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self._stderr.append(line)

    def _reply(self, timeout_s: float) -> dict[str, Any]:
        try:
            line = self._lines.get(timeout=timeout_s)
        except queue.Empty:
            raise AssertionError(f"driver silent for {timeout_s} s: {self.log()}") from None
        if line is None:
            raise AssertionError(f"driver exited: {self.log()}")
        reply = json.loads(line)
        if not reply.get("ok"):
            raise AssertionError(f"driver error {reply.get('error')}: {self.log()}")
        return reply

    def log(self) -> str:
        return "".join(self._stderr[-30:])

    def cmd(self, timeout_s: float = 10.0, **command: Any) -> dict[str, Any]:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps(command) + "\n")
        self.proc.stdin.flush()
        return self._reply(timeout_s)

    def pose(self, device: str, p: list[float], q: list[float] | None = None) -> None:
        self.cmd(cmd="pose", device=device, p=p, q=q or [0.0, 0.0, 0.0, 1.0])

    def button(self, side: str, button_id: str, value: float) -> None:
        self.cmd(cmd="button", side=side, id=button_id, value=value)

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.cmd(cmd="quit", timeout_s=5.0)
                self.proc.wait(10.0)
            except (AssertionError, OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait(5.0)


@pytest.fixture(scope="module")
def webxr() -> Iterator[WebXRSource]:
    """The source with a fresh session token, as the gateway starts it."""
    with WebXRSource(WebXRConfig(host="127.0.0.1", port=0)) as src:
        yield src


@pytest.fixture(scope="module")
def headset(webxr: WebXRSource) -> Iterator[EmulatedHeadset]:
    """One browser for the source-level tests (a Chromium launch costs seconds), opened at the
    operator URL; the takeover test, which hands the session to another page, runs last."""
    h = EmulatedHeadset(webxr.operator_url)
    yield h
    h.close()


@pytest.fixture
def headset_factory() -> Iterator[Any]:
    made: list[EmulatedHeadset] = []

    def make(url: str) -> EmulatedHeadset:
        h = EmulatedHeadset(url)
        made.append(h)
        return h

    yield make
    for h in made:
        h.close()


def wait_sample(src: WebXRSource, pred: Any, timeout_s: float = 5.0) -> RawTrackerSample:
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        s = src.read(0.2)
        if s is not None:
            last = s
            if pred(s):
                return s
    raise AssertionError(f"no matching sample within {timeout_s} s; last: {last}")


def grip_position_zup(p_xr: list[float], offset_cm: list[float]) -> np.ndarray:
    """Where the page's grip space is (z-up) for a target-ray pose at ``p_xr`` with identity
    orientation: target-ray position + the emulator's grip offset, converted with C."""
    offset = np.array(offset_cm).reshape(4, 4).T  # column-major -> row-major
    return C @ (np.asarray(p_xr) + offset[:3, 3])


# --------------------------------------------------------------------------- 1. source level


def test_emulated_quest_streams_poses_and_buttons_and_shows_the_status(
    webxr: WebXRSource, headset: EmulatedHeadset
) -> None:
    assert headset.ready["ref_space"] == "local-floor"
    offsets = headset.cmd(cmd="grip_offsets")

    headset.pose("head", [0.0, 1.7, 0.0], [0.0, S, 0.0, S])  # turned 90 deg left
    headset.pose("left", [-0.2, 1.1, -0.35])
    headset.pose("right", [0.25, 1.2, -0.45])
    want_right = grip_position_zup([0.25, 1.2, -0.45], offsets["right"])
    want_left = grip_position_zup([-0.2, 1.1, -0.35], offsets["left"])

    def at_pose(s: RawTrackerSample) -> bool:
        return (
            {"head", "left", "right"} <= s.poses.keys()
            and np.allclose(s.poses["right"].position_m, want_right, atol=1e-4)
            and np.allclose(s.poses["left"].position_m, want_left, atol=1e-4)
        )

    s = wait_sample(webxr, at_pose)
    np.testing.assert_allclose(s.poses["head"].position_m, [0.0, 0.0, 1.7], atol=1e-6)
    # turned left in WebXR = +90 deg yaw about z-up
    np.testing.assert_allclose(s.poses["head"].orientation_xyzw, [0.0, 0.0, S, S], atol=1e-6)
    assert s.controllers["right"].layout == "quest_touch"
    assert not any(s.controllers["right"].buttons.values())

    # Rate and latency at the source while the page runs unattended for 1.5 s.
    t0, n, ages_ms = time.perf_counter(), 0, []
    while time.perf_counter() - t0 < 1.5:
        got = webxr.read(0.2)
        if got is not None:
            n += 1
            ages_ms.append((time.time_ns() - got.sensed_ns) / 1e6)
    rate_hz = n / (time.perf_counter() - t0)
    assert rate_hz > 30.0, f"only {rate_hz:.1f} frames/s through the page"

    # Buttons and sticks: press on the emulated controllers, see them named at the source.
    headset.button("right", "trigger", 1.0)
    headset.button("right", "a-button", 1)
    headset.button("left", "squeeze", 1.0)
    headset.cmd(cmd="axes", side="left", id="thumbstick", x=-0.75, y=-1.0)
    s = wait_sample(
        webxr,
        lambda s: (
            s.controllers["right"].buttons.get("a")
            and s.controllers["left"].buttons["grip"]
            and s.controllers["left"].axes["thumbstick_x"] != 0.0
        ),
    )
    assert s.controllers["right"].buttons["trigger"] and s.controllers["right"].axes["trigger"] == 1
    assert not s.controllers["right"].buttons["b"]
    assert s.controllers["left"].axes["thumbstick_x"] == pytest.approx(-0.75)
    assert s.controllers["left"].axes["thumbstick_y"] == pytest.approx(1.0)  # pushed forward
    headset.button("right", "a-button", 0)
    wait_sample(webxr, lambda s: not s.controllers["right"].buttons["a"])

    # The gateway's status reaches the page and its in-headset panel.
    t_set = time.perf_counter()
    webxr.set_status(
        {
            "enabled": True,
            "calibrated": True,
            "engaged_sets": ["left_arm", "right_arm"],
            "grasps": [{"side": "left", "grasp_type": "power", "closure": 0.0}],
            "latency_ms": 7.5,
            "message": "status-token-42",
        }
    )
    waited = headset.cmd(cmd="wait_status", key="message", equals="status-token-42")
    status_ms = (time.perf_counter() - t_set) * 1e3
    report = headset.cmd(cmd="report")
    hud = "\n".join(report["hud"])
    assert "ENABLED" in hud and "left_arm, right_arm" in hud and "L power" in hud
    assert "latency 7.5 ms" in hud and "status-token-42" in hud
    assert report["errors"] == 0 and webxr.status()["rejected"] == {}
    assert report["skipped"] == 0
    print(
        f"\nWebXR through headless Chromium + iwer: {rate_hz:.1f} frames/s at the source "
        f"(page {report['fps']:.0f} fps), sensed->read p50 {np.median(ages_ms):.2f} ms "
        f"p99 {np.percentile(ages_ms, 99):.2f} ms, page RTT {report['rtt_ms']} ms, "
        f"status -> page {status_ms:.0f} ms (page waited {waited['waited_ms']} ms)"
    )


def test_page_without_the_token_is_refused_and_cannot_take_over(
    webxr: WebXRSource, headset: EmulatedHeadset
) -> None:
    """The page opened at the bare address (no ``#token=``) or with a stale token is refused,
    says why, offers no takeover button, and its takeover request is refused too."""
    session = webxr.status()["session"]
    bare = headset.cmd(cmd="open_page", url=webxr.url, timeout_s=30.0)
    assert not bare["connected"] and bare["refused_code"] == "token_missing"
    assert "no session token" in bare["refused"] and "REFUSED" in bare["dom_status"]
    assert not bare["takeover_visible"]
    stale = headset.cmd(cmd="open_page", url=webxr.url + "#token=" + "x" * 22, timeout_s=30.0)
    assert stale["refused_code"] == "token_wrong" and not stale["takeover_visible"]

    headset.cmd(cmd="reconnect", page=stale["page"], takeover=True)  # what the button would do
    again = headset.cmd(cmd="wait_link", page=stale["page"], key="refused", truthy=True, **LONG)
    assert again["state"]["refusedCode"] == "token_wrong"
    assert "takeover refused" in again["state"]["refused"]
    st = webxr.status()
    assert st["refused_token"] == 2 and st["refused_takeovers"] == 1
    assert st["takeovers"] == 0 and st["session"] == session
    assert headset.cmd(cmd="report", page=0)["connected"]
    wait_sample(webxr, lambda s: "head" in s.poses)  # the operator's page still streams


def test_second_page_is_refused_until_it_explicitly_takes_over(
    webxr: WebXRSource, headset: EmulatedHeadset
) -> None:
    """Another page opened at the operator URL (the token in its fragment): refused while the
    first page owns the session, then takes over with the token read from its own URL."""
    refused_before = webxr.status()["refused"]
    second = headset.cmd(cmd="open_page", timeout_s=30.0)  # another tab/headset, same URL
    assert not second["connected"] and second["refused_code"] == "owned"
    assert "another operator page" in second["refused"]
    assert "REFUSED" in second["dom_status"] and second["takeover_visible"]
    st = webxr.status()
    assert st["refused"] == refused_before + 1 and st["takeovers"] == 0
    wait_sample(webxr, lambda s: "head" in s.poses)  # the first page still streams

    n = second["page"]
    headset.cmd(cmd="click", page=n, selector="#takeover")  # the explicit request
    old = headset.cmd(cmd="wait_link", page=0, key="takenOverBy", truthy=True, **LONG)
    new = headset.cmd(cmd="wait_link", page=n, key="connected", truthy=True, **LONG)
    assert "TAKEN OVER" in old["dom_status"]
    assert new["state"]["session"] != old["state"]["session"]
    st = webxr.status()
    assert st["takeovers"] == 1 and st["session"] == new["state"]["session"]


# --------------------------------------------------------------------------- 2. whole stack

ROBOT_RIGHT_ARM = [
    "right_shoulder_pitch",
    "right_shoulder_roll",
    "right_shoulder_yaw",
    "right_elbow",
    "right_wrist_roll",
    "right_wrist_pitch",
]


def test_whole_stack_emulated_controllers_drive_the_simulated_robot(
    tmp_path: Path, headset_factory: Any
) -> None:
    from netutil import loopback_router
    from stackutil import CLI, interrupt_and_wait, observe, spawn

    from astro_teleop.services.tracker_gateway.config import GatewayConfig
    from astro_teleop.services.tracker_gateway.gateway import TrackerGateway

    with loopback_router() as (_router, endpoint):
        common = ["--mode", "peer", "--connect", endpoint, "--log-level", "WARNING"]
        procs = {name: spawn([*CLI, name, *common]) for name in ("ik", "bridge")}
        src = WebXRSource(WebXRConfig(host="127.0.0.1", port=0))
        cfg = from_mapping(
            GatewayConfig,
            {
                "zenoh": {"mode": "peer", "connect": [endpoint]},
                "source": {"type": "webxr"},
                "calibration": {
                    "file": str(tmp_path / "calibration.json"),
                    "load_on_start": False,
                    "save": False,
                },
            },
        )
        gateway = TrackerGateway(cfg, source=src)
        stop = threading.Event()
        gw_thread = threading.Thread(target=gateway.run, args=(stop,), daemon=True)

        captured: dict[int, str] = {}

        def stop_proc(proc: subprocess.Popen[str]) -> str:
            """SIGINT a running process; its output (captured once)."""
            if proc.pid not in captured:
                if proc.poll() is None:
                    captured[proc.pid] = interrupt_and_wait(proc, 10.0)[1]
                else:
                    captured[proc.pid] = proc.communicate()[0]
            return captured[proc.pid]

        try:
            gw_thread.start()
            assert gateway.ready.wait(10.0), "gateway did not start"
            with observe(endpoint) as obs:

                def stack_up() -> bool:
                    dead = {n: p.poll() for n, p in procs.items() if p.poll() is not None}
                    if dead:
                        out = {n: stop_proc(procs[n])[-2500:] for n in dead}
                        raise AssertionError(f"stack process exited {dead}: {out}")
                    return {"ik", "bridge", "gateway"} <= obs.alive

                t0 = time.perf_counter()
                assert obs.wait(stack_up, 60.0), f"stack not alive: {obs.alive}"
                t_alive = time.perf_counter()
                headset = headset_factory(src.operator_url)
                t_page = time.perf_counter()
                _drive_whole_stack(headset, obs)
                print(
                    f"stack alive after {t_alive - t0:.1f} s, page in VR after "
                    f"{t_page - t_alive:.1f} s, scenario {time.perf_counter() - t_page:.1f} s"
                )
        finally:
            stop.set()
            gw_thread.join(5.0)
            outputs = {n: stop_proc(p) for n, p in procs.items()}
        assert not gw_thread.is_alive()
        for name, p in procs.items():
            assert p.returncode == 0, f"{name} exited {p.returncode}:\n{outputs[name][-2000:]}"


def _why_still(obs: Any) -> str:
    """What the stack said while the arm did not move: the latest frame's ages and operator
    state, the IK's and the gateway's diagnostics."""
    rec = obs.trackers.latest()
    frame = "no tracker frame"
    if rec is not None:
        f = rec.msg
        age_ms = (rec.received_ns - min(tp.sensed_ns for tp in f.trackers if tp.valid)) / 1e6
        frame = (
            f"frame seq {f.header.seq}: sensed {age_ms:.0f} ms before it arrived, trackers "
            f"{[tp.name for tp in f.trackers if tp.valid]}, operator {f.operator}"
        )
    diags = {
        name: (d.status, d.counters, {k: v for k, v in d.values.items() if "pair:" not in k})
        for name, d in obs.diagnostics.items()
        if name in ("ik", "gateway")
    }
    return f"{frame}; diagnostics {diags}"


def _drive_whole_stack(headset: EmulatedHeadset, obs: Any) -> None:
    def op() -> Any:
        rec = obs.trackers.latest()
        return None if rec is None else rec.msg.operator

    def right_arm_range(since: float) -> float:
        with obs.lock:
            states = [(s.header.stamp_ns, s) for s in obs.states if s.header.stamp_ns >= since]
        if len(states) < 10:
            return 0.0
        idx = [states[0][1].names.index(n) for n in ROBOT_RIGHT_ARM]
        q = np.array([[s.position_rad[i] for i in idx] for _, s in states])
        return float(np.max(q.max(axis=0) - q.min(axis=0)))

    def sweep_right(start: list[float], dz: float, duration_s: float = 0.5) -> None:
        steps = 10
        for k in range(1, steps + 1):
            headset.pose("right", [start[0], start[1], start[2] + dz * k / steps])
            time.sleep(duration_s / steps)

    # Neutral pose: standing 1.65 m tall, looking ahead, hands level in front of the belly.
    right = [0.22, 1.05, -0.35]
    headset.pose("head", [0.0, 1.65, 0.0])
    headset.pose("left", [-0.22, 1.05, -0.35])
    headset.pose("right", right)
    assert obs.wait(lambda: op() is not None, 10.0), "no tracker frames on Zenoh"
    assert not op().calibrated and not op().enabled

    headset.button("left", "y-button", 1)  # hold Y 1.5 s: calibrate
    assert obs.wait(lambda: op().calibrated, 4.0), "holding Y did not calibrate"
    headset.button("left", "y-button", 0)

    headset.button("left", "squeeze", 1.0)  # deadman: both grips
    headset.button("right", "squeeze", 1.0)
    assert obs.wait(lambda: op().enabled, 3.0), "squeezing both grips did not enable"
    assert "right_arm" in op().engaged_sets
    headset.cmd(cmd="wait_status", key="enabled", equals=True)  # the headset shows it
    assert obs.wait(lambda: len(obs.states) > 50 and obs.states[-1].mode == "following", 20.0), (
        f"the bridge never followed IK commands: {obs.diagnostics}"
    )

    # Move the right controller 15 cm forward (WebXR -z): the robot's right arm moves. The arm
    # follows at its acceleration limit, later on a busy machine: wait for it. With a core busy
    # the IK may stall past its re-anchor gap during the sweep and then, by design, not catch
    # up on the motion made meanwhile (once 0.049 rad came through): sweep back and forth, up
    # to three times, until the arm has moved.
    moved = 0.0
    for sweep in range(3):
        dz = -0.15 if sweep % 2 == 0 else 0.15
        t = time.time_ns()
        sweep_right(right, dz)
        right = [right[0], right[1], right[2] + dz]
        obs.wait(lambda since=t: right_arm_range(since) > 0.1, 6.0)
        time.sleep(0.3)
        moved = right_arm_range(t)
        if moved > 0.05:
            break
    assert moved > 0.05, f"right arm moved only {moved:.3f} rad; {_why_still(obs)}"

    # Hold A (clutch right arm) and bring the controller back: the arm holds.
    headset.button("right", "a-button", 1)
    assert obs.wait(lambda: "right_arm" not in op().engaged_sets, 2.0), "A did not clutch"
    time.sleep(0.3)
    t = time.time_ns()
    sweep_right(right, +0.15)
    time.sleep(0.3)
    clutched = right_arm_range(t)
    assert clutched < 0.25 * moved, f"clutched arm moved {clutched:.3f} rad (free: {moved:.3f})"
    right = [right[0], right[1], right[2] + 0.15]
    headset.button("right", "a-button", 0)
    assert obs.wait(lambda: "right_arm" in op().engaged_sets, 2.0), "releasing A did not re-engage"

    # Let go of the grips: disabled, the robot holds while the controller moves.
    headset.button("left", "squeeze", 0.0)
    headset.button("right", "squeeze", 0.0)
    assert obs.wait(lambda: not op().enabled, 2.0), "releasing the grips did not disable"
    headset.cmd(cmd="wait_status", key="enabled", equals=False)
    time.sleep(0.3)
    t = time.time_ns()
    sweep_right(right, -0.15)
    time.sleep(0.3)
    disabled = right_arm_range(t)
    assert disabled < 0.25 * moved, f"disabled robot moved {disabled:.3f} rad"
    e2e = [s.end_to_end_latency_ms for s in obs.states[-300:] if s.end_to_end_latency_ms > 0]
    print(
        f"\nwhole stack via WebXR: right arm moved {moved:.3f} rad free, {clutched:.3f} clutched, "
        f"{disabled:.3f} disabled; end-to-end (page sensed -> robot applied) "
        f"p50 {np.median(e2e):.1f} ms"
    )
