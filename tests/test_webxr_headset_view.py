"""The robot inside the headset, checked in pixels: the real gateway (WebXR source, in this
process) on a loopback Zenoh router relays what this test publishes as the bridge and the IK
server (``joint_state``, ``ik/preview``, ``camera/head``) to the operator page in headless
Chromium under Meta's emulator (iwer, an emulated Quest 3), and the test reads the page's XR
framebuffer back (``gl.readPixels`` right after a frame is drawn).

Pixel classes (the default colours: URDF light grey links, blue ghost at 45 % opacity):
``ghost`` = blue-dominant pixels (the ghost over anything, lit or in shade), ``bright`` =
pixels whose every channel is >= 80 (the lit grey robot, with or without the ghost over it:
the solid robot's footprint), ``pure`` = bright and grey (the solid robot with nothing over
it).

Skipped, like tests/test_webxr_browser.py, when Chromium or the npm tools are missing.
"""

from __future__ import annotations

import base64
import io
import math
import os
import threading
import time
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_webxr_browser import BROWSER_DIR, CHROMIUM, NODE, EmulatedHeadset

from astro_teleop.common import frame_stamp
from astro_teleop.common.config import from_mapping
from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import (
    CameraFrame,
    DropCounter,
    IkPreview,
    JointState,
    PairDistance,
    Pose,
    SequenceCounter,
    TaskTarget,
    TrackerFrame,
    encode,
    now_ns,
)
from astro_teleop.common.runtime import Inbox
from astro_teleop.services.mr_preview.robot import PreviewRobot, load_preview_robot
from astro_teleop.services.tracker_gateway.config import GatewayConfig
from astro_teleop.services.tracker_gateway.sources.webxr import WebXRConfig, WebXRSource

pytestmark = pytest.mark.skipif(
    not CHROMIUM.exists()
    or NODE is None
    or not (BROWSER_DIR / "node_modules" / "playwright-core").is_dir()
    or not (BROWSER_DIR / "node_modules" / "iwer").is_dir(),
    reason="needs /usr/bin/chromium, node and `npm ci --prefix tests/browser`",
)

SCREENSHOT = Path(__file__).resolve().parents[1] / "docs" / "images" / "headset_view.png"
VIEWPORT = "800x450"
S30 = (math.sin(-math.pi / 12), math.cos(-math.pi / 12))  # half-angle of a 30 deg pitch down
HEAD_LEVEL = ([0.0, 1.6, 0.0], [0.0, 0.0, 0.0, 1.0])
HEAD_DOWN = ([0.0, 1.6, 0.0], [S30[0], 0.0, 0.0, S30[1]])
LIFT = {"right_shoulder_pitch": -1.3, "right_elbow": -0.4}
"""The ghost's / robot's right arm raised forward (offsets from neutral) [rad]."""


