"""The robot relayed to the WebXR page, without a browser: geometry, forward kinematics,
near-contact selection, camera frames, the binary protocol over a real WebSocket (rates,
newest wins) and the whole relay through the gateway's Zenoh subscriptions on loopback."""

from __future__ import annotations

import asyncio
import io
import json
import threading
import time
from collections.abc import Iterator
from typing import Any

import msgpack
import numpy as np
import pinocchio as pin
import pytest
from websockets.asyncio.client import ClientConnection, connect
from websockets.typing import Origin

from astro_teleop.common.config import ConfigError, from_mapping
from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import (
    SCHEMA_VERSION,
    CameraFrame,
    DropCounter,
    Header,
    IkPreview,
    JointState,
    PairDistance,
    Pose,
    SequenceCounter,
    TaskTarget,
    encode,
    now_ns,
)
from astro_teleop.common.robot_model import RobotModel, builtin_robot_config, load_robot
from astro_teleop.common.runtime import Inbox
from astro_teleop.services.mr_preview.shapes import KINDS, ShapeLayer, rotations_to_wxyz
from astro_teleop.services.tracker_gateway.config import GatewayConfig, HeadsetViewConfig
from astro_teleop.services.tracker_gateway.headset_view import (
    HeadsetFeed,
    HeadsetScene,
    check_camera_frame,
)
from astro_teleop.services.tracker_gateway.input_mapping import InputMapper, load_layouts
from astro_teleop.services.tracker_gateway.operator import OperatorLogic
from astro_teleop.services.tracker_gateway.sources.webxr import WebXRConfig, WebXRSource
from astro_teleop.services.tracker_gateway.sources.webxr_protocol import (
    Display,
    ProtocolError,
    parse_frame,
)

TOKEN = "pytest-session-token-0123456789"


@pytest.fixture(scope="module")
def astro() -> RobotModel:
    return load_robot(builtin_robot_config("astro"))


@pytest.fixture(scope="module")
def scene(astro: RobotModel) -> HeadsetScene:
    return HeadsetScene(astro, HeadsetViewConfig())


def joint_state(names: list[str], q: np.ndarray, seq: int, source: str = "bridge/0") -> bytes:
    return encode(
        JointState(
            header=Header(seq=seq, stamp_ns=now_ns(), origin_ns=now_ns(), source=source, run_id=1),
            names=names,
            position_rad=[float(v) for v in q],
            velocity_rad_s=[0.0] * len(q),
            mode="following",
        )
    )


def ik_preview(
    names: list[str], q: np.ndarray, seq: int, pairs: list[PairDistance] | None = None
) -> bytes:
    target = TaskTarget(task="right_hand", pose=Pose([0.3, -0.2, 0.1], [0.0, 0.0, 0.0, 1.0]))
    return encode(
        IkPreview(
            header=Header(seq=seq, stamp_ns=now_ns(), origin_ns=now_ns(), source="ik/0", run_id=2),
            names=names,
            position_rad=[float(v) for v in q],
            targets=[target],
            near_pairs=pairs or [],
        )
    )


def jpeg(rgb: tuple[int, int, int], w: int = 64, h: int = 48) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (w, h), rgb).save(buf, "JPEG", quality=90)
    return buf.getvalue()


def camera_payload(seq: int, name: str = "head", data: bytes | None = None, **over: Any) -> bytes:
    """A ``camera_frame`` message as the bridge's camera publisher puts it; ``over`` replaces
    fields of the wire map (to make bad ones)."""
    t = now_ns()
    msg = CameraFrame(
        header=Header(seq=seq, stamp_ns=t, origin_ns=t, source="bridge/0", run_id=7),
        name=name,
        width=64,
        height=48,
        data=data if data is not None else jpeg((255, 0, 255)),
    )
    body = msgpack.unpackb(encode(msg), raw=False)
    body.update(over)
    return msgpack.packb(body, use_bin_type=True)