def jpeg(rgb: tuple[int, int, int], w: int = 320, h: int = 240, pattern: bool = False) -> bytes:
    """A JPEG of one colour, or a test pattern (colour bars and a label)."""
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (w, h), rgb)
    if pattern:
        draw = ImageDraw.Draw(img)
        bars = [(200, 200, 200), (200, 200, 0), (0, 200, 200), (0, 200, 0), (200, 0, 200)]
        for i, c in enumerate(bars):
            draw.rectangle([i * w // 5, 0, (i + 1) * w // 5, h * 2 // 3], fill=c)
        draw.text((12, h * 3 // 4), "camera/head (test pattern)", fill=(230, 230, 230))
    buf = io.BytesIO()
    img.save(buf, "JPEG", quality=92)
    return buf.getvalue()


def camera_info(rig: Rig, seq: int) -> dict[str, Any]:
    """The page's camera state once it shows frame ``seq`` of the head camera."""
    return {"name": "head", "seq": seq, "width": 320, "height": 240}


def classes(px: np.ndarray) -> dict[str, np.ndarray]:
    rgb = px[..., :3].astype(int)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    lo, hi = rgb.min(axis=-1), rgb.max(axis=-1)
    bright = lo >= 80
    return {
        "ghost": (b - r >= 30) & (b >= g),
        "bright": bright,
        "pure": bright & (hi - lo <= 24),
        "magenta": (r > 180) & (b > 180) & (g < 90),
        "green": (g > 180) & (r < 90) & (b < 90),
        "highlight": (r > 150) & (b < 70) & (r - g > 80),
    }


def centroid(mask: np.ndarray) -> tuple[float, float]:
    """(x, y) of a mask's pixels as fractions of the image's width and height (y down)."""
    ys, xs = np.nonzero(mask)
    return float(xs.mean() / mask.shape[1]), float(ys.mean() / mask.shape[0])


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max(1, (a | b).sum()))


class Rig:
    """Gateway + page + the test's own bridge and IK publishers."""

    def __init__(self, endpoint: str, robot: PreviewRobot, tmp: Path) -> None:
        from netutil import peer_config

        from astro_teleop.common.zenoh_session import open_session
        from astro_teleop.services.tracker_gateway.gateway import TrackerGateway

        self.robot = robot
        self.names = list(robot.joint_names)
        self.q0 = np.asarray(robot.q_neutral, dtype=float)
        self.src = WebXRSource(WebXRConfig(host="127.0.0.1", port=0))
        cfg = from_mapping(
            GatewayConfig,
            {
                "zenoh": {"mode": "peer", "connect": [endpoint]},
                "source": {"type": "webxr"},
                "calibration": {"file": str(tmp / "c.json"), "load_on_start": False},
            },
        )
        self.gateway = TrackerGateway(cfg, source=self.src)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.gateway.run, args=(self.stop,), daemon=True)
        self.thread.start()
        if not self.gateway.ready.wait(30.0):
            raise AssertionError("gateway did not start")
        keys = Keys()
        self.session = open_session(peer_config(endpoint))
        self._pub = {
            "js": self.session.declare_publisher(keys.joint_state),
            "ik": self.session.declare_publisher(keys.ik_preview),
            "cam": self.session.declare_publisher(keys.camera("head")),
        }
        self.trackers: Inbox[TrackerFrame] = Inbox(TrackerFrame, DropCounter())
        self._sub = self.session.declare_subscriber(keys.trackers, self.trackers.on_sample)
        self._seq = {k: SequenceCounter(s) for k, s in (("js", "bridge/0"), ("ik", "ik/0"))}
        self._cam_seq = SequenceCounter("bridge/0")
        self._lock = threading.Lock()
        self.headset = EmulatedHeadset(self.src.operator_url, "--viewport", VIEWPORT)

    def q(self, offsets: dict[str, float] | None = None) -> np.ndarray:
        q = self.q0.copy()
        for name, dq in (offsets or {}).items():
            q[self.names.index(name)] += dq
        return q

    def put_solid(self, q: np.ndarray) -> int:
        with self._lock:
            header = self._seq["js"].next()
            msg = JointState(
                header=header,
                names=self.names,
                position_rad=[float(v) for v in q],
                velocity_rad_s=[0.0] * len(q),
                mode="following",
            )
            self._pub["js"].put(encode(msg))
            return header.seq

    def put_ghost(self, q: np.ndarray, pairs: list[PairDistance] | None = None) -> int:
        with self._lock:
            header = self._seq["ik"].next()
            target = TaskTarget("right_hand", Pose([0.35, -0.2, 0.2], [0.0, 0.0, 0.0, 1.0]))
            msg = IkPreview(
                header=header,
                names=self.names,
                position_rad=[float(v) for v in q],
                targets=[target],
                near_pairs=pairs or [],
            )
            self._pub["ik"].put(encode(msg))
            return header.seq

    def put_camera(self, rgb: tuple[int, int, int], pattern: bool = False) -> int:
        t = now_ns()
        header = self._cam_seq.next()
        header.stamp_ns = header.origin_ns = t
        data = jpeg(rgb, pattern=pattern)
        msg = CameraFrame(header=header, name="head", width=320, height=240, data=data)
        self._pub["cam"].put(encode(msg))
        return header.seq

    def put_stamped_camera(self, width: int = 640, height: int = 480) -> int:
        """Publish a camera frame as the bridge does: magenta, its capture time drawn into the
        image (``common/frame_stamp``), JPEG, ``stamp_ns = origin_ns`` = the capture time."""
        from PIL import Image

        t = now_ns()
        img = np.zeros((height, width, 3), np.uint8)
        img[...] = (255, 0, 255)
        frame_stamp.encode(img, frame_stamp.stamp_ms_of(t))
        buf = io.BytesIO()
        Image.fromarray(img).save(buf, "JPEG", quality=80)
        with self._lock:
            header = self._cam_seq.next()
            header.stamp_ns = header.origin_ns = t
            msg = CameraFrame(
                header=header, name="head", width=width, height=height, data=buf.getvalue()
            )
            self._pub["cam"].put(encode(msg))
            return header.seq

    def show_camera(self, rgb: tuple[int, int, int]) -> None:
        """Publish a camera frame of one colour and wait until the page shows it."""
        seq = self.put_camera(rgb)
        info = {"name": "head", "seq": seq, "width": 320, "height": 240}
        self.headset.cmd(cmd="wait_scene", key="camera", equals=info, timeout_ms=15000)

    def show(self, q_solid: np.ndarray, q_ghost: np.ndarray, **ghost: Any) -> dict[str, Any]:
        """Publish both copies and wait until the page has applied them."""
        s, g = self.put_solid(q_solid), self.put_ghost(q_ghost, **ghost)
        reply = self.headset.cmd(cmd="wait_scene", key="solidSeq", gte=s, timeout_ms=15000)
        reply = self.headset.cmd(cmd="wait_scene", key="ghostSeq", gte=g, timeout_ms=15000)
        return reply["scene"]

    def snap(self, step: int = 1) -> np.ndarray:
        return self.snap_at(step)[1]

    def snap_at(self, step: int = 1) -> tuple[float, np.ndarray]:
        """(when the frame was drawn [s since the epoch, the page's clock: this machine's],
        its RGBA pixels)."""
        rb = self.headset.cmd(cmd="readback", step=step, timeout_s=30.0)
        px = np.frombuffer(base64.b64decode(rb["rgba"]), np.uint8)
        return rb["t_ms"] * 1e-3, px.reshape(rb["height"], rb["width"], 4)

    def frames_per_s(self, duration_s: float) -> float:
        f0, t0 = self.headset.cmd(cmd="report")["xr_frames"], time.perf_counter()
        time.sleep(duration_s)
        f1, t1 = self.headset.cmd(cmd="report")["xr_frames"], time.perf_counter()
        return (f1 - f0) / (t1 - t0)

    def cycle_view(self, want: str) -> None:
        """Flick the left stick forward (``cycle_view`` in quest_touch) until ``want``."""
        self.headset.cmd(cmd="axes", side="left", id="thumbstick", x=0.0, y=-1.0)
        self.headset.cmd(cmd="wait_scene", key="view", equals=want, timeout_ms=15000)
        self.headset.cmd(cmd="axes", side="left", id="thumbstick", x=0.0, y=0.0)

    def close(self) -> None:
        self.headset.close()
        self._sub.undeclare()
        self.session.close()
        self.stop.set()
        self.thread.join(10.0)


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    from netutil import loopback_router

    robot = load_preview_robot()
    with loopback_router() as (_router, endpoint):
        r = Rig(endpoint, robot, tmp_path_factory.mktemp("headset"))
        try:
            r.headset.cmd(cmd="wait_scene", key="hasRobot", equals=True, timeout_ms=15000)
            yield r
        finally:
            r.close()


# --------------------------------------------------------------------------- tests


def test_solid_robot_ghost_and_near_contact_are_drawn(rig: Rig, tmp_path: Path) -> None:
    """The measured robot (grey), the IK ghost (blue, its arm raised) and a near-contact pair
    (orange) all show; saves the headset view for the README; reports the frame rate with the
    robot drawn and the page's per-frame JavaScript cost."""
    hand = next(n for n in rig.gateway.feed.scene.collision.names if n.startswith("right_hand"))
    head = next(n for n in rig.gateway.feed.scene.collision.names if n.startswith("head"))
    rig.put_camera((255, 0, 255))
    scene = rig.show(rig.q0, rig.q(LIFT), pairs=[PairDistance(hand, head, 0.012)])
    assert scene["view"] == "third_person" and scene["shapes"] == 45
    assert scene["nearPairs"] == [[hand, head, 0.012]]
    rig.headset.cmd(cmd="wait_scene", key="cameraDecoded", gte=1, timeout_ms=15000)
    rig.headset.cmd(cmd="scene_debug", hud=False)
    c = classes(rig.snap())
    rig.headset.cmd(cmd="scene_debug", hud=True)
    n = {k: int(v.sum()) for k, v in c.items()}
    assert n["pure"] > 300, n  # the measured robot, nothing over it
    assert n["ghost"] > 300, n  # the IK ghost
    assert n["highlight"] > 20, n  # its hand and head near contact
    assert n["magenta"] > 100, n  # the camera panel beside the robot
    # Where the ghost's arm is raised, the measured arm is not: blue over the background.
    assert (c["ghost"] & ~c["bright"]).sum() > 100

    # The README's picture, HUD included: a step closer, a test pattern on the camera panel.
    seq = rig.put_camera((0, 0, 0), pattern=True)
    rig.headset.pose("head", [0.0, 1.55, -0.55], [math.sin(-0.08), 0.0, 0.0, math.cos(-0.08)])
    rig.headset.cmd(cmd="wait_scene", key="camera", equals=camera_info(rig, seq), timeout_ms=5000)
    px = rig.snap()
    rig.headset.pose("head", *HEAD_LEVEL)
    rig.show_camera((255, 0, 255))  # one colour again: the pattern's grey bar is robot-grey
    from PIL import Image

    # The README's copy is refreshed on request (ASTRO_TELEOP_SCREENSHOTS=1), so that a test
    # run leaves the checkout as it was.
    out = (
        SCREENSHOT
        if os.environ.get("ASTRO_TELEOP_SCREENSHOTS") == "1"
        else tmp_path / SCREENSHOT.name
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(px[..., :3]).save(out, optimize=True)

    rig.headset.cmd(cmd="scene_debug", ghost=False, solid=False)
    fps_empty = rig.frames_per_s(2.0)
    rig.headset.cmd(cmd="scene_debug", ghost=True, solid=True)
    fps_robot = rig.frames_per_s(2.0)
    cost = rig.headset.cmd(cmd="frame_cost")
    print(
        f"\nheadset view ({VIEWPORT}, SwiftShader): {fps_robot:.1f} frames/s with the robot "
        f"drawn, {fps_empty:.1f} without (the emulator's rate); page JS per frame (scene + "
        f"render call) p50 {cost['p50_ms']:.2f} ms, p99 {cost['p99_ms']:.2f} ms, mean "
        f"{cost['mean_ms']:.2f} ms over {cost['n']} frames; pixels {n}"
    )
    # Quiet, both are the emulator's ~60 frames/s; a busy core slows only the robot's drawing
    # on this software renderer. Half of it is the guard (a 320-triangle sphere with MSAA
    # drew at a quarter).
    assert fps_robot >= 0.5 * fps_empty, (fps_robot, fps_empty)
    assert cost["p50_ms"] < 8.0, cost


def test_no_z_fighting_where_ghost_and_solid_coincide(rig: Rig) -> None:
    """Ghost q == measured q: every pixel of the solid robot shows the ghost's blend over it
    (no pure grey speckle inside its footprint), the same in consecutive frames."""
    rig.show(rig.q0, rig.q0)
    rig.headset.cmd(cmd="scene_debug", hud=False, ghost=False)
    alone = classes(rig.snap(step=2))
    rig.headset.cmd(cmd="scene_debug", ghost=True)
    both = [classes(rig.snap(step=2)) for _ in range(2)]
    rig.headset.cmd(cmd="scene_debug", hud=True)
    footprint = alone["pure"]
    assert footprint.sum() > 150
    for c in both:
        speckle = int((c["pure"] & footprint).sum())
        assert speckle <= 0.02 * footprint.sum(), f"{speckle} pure solid pixels under the ghost"
        assert (c["ghost"] & footprint).sum() >= 0.95 * footprint.sum()
    flicker = int((both[0]["ghost"] ^ both[1]["ghost"]).sum())
    assert flicker <= 0.002 * footprint.sum(), f"{flicker} pixels changed between two frames"
    speckles = [int((c["pure"] & footprint).sum()) for c in both]
    print(
        f"\nz-fighting: {speckles} pure solid pixels under the ghost of {int(footprint.sum())} "
        f"in the solid robot's footprint (2 frames), {flicker} differ between the frames"
    )


def test_ghost_moves_before_the_measured_robot(rig: Rig) -> None:
    """Stand-ins for the IK server and the bridge: raising the emulated right controller makes
    the IK stand-in put the raised-arm solution at once (ik/preview), while the bridge
    stand-in's measured joint_state follows it ``delay_s`` later (a slow robot). In the page's
    pixels the ghost reaches the raised pose first, the solid robot after it, never the other
    way round (an attempt where the page drew no frame between the two is repeated)."""
    delay_s = 1.5
    q_low, q_high = rig.q0, rig.q(LIFT)
    # Reference pictures of both copies in each pose.
    ref: dict[str, dict[str, np.ndarray]] = {}
    rig.headset.cmd(cmd="scene_debug", hud=False)
    for name, q in (("low", q_low), ("high", q_high)):
        rig.show(q, q)
        ref[name] = classes(rig.snap(step=4))

    rig.show(q_low, q_low)
    low, high = [0.2, 1.0, -0.35], [0.2, 1.2, -0.35]  # the controller, then 20 cm up
    rig.headset.pose("right", low)

    def right_z() -> float | None:
        rec = rig.trackers.latest()
        poses = [t.pose for t in rec.msg.trackers if t.name == "right"] if rec else []
        return poses[0].position_m[2] if poses else None

    deadline = time.monotonic() + 10.0
    z0 = right_z()
    while time.monotonic() < deadline:  # the gateway's frames show the controller at rest
        time.sleep(0.1)
        z = right_z()
        if z is not None and z0 is not None and abs(z - z0) < 1e-4:
            break
        z0 = z
    assert z0 is not None, "no tracker frames from the gateway"
    stop = threading.Event()
    history: deque[tuple[float, np.ndarray]] = deque()

    def ik_and_bridge() -> None:
        while not stop.is_set():
            rec = rig.trackers.wait(0.05)
            rig.trackers.event.clear()
            z = right_z()
            if rec is not None and z is not None:
                q = q_high if z > z0 + 0.08 else q_low
                rig.put_ghost(q)
                history.append((time.monotonic(), q))
            while len(history) > 1 and history[1][0] <= time.monotonic() - delay_s:
                history.popleft()
            if history and history[0][0] <= time.monotonic() - delay_s:
                rig.put_solid(history[0][1])

    def classify(px: np.ndarray) -> tuple[str, str]:
        c = classes(px)
        ghost, solid = (
            "high" if iou(c[k], ref["high"][k]) > iou(c[k], ref["low"][k]) else "low"
            for k in ("ghost", "bright")
        )
        return ghost, solid

    def raise_and_watch() -> list[tuple[float, str, str]]:
        """Raise the controller; (drawn after the move [s], ghost, solid) of each frame read
        until both copies are raised."""
        seen: list[tuple[float, str, str]] = []
        t_move = time.time()
        rig.headset.pose("right", high)
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline:
            t_drawn, px = rig.snap_at(step=4)
            seen.append((t_drawn - t_move, *classify(px)))
            if seen[-1][1:] == ("high", "high"):
                break
        return seen

    worker = threading.Thread(target=ik_and_bridge, daemon=True)
    worker.start()
    attempts: list[list[tuple[float, str, str]]] = []
    try:
        for _ in range(3):
            time.sleep(0.3)
            seen = raise_and_watch()
            attempts.append(seen)
            # The solid robot never leads the ghost, in any frame.
            assert not any(g == "low" and s == "high" for _, g, s in seen), seen
            if any(g == "high" and s == "low" for _, g, s in seen):
                break  # a frame between the two: the ghost was up, the measured robot not yet
            # Both flipped between two reads (the page stalled longer than the delay): again.
            rig.headset.pose("right", low)
            wait_until = time.monotonic() + delay_s + 5.0
            while time.monotonic() < wait_until and classify(rig.snap(step=4)) != ("low", "low"):
                time.sleep(0.1)
    finally:
        stop.set()
        worker.join(2.0)
        rig.headset.pose("right", low)
        rig.headset.cmd(cmd="scene_debug", hud=True)
    seen = attempts[-1]
    assert any(g == "high" and s == "low" for _, g, s in seen), attempts
    assert seen[-1][1:] == ("high", "high"), seen
    first_ghost = next(t for t, g, _ in seen if g == "high")
    first_solid = next(t for t, _, s in seen if s == "high")
    print(
        f"\nghost raised in a frame drawn {first_ghost * 1e3:.0f} ms after the controller moved, "
        f"the measured robot {first_solid * 1e3:.0f} ms (the bridge stand-in's delay "
        f"{delay_s * 1e3:.0f} ms); {len(seen)} framebuffer reads, attempt {len(attempts)}"
    )


def test_view_switch_moves_the_camera_to_the_robots_eyes(rig: Rig) -> None:
    """cycle_view (the left stick flicked forward, bound in layouts.toml) switches third person
    -> first person -> third person; the robot and the camera image move as expected."""
    rig.show(rig.q0, rig.q0)
    rig.show_camera((255, 0, 255))
    rig.headset.cmd(cmd="scene_debug", hud=False)
    try:
        third = classes(rig.snap())
        cx, cy = centroid(third["bright"])
        ys = np.nonzero(third["bright"])[0]
        height = (ys.max() - ys.min()) / third["bright"].shape[0]
        assert abs(cx - 0.5) < 0.1 and height < 0.7, (cx, cy, height)
        panel = third["magenta"].mean()
        assert 0.0 < panel < 0.1, panel

        rig.cycle_view("first_person")
        rig.headset.pose("head", *HEAD_DOWN)  # look down at the robot's own arms
        time.sleep(0.3)
        first = classes(rig.snap())
        fx, fy = centroid(first["bright"])
        background = first["magenta"].mean()
        assert background > 0.25 and background > 3 * panel, (background, panel)
        assert fy > 0.55 and fy > cy, (fy, cy)  # the robot's own body below the eyes
        assert first["bright"].sum() > 1.5 * third["bright"].sum()  # seen from up close
        rig.headset.pose("head", *HEAD_LEVEL)
        rig.cycle_view("third_person")
        back = classes(rig.snap())
        assert np.allclose(centroid(back["bright"]), (cx, cy), atol=0.02)  # where it stood
        assert iou(back["bright"], third["bright"]) > 0.8
    finally:
        rig.headset.pose("head", *HEAD_LEVEL)
        if rig.headset.cmd(cmd="scene")["view"] != "third_person":
            rig.cycle_view("third_person")
        rig.headset.cmd(cmd="scene_debug", hud=True)
    print(
        f"\nview: third person robot centroid ({cx:.2f}, {cy:.2f}), camera panel {panel:.1%}"
        f" of the view; first person ({fx:.2f}, {fy:.2f}), camera background {background:.1%}"
    )


def test_camera_panel_shows_the_current_frame(rig: Rig) -> None:
    for rgb, mine, other in (
        ((255, 0, 255), "magenta", "green"),
        ((0, 255, 0), "green", "magenta"),
    ):
        seq = rig.put_camera(rgb)
        t0 = time.perf_counter()
        info = camera_info(rig, seq)
        rig.headset.cmd(cmd="wait_scene", key="camera", equals=info, timeout_ms=15000)
        shown_ms = (time.perf_counter() - t0) * 1e3
        c = classes(rig.snap())
        assert c[mine].sum() > 300 and c[other].sum() < 20, (rgb, c[mine].sum(), c[other].sum())
        print(f"\ncamera frame {seq} ({mine}) decoded on the page {shown_ms:.0f} ms after put")


def read_stamp(px: np.ndarray, width: int, height: int) -> int | None:
    """The capture stamp [ms mod 2^32] drawn in the camera image where the page shows it as
    the first-person background: the magenta image's extent in the view, scaled back to the
    image's size, decoded as the bridge's code is."""
    from PIL import Image

    magenta = classes(px)["magenta"]
    if magenta.sum() < 1000:
        return None
    ys, xs = np.nonzero(magenta)
    crop = px[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1, :3]
    image = np.asarray(Image.fromarray(crop).resize((width, height), Image.BILINEAR))
    return frame_stamp.decode(image)


def test_glass_to_glass_latency_read_from_the_headset_view(rig: Rig) -> None:
    """First person, camera image as the background: the test publishes 640 x 480 frames at
    30 Hz as the bridge does (its capture time drawn into the image, JPEG), reads the XR
    framebuffer back, finds the image in it and decodes the stamp: drawn-minus-captured is
    the glass-to-glass latency of the headset view (this machine's clock on both sides)."""
    rig.show(rig.q0, rig.q0)
    rig.headset.cmd(cmd="scene_debug", hud=False)
    stop = threading.Event()

    def stream() -> None:
        while not stop.wait(1.0 / 30.0):
            rig.put_stamped_camera()

    feeder = threading.Thread(target=stream, daemon=True)
    feeder.start()
    latencies: list[float] = []
    misses = 0
    try:
        rig.cycle_view("first_person")
        deadline = time.monotonic() + 20.0
        while len(latencies) < 12 and time.monotonic() < deadline:
            t_drawn, px = rig.snap_at(step=1)
            stamp = read_stamp(px, 640, 480)
            if stamp is None:
                misses += 1
                continue
            latencies.append(float(frame_stamp.age_ms(stamp, int(t_drawn * 1e9))))
    finally:
        stop.set()
        feeder.join(5.0)
        rig.cycle_view("third_person")
        rig.headset.cmd(cmd="scene_debug", hud=True)
    assert len(latencies) >= 12, f"decoded {len(latencies)} stamps, {misses} frames without one"
    lat = np.array(latencies)
    assert np.all(lat < 2000.0), lat  # a wrong decode reads as days (the stamp wraps)
    print(
        f"\nglass-to-glass (capture -> drawn in the XR framebuffer): p50 {np.median(lat):.0f} ms,"
        f" max {lat.max():.0f} ms over {lat.size} frames ({misses} frames without a stamp)"
    )


def test_the_robot_can_be_grabbed_and_placed(rig: Rig) -> None:
    """Third person, robot disabled: squeeze the left grip, move the controller 40 cm to the
    right, let go: the robot moved 40 cm right."""
    rig.show(rig.q0, rig.q0)
    rig.headset.cmd(cmd="scene_debug", hud=False)
    before_px = centroid(classes(rig.snap())["bright"])
    before = rig.headset.cmd(cmd="scene")["stage"]
    start = [-0.2, 1.1, -0.4]
    rig.headset.pose("left", start)
    time.sleep(0.1)
    rig.headset.button("left", "squeeze", 1.0)
    rig.headset.cmd(cmd="wait_scene", key="grabbing", equals="left", timeout_ms=5000)
    rig.headset.pose("left", [start[0] + 0.4, start[1], start[2]])
    time.sleep(0.3)
    rig.headset.button("left", "squeeze", 0.0)
    after = rig.headset.cmd(cmd="wait_scene", key="grabbing", equals="", timeout_ms=5000)["scene"]
    moved = np.subtract(after["stage"], before)
    np.testing.assert_allclose(moved, [0.4, 0.0, 0.0], atol=0.02)
    after_px = centroid(classes(rig.snap())["bright"])
    rig.headset.cmd(cmd="scene_debug", hud=True)
    # 40 cm sideways at the robot's 1.6 m, through the emulator's 90 deg vertical field of
    # view on an 800 x 450 display: 0.5 * (0.4 / 1.6) / (tan 45 deg * 16 / 9) of the width.
    w, h = (int(v) for v in VIEWPORT.split("x"))
    expected = 0.5 * (0.4 / 1.6) / (math.tan(math.pi / 4) * w / h)
    assert after_px[0] - before_px[0] == pytest.approx(expected, abs=0.015), (before_px, after_px)
    # Put it back for the next test.
    rig.headset.pose("left", [start[0] + 0.4, start[1], start[2]])
    rig.headset.button("left", "squeeze", 1.0)
    rig.headset.cmd(cmd="wait_scene", key="grabbing", equals="left", timeout_ms=5000)
    rig.headset.pose("left", start)
    time.sleep(0.3)
    rig.headset.button("left", "squeeze", 0.0)


def test_immersive_ar_draws_the_robot_over_the_room(rig: Rig) -> None:
    """The emulated Quest 3 offers immersive-ar: the page's Enter AR starts it and draws the
    robot over a transparent background (the room), without the floor grid. Runs last: it
    replaces the module's VR page."""
    rig.headset.close()
    rig.headset = EmulatedHeadset(rig.src.operator_url, "--viewport", VIEWPORT, "--mode", "ar")
    assert rig.headset.ready["mode"] == "immersive-ar", rig.headset.ready
    rig.headset.cmd(cmd="wait_scene", key="hasRobot", equals=True, timeout_ms=15000)
    rig.show(rig.q0, rig.q(LIFT))
    rig.headset.cmd(cmd="scene_debug", hud=False)
    px = rig.snap()
    alpha = px[..., 3]
    c = classes(px)
    assert (alpha == 0).mean() > 0.8, (alpha == 0).mean()  # the room shows through
    assert (alpha[c["pure"]] == 255).all() and c["pure"].sum() > 300
    assert c["ghost"].sum() > 300