def feed_for(scene: HeadsetScene, cameras: tuple[str, ...] = ("head",)) -> HeadsetFeed:
    drops = DropCounter()
    return HeadsetFeed(
        scene,
        Inbox(JointState, drops, validate=scene.check_joint_state),
        Inbox(IkPreview, drops, validate=scene.check_ik_preview),
        {n: Inbox(CameraFrame, drops, validate=check_camera_frame(n)) for n in cameras},
    )


def f32(b: bytes, cols: int) -> np.ndarray:
    return np.frombuffer(b, "<f4").reshape(-1, cols)


# --------------------------------------------------------------------------- geometry, FK


def test_geometry_frame_lists_every_shape_of_the_layer(scene: HeadsetScene) -> None:
    geo = msgpack.unpackb(scene.geometry_frame(), raw=False)
    layer: ShapeLayer = scene.layer
    assert geo["v"] == 1 and geo["type"] == "robot_geometry" and geo["robot"] == "astro"
    assert geo["geometry"] == "visual" and geo["eye_frame"] == "head_camera"
    assert geo["base_height_m"] == pytest.approx(0.70)
    assert geo["names"] == layer.names and geo["links"] == layer.links
    total = 0
    for k in KINDS:
        spec, inst = geo["kinds"][k], layer.instances[k]
        assert spec["count"] == len(inst)
        np.testing.assert_array_equal(np.frombuffer(spec["geom"], "<u2"), inst.geom)
        np.testing.assert_allclose(f32(spec["scale"], 3), inst.scale, rtol=1e-6)
        np.testing.assert_array_equal(np.frombuffer(spec["rgb"], np.uint8).reshape(-1, 3), inst.rgb)
        unit = geo["units"][k]
        faces = np.frombuffer(unit["faces"], "<u4").reshape(-1, 3)
        assert faces.max() < len(f32(unit["vertices"], 3))
        total += len(inst)
    assert total + len(geo["meshes"]) == scene.instance_count == 45
    assert geo["style"]["ghost_rgb"] == [0, 120, 255]
    assert geo["view"]["views"] == ["third_person", "first_person"]
    assert geo["cameras"] == ["head"]


def test_heavy_visual_meshes_fall_back_to_the_collision_geometry() -> None:
    romeo = load_robot("tests/robots/romeo_upper/romeo_upper.toml")
    scene = HeadsetScene(romeo, HeadsetViewConfig(max_triangles=30_000))
    assert scene.geometry == "collision"
    tris = sum(len(m.faces) for m in scene.layer.meshes)
    assert 0 < tris <= 30_000, tris
    visual = HeadsetScene(romeo, HeadsetViewConfig(geometry="visual"))
    assert sum(len(m.faces) for m in visual.layer.meshes) > 30_000


def test_robot_frame_is_forward_kinematics_of_each_copy(
    astro: RobotModel, scene: HeadsetScene
) -> None:
    """Every shape's pose in the frame equals the geometry placement from Pinocchio times its
    fixed offset, for a random configuration; ghost and solid each from their message."""
    feed = feed_for(scene)
    stream = feed.open_stream()
    assert stream.robot_frame() is None  # nothing received yet
    names = list(astro.joint_names)
    rng = np.random.default_rng(3)
    q_solid = rng.uniform(astro.q_lower, astro.q_upper)
    q_ghost = rng.uniform(astro.q_lower, astro.q_upper)
    feed.joint_state.receive(joint_state(names, q_solid, 0), now_ns())
    feed.ik_preview.receive(ik_preview(names, q_ghost, 0), now_ns())
    msg = msgpack.unpackb(stream.robot_frame(), raw=False)
    assert msg["type"] == "robot_pose" and msg["seq"] == 0
    for copy, q in (("solid", q_solid), ("ghost", q_ghost)):
        data = pin.Data(astro.model)
        gdata = pin.GeometryData(astro.visual_model)
        pin.forwardKinematics(astro.model, data, q)
        pin.updateGeometryPlacements(astro.model, data, astro.visual_model, gdata)
        want_p, want_R = [], []
        for k in KINDS:
            inst = scene.layer.instances[k]
            for g, off in zip(inst.geom, inst.offset, strict=True):
                T = gdata.oMg[int(g)].homogeneous @ off
                want_p.append(T[:3, 3])
                want_R.append(T[:3, :3])
        p = f32(msg[copy]["p"], 3)
        q_xyzw = f32(msg[copy]["q"], 4)
        np.testing.assert_allclose(p, np.array(want_p), atol=1e-5)
        wxyz = rotations_to_wxyz(np.array(want_R))
        got = np.concatenate([q_xyzw[:, 3:], q_xyzw[:, :3]], axis=1)
        # q and -q are the same rotation
        dots = np.abs(np.sum(got * wxyz, axis=1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-5)
    eye = astro.model.getFrameId("head_camera")
    data = pin.Data(astro.model)
    pin.framesForwardKinematics(astro.model, data, q_solid)
    np.testing.assert_allclose(msg["solid"]["eye_p"], data.oMf[eye].translation, atol=1e-9)
    assert msg["ghost"]["targets"][0]["task"] == "right_hand"
    # Unchanged copies are left out; nothing new: no frame.
    assert stream.robot_frame() is None
    feed.joint_state.receive(joint_state(names, q_ghost, 1), now_ns())
    again = msgpack.unpackb(stream.robot_frame(), raw=False)
    assert "solid" in again and "ghost" not in again and again["seq"] == 1
    np.testing.assert_allclose(f32(again["solid"]["p"], 3), f32(msg["ghost"]["p"], 3), atol=1e-6)


def test_near_pairs_highlight_the_drawn_geometry_of_their_links(
    astro: RobotModel, scene: HeadsetScene
) -> None:
    coll = ShapeLayer(astro.model, astro.collision_model)
    hand = next(n for n in coll.names if n.startswith("right_hand"))
    torso = next(n for n in coll.names if n.startswith("torso"))
    elbow = next(n for n in coll.names if n.startswith("left_forearm"))
    pairs = [PairDistance(hand, torso, 0.01), PairDistance(elbow, torso, 0.2)]  # one near
    names = list(astro.joint_names)
    feed = feed_for(scene)
    stream = feed.open_stream()
    feed.ik_preview.receive(ik_preview(names, astro.q_neutral, 0, pairs), now_ns())
    msg = msgpack.unpackb(stream.robot_frame(), raw=False)
    near = set(np.frombuffer(msg["ghost"]["near"], "<u2").tolist())
    links = {scene.layer.links[g] for g in near}
    assert links == {"right_hand", "torso_link"}, links
    want = {i for i, link in enumerate(scene.layer.links) if link in links}
    assert near == want
    assert msg["ghost"]["near_pairs"] == [[hand, torso, 0.01]]


def test_unknown_joints_are_dropped_and_counted(astro: RobotModel, scene: HeadsetScene) -> None:
    feed = feed_for(scene)
    names = [*astro.joint_names[:-1], "no_such_joint"]
    assert feed.joint_state.receive(joint_state(names, astro.q_neutral, 0), now_ns()) is None
    assert feed.joint_state.drops.counters()["dropped_invalid_joint_state"] == 1
    assert feed.open_stream().robot_frame() is None


# --------------------------------------------------------------------------- cameras


def test_camera_frames_decode_to_the_spec_and_bad_ones_are_counted(scene: HeadsetScene) -> None:
    feed = feed_for(scene)
    inbox = feed.cameras["head"]
    rec = inbox.receive(camera_payload(0), now_ns())
    assert rec is not None and rec.msg.name == "head" and rec.msg.data[:2] == b"\xff\xd8"
    bad = [
        camera_payload(2, encoding="png"),
        camera_payload(3, width=0),
        camera_payload(4, data=b"not a jpeg"),
        camera_payload(5, extra=1),
        msgpack.packb({"type": "camera_frame", "schema": SCHEMA_VERSION}),
        b"\x00garbage",
    ]
    for payload in bad:
        assert inbox.receive(payload, now_ns()) is None
    assert inbox.receive(camera_payload(1, name="left"), now_ns()) is None  # not this key's
    counters = feed.cameras["head"].drops.counters()
    assert counters.get("dropped_malformed_camera_frame", 0) == 6, counters
    assert counters.get("dropped_invalid_camera_frame", 0) == 1, counters
    assert inbox.latest() is rec
    # The relayed frame carries the image bytes unchanged.
    (frame,) = feed.open_stream().camera_frames()
    msg = msgpack.unpackb(frame, raw=False)
    assert msg["type"] == "camera_frame" and msg["data"] == rec.msg.data
    assert (msg["width"], msg["height"], msg["encoding"], msg["seq"]) == (64, 48, "jpeg", 0)


def test_camera_names_must_be_key_segments() -> None:
    with pytest.raises(ConfigError, match="cameras"):
        HeadsetViewConfig(cameras=["head/left"])


# --------------------------------------------------------------------------- protocol, config


def test_display_frame_is_validated() -> None:
    frame = parse_frame(json.dumps({"v": 1, "type": "display", "rate_hz": 72.0}), 1024)
    assert isinstance(frame, Display) and frame.rate_hz == 72.0
    for bad in (0.5, 5000, "72", None):
        with pytest.raises(ProtocolError) as err:
            parse_frame(json.dumps({"v": 1, "type": "display", "rate_hz": bad}), 1024)
        assert err.value.code == "invalid"
    with pytest.raises(ProtocolError):
        parse_frame(json.dumps({"v": 1, "type": "display", "rate_hz": 72, "x": 1}), 1024)


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"ghost_opacity": 1.5}, "ghost_opacity"),
        ({"ghost_rgb": [0, 0]}, "ghost_rgb"),
        ({"geometry": "meshes"}, "geometry"),
        ({"initial_view": "top"}, "initial_view"),
        ({"default_rate_hz": 200.0}, "default_rate_hz"),
        ({"camera_rate_hz": 0.0}, "camera_rate_hz"),
    ],
)
def test_bad_headset_view_config_names_the_key(data: dict[str, Any], key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        from_mapping(GatewayConfig, {"headset_view": data})


def test_cycle_view_is_bound_in_every_layout_and_counted() -> None:
    layouts = load_layouts()
    for name, layout in layouts.items():
        assert "cycle_view" in layout.actions, name
    from helpers_gateway import controllers

    mapper = InputMapper(layouts["quest_touch"], debounce_s=0.0)
    logic = OperatorLogic(["power"])
    for t, y in enumerate([0.0, 1.0, 1.0, 0.0, 0.9, 0.5, 0.0]):
        ctrl = controllers("quest_touch", left={"axes": {"thumbstick_y": y}})
        logic.update(mapper.update(ctrl, t * 0.1))
    assert logic.view_cycles == 2  # two flicks forward; holding it is one


# --------------------------------------------------------------------------- WebSocket


@pytest.fixture
def source_with_feed(scene: HeadsetScene) -> Iterator[tuple[WebXRSource, HeadsetFeed]]:
    feed = feed_for(scene)
    src = WebXRSource(WebXRConfig(host="127.0.0.1", port=0, token=TOKEN))
    src.attach_view(feed)
    with src:
        yield src, feed


def ws_connect(src: WebXRSource) -> connect:
    return connect(
        f"ws://127.0.0.1:{src.port}/ws",
        origin=Origin(f"http://127.0.0.1:{src.port}"),
        max_size=None,
    )


async def hello(ws: ClientConnection) -> None:
    await ws.send(json.dumps({"v": 1, "type": "hello", "client": "pytest", "token": TOKEN}))


async def collect(ws: ClientConnection, duration_s: float) -> list[tuple[float, Any]]:
    """Every frame received for ``duration_s``: (arrival, decoded), JSON or msgpack."""
    out: list[tuple[float, Any]] = []
    deadline = time.monotonic() + duration_s
    while (left := deadline - time.monotonic()) > 0:
        try:
            data = await asyncio.wait_for(ws.recv(), left)
        except TimeoutError:
            break
        msg = json.loads(data) if isinstance(data, str) else msgpack.unpackb(data, raw=False)
        out.append((time.monotonic(), msg))
    return out


class Publisher(threading.Thread):
    """Feeds an inbox at ``rate_hz`` from its own thread, as Zenoh's callbacks would."""

    def __init__(self, push: Any, rate_hz: float) -> None:
        super().__init__(daemon=True)
        self.push, self.period_s = push, 1.0 / rate_hz
        self.stop = threading.Event()
        self.n = 0

    def run(self) -> None:
        t = time.perf_counter()
        while not self.stop.is_set():
            self.push(self.n)
            self.n += 1
            t += self.period_s
            self.stop.wait(max(0.0, t - time.perf_counter()))


def test_robot_at_the_reported_rate_newest_wins_cameras_capped(
    astro: RobotModel, source_with_feed: tuple[WebXRSource, HeadsetFeed]
) -> None:
    """joint_state at 500 Hz and camera images at 100 Hz reach a page that reports 20 Hz as
    ~20 robot frames/s (the latest state each time) and at most 30 images/s (the newest)."""
    src, feed = source_with_feed
    names = list(astro.joint_names)
    q = np.asarray(astro.q_neutral, dtype=float)

    def push_state(n: int) -> None:
        qn = q.copy()
        qn[0] = 1e-4 * n
        feed.joint_state.receive(joint_state(names, qn, n), now_ns())

    images = [jpeg((255, 0, 0)), jpeg((0, 255, 0))]
    state = Publisher(push_state, 500.0)
    cams = Publisher(
        lambda n: feed.cameras["head"].receive(camera_payload(n, data=images[n % 2]), now_ns()),
        100.0,
    )

    async def run() -> tuple[list[tuple[float, Any]], list[tuple[float, Any]]]:
        async with ws_connect(src) as ws:
            await hello(ws)
            first = await collect(ws, 0.3)
            await ws.send(json.dumps({"v": 1, "type": "display", "rate_hz": 20}))
            await asyncio.sleep(0.2)
            state.start()
            cams.start()
            frames = await collect(ws, 2.0)
            state.stop.set()
            cams.stop.set()
            status.update(src.status())
            return first, frames

    status: dict[str, Any] = {}
    first, frames = asyncio.run(run())
    kinds = [m["type"] for _, m in first]
    assert kinds[:3] == ["welcome", "status", "robot_geometry"], kinds
    poses = [(t, m) for t, m in frames if m["type"] == "robot_pose"]
    images_rx = [(t, m) for t, m in frames if m["type"] == "camera_frame"]
    span = frames[-1][0] - frames[0][0]
    rate = (len(poses) - 1) / (poses[-1][0] - poses[0][0])
    assert 15.0 <= rate <= 21.0, f"robot frames at {rate:.1f} Hz for a 20 Hz display"
    assert all("solid" in m and "ghost" not in m for _, m in poses)
    seqs = [m["seq"] for _, m in poses]
    assert seqs == sorted(seqs)
    assert state.n > 500  # 500 Hz in, the display's rate out: the rest was superseded
    cam_rate = len(images_rx) / span
    assert len(images_rx) >= 10 and cam_rate <= 31.0, f"{len(images_rx)} images in {span:.2f} s"
    cam_seqs = [m["seq"] for _, m in images_rx]
    assert cam_seqs == sorted(cam_seqs) and len(set(cam_seqs)) == len(cam_seqs)
    assert max(np.diff(cam_seqs)) >= 2  # images published in between were skipped
    assert status["view_rate_hz"] == 20.0 and status["view_errors"] == 0
    print(
        f"\nrelay: robot {rate:.1f} Hz for a 20 Hz display ({state.n} joint states at 500 Hz), "
        f"camera {cam_rate:.1f} images/s of {cams.n} at 100 Hz"
    )


def test_newest_state_is_what_the_page_gets(
    astro: RobotModel, source_with_feed: tuple[WebXRSource, HeadsetFeed]
) -> None:
    src, feed = source_with_feed
    names = list(astro.joint_names)
    q = np.asarray(astro.q_neutral, dtype=float)

    elbow = names.index("right_elbow")
    burst = []
    for n in range(50):
        qn = q.copy()
        qn[elbow] = -0.02 * n
        burst.append(joint_state(names, qn, n))

    async def run() -> list[Any]:
        async with ws_connect(src) as ws:
            await hello(ws)
            await ws.send(json.dumps({"v": 1, "type": "display", "rate_hz": 2}))
            await collect(ws, 0.7)  # welcome, status, geometry; the 2 Hz schedule starts
            for payload in burst:  # 50 states between two ticks 0.5 s apart
                feed.joint_state.receive(payload, now_ns())
            return [m for _, m in await collect(ws, 1.2) if m["type"] == "robot_pose"]

    poses = asyncio.run(run())
    assert 1 <= len(poses) <= 2, [p["seq"] for p in poses]  # not 50: newest wins
    stream = feed_for(feed.scene).open_stream()
    stream.feed.joint_state.receive(burst[-1], now_ns())
    want = msgpack.unpackb(stream.robot_frame(), raw=False)
    assert poses[-1]["solid"]["p"] == want["solid"]["p"]
    assert poses[-1]["solid"]["stamp_ns"] == msgpack.unpackb(burst[-1])["header"]["stamp_ns"]


def test_vendored_modules_are_served_and_nothing_else(
    source_with_feed: tuple[WebXRSource, HeadsetFeed],
) -> None:
    import urllib.error
    import urllib.request

    src, _ = source_with_feed
    base = f"http://127.0.0.1:{src.port}"
    for path in ("/vendor/three/build/three.module.js", "/vendor/msgpack/dist.esm/index.mjs"):
        with urllib.request.urlopen(base + path) as r:
            assert r.headers["Content-Type"].startswith("text/javascript"), path
            assert len(r.read()) > 1000
    with urllib.request.urlopen(base + "/") as r:
        page = r.read().decode()
    assert '"three": "/vendor/three/build/three.module.js"' in page  # the import map
    for path in (
        "/vendor/three/.integrity",
        "/vendor/three/../msgpack-3.1.3/LICENSE",
        "/vendor/three/build/three.cjs",
        "/vendor/nope/x.js",
        "/vendor/",
    ):
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(base + path)
        assert err.value.code == 404, path
        err.value.close()


# --------------------------------------------------------------------------- through Zenoh


def test_gateway_relays_its_subscriptions_to_the_page(astro: RobotModel, tmp_path: Any) -> None:
    """The real gateway (WebXR source) over a loopback router: joint_state, ik/preview and
    camera/head put by other sessions reach the page as robot_pose and camera_frame frames,
    and the operator feedback carries the view count."""
    from netutil import loopback_router, peer_config

    from astro_teleop.common.zenoh_session import open_session
    from astro_teleop.services.tracker_gateway.gateway import TrackerGateway

    names = list(astro.joint_names)
    with loopback_router() as (_router, endpoint):
        src = WebXRSource(WebXRConfig(host="127.0.0.1", port=0, token=TOKEN))
        cfg = from_mapping(
            GatewayConfig,
            {
                "zenoh": {"mode": "peer", "connect": [endpoint]},
                "source": {"type": "webxr"},
                "calibration": {"file": str(tmp_path / "c.json"), "load_on_start": False},
            },
        )
        gateway = TrackerGateway(cfg, source=src)
        stop = threading.Event()
        thread = threading.Thread(target=gateway.run, args=(stop,), daemon=True)
        thread.start()
        try:
            assert gateway.ready.wait(20.0)
            keys = Keys()
            with open_session(peer_config(endpoint)) as session:
                pubs = {
                    k: session.declare_publisher(k)
                    for k in (keys.joint_state, keys.ik_preview, keys.camera("head"))
                }
                bridge, ik = SequenceCounter("bridge/0"), SequenceCounter("ik/0")

                async def run() -> list[Any]:
                    async with ws_connect(src) as ws:
                        await hello(ws)
                        got: list[Any] = []
                        deadline = time.monotonic() + 15.0
                        n = 0
                        while time.monotonic() < deadline:
                            pubs[keys.joint_state].put(
                                encode(
                                    JointState(
                                        header=bridge.next(),
                                        names=names,
                                        position_rad=list(astro.q_neutral),
                                        velocity_rad_s=[0.0] * len(names),
                                    )
                                )
                            )
                            pubs[keys.ik_preview].put(
                                encode(
                                    IkPreview(
                                        header=ik.next(),
                                        names=names,
                                        position_rad=list(astro.q_neutral),
                                    )
                                )
                            )
                            pubs[keys.camera("head")].put(camera_payload(n))
                            n += 1
                            got += [m for _, m in await collect(ws, 0.1)]
                            types = {m["type"] for m in got}
                            solid = any("solid" in m for m in got if m["type"] == "robot_pose")
                            ghost = any("ghost" in m for m in got if m["type"] == "robot_pose")
                            if {"robot_geometry", "camera_frame"} <= types and solid and ghost:
                                break
                        return got

                got = asyncio.run(run())
        finally:
            stop.set()
            thread.join(10.0)
    types = [m["type"] for m in got]
    assert "robot_geometry" in types and "camera_frame" in types, types
    poses = [m for m in got if m["type"] == "robot_pose"]
    assert any("solid" in m for m in poses) and any("ghost" in m for m in poses)
    status = [m for m in got if m["type"] == "status" and m["gateway"]]
    assert status and status[-1]["gateway"]["view_cycle"] == 0
    assert "heading_rad" in status[-1]["gateway"]
    assert gateway.feed is not None and gateway.feed.status()["view_camera_frame"] >= 1


def test_a_page_that_stops_acknowledging_gets_no_backlog(
    astro: RobotModel, source_with_feed: tuple[WebXRSource, HeadsetFeed]
) -> None:
    """Once a page acknowledges binary frames (``view_rx`` in its pose frames), at most 3 are
    ever unacknowledged: a page that stalls (stops acknowledging) gets no backlog, and when it
    catches up the next frame is the newest state."""
    src, feed = source_with_feed
    names = list(astro.joint_names)
    q = np.asarray(astro.q_neutral, dtype=float)
    elbow = names.index("right_elbow")

    def push_state(n: int) -> None:
        qn = q.copy()
        qn[elbow] = -1e-3 * n
        feed.joint_state.receive(joint_state(names, qn, n), now_ns())

    state = Publisher(push_state, 500.0)

    def pose(seq: int, view_rx: int) -> str:
        t = time.time() * 1e3
        frame = {"v": 1, "type": "pose", "seq": seq, "t_ms": t, "sent_ms": t, "poses": {}}
        return json.dumps({**frame, "view_rx": view_rx})

    async def run() -> tuple[int, int, Any]:
        async with ws_connect(src) as ws:
            await hello(ws)
            first = await collect(ws, 0.3)
            rx = sum(m["type"] == "robot_geometry" for _, m in first)
            await ws.send(pose(0, rx))  # the page acknowledges the geometry, then stalls
            state.start()
            stalled = [m for _, m in await collect(ws, 1.0) if m["type"] == "robot_pose"]
            await ws.send(pose(1, rx + len(stalled)))  # it catches up
            resumed = [m for _, m in await collect(ws, 0.2) if m["type"] == "robot_pose"]
            state.stop.set()
            return len(stalled), len(resumed), resumed[0]

    n_stalled, n_resumed, first = asyncio.run(run())
    assert n_stalled == 3, n_stalled  # 1 s at 72 Hz would have been ~72
    assert n_resumed >= 1
    # The frame after the stall is the state of that moment (~500 states later), not the
    # next one of a backlog.
    assert first["solid"]["msg_seq"] > 300, first["solid"]["msg_seq"]
