"""The preview end to end: real Zenoh on loopback into a running preview, a real headless
Chromium on its page, pixels read back with ``client.get_render``.

Colours are made distinct for counting: the measured robot is drawn green (``solid_rgb``), the
ghost blue, the near-contact highlight red-orange. A layer not under test is hidden with its
GUI checkbox so colours do not blend.
"""

from __future__ import annotations

import os
import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import viser
import zenoh
from helpers_browser import HeadlessChromium, chromium_path
from netutil import free_port

from astro_teleop.common.messages import (
    Header,
    IkPreview,
    JointState,
    PairDistance,
    SequenceCounter,
    TrackerFrame,
    decode,
    encode,
)
from astro_teleop.common.runtime import Publisher
from astro_teleop.common.zenoh_session import ZenohConfig, open_session
from astro_teleop.services.mr_preview.config import PreviewConfig
from astro_teleop.services.mr_preview.preview import MrPreview
from astro_teleop.services.mr_preview.viser_view import (
    THIRD_PERSON_POSITION,
    ViserView,
)

pytestmark = pytest.mark.skipif(chromium_path() is None, reason="chromium is not installed")

RENDER_H, RENDER_W = 180, 240
GREEN = (0, 200, 0)


@dataclass
class Stack:
    preview: MrPreview
    view: ViserView
    client: viser.ClientHandle
    session: zenoh.Session
    joint_state: Publisher
    ik_preview: Publisher
    seq: SequenceCounter
    camera_reports: list[tuple[float, np.ndarray, np.ndarray]]

    def q(self, **joints: float) -> np.ndarray:
        q = self.preview.robot.q_neutral.copy()
        for name, value in joints.items():
            q[self.preview.robot.joint_names.index(name)] = value
        return q

    def put_joint_state(self, q: np.ndarray) -> None:
        names = self.preview.robot.joint_names
        n0 = self.preview.joint_state.count
        self.joint_state.put(
            JointState(
                header=self.seq.next(),
                names=names,
                position_rad=[float(v) for v in q],
                velocity_rad_s=[0.0] * len(names),
                mode="following",
            )
        )
        _wait(lambda: self.preview.joint_state.count > n0, 5.0, "joint state not received")
        _wait(lambda: np.allclose(self.preview.builder.solid.q, q), 5.0, "joint state not drawn")

    def put_ik_preview(self, q: np.ndarray, pairs: list[PairDistance] | None = None) -> None:
        n0 = self.preview.ik_preview.count
        self.ik_preview.put(
            IkPreview(
                header=self.seq.next(),
                names=self.preview.robot.joint_names,
                position_rad=[float(v) for v in q],
                near_pairs=pairs or [],
            )
        )
        _wait(lambda: self.preview.ik_preview.count > n0, 5.0, "IK preview not received")

    def layers(self, solid: bool, ghost: bool) -> None:
        self.view.chk_solid.value = solid
        self.view.chk_ghost.value = ghost

    def third_person(self) -> None:
        self.view.set_view(self.client, "third_person")
        self.wait_camera(THIRD_PERSON_POSITION)

    def wait_camera(self, position: np.ndarray, after: float = 0.0) -> np.ndarray:
        """Wait until the browser reports its camera at ``position``; return its look-at."""

        def reported() -> bool:
            return any(
                t > after and np.allclose(p, position, atol=2e-3)
                for t, p, _ in list(self.camera_reports)
            )

        _wait(reported, 10.0, f"browser camera never reached {position}")
        # Position and look-at reach the browser as two updates: it may report between them
        # (new position, old look-at; seen once with a core busy). Its latest report counts.
        threading.Event().wait(0.5)
        return next(
            la
            for t, p, la in reversed(self.camera_reports)
            if t > after and np.allclose(p, position, atol=2e-3)
        )

    def render_until(
        self, count: Callable[[np.ndarray], int], ok: Callable[[int], bool], timeout_s: float = 20.0
    ) -> int:
        """Render until ``ok(count(image))`` (scene updates reach the GPU a frame later)."""
        deadline = time.monotonic() + timeout_s
        n = -1
        threading.Event().wait(0.15)  # preview render tick + viser's send window
        while time.monotonic() < deadline:
            img = self.client.get_render(RENDER_H, RENDER_W, transport_format="png", timeout=30.0)
            n = count(img)
            _dump(img, count.__name__)
            if ok(n):
                return n
            time.sleep(0.1)
        return n


def _dump(img: np.ndarray, name: str) -> None:
    """Save renders to ``$PREVIEW_TEST_RENDERS`` (when set) to look at them."""
    out = os.environ.get("PREVIEW_TEST_RENDERS")
    if out:
        import PIL.Image

        PIL.Image.fromarray(img).save(Path(out) / f"{time.time():.3f}_{name}.png")


def _wait(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    ev = threading.Event()
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(what)
        ev.wait(0.02)


def _mask(img: np.ndarray, cond: np.ndarray) -> np.ndarray:
    return cond & (img[..., 3] > 0) if img.shape[-1] == 4 else cond


def count_green(img: np.ndarray) -> int:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return int(_mask(img, (g > 90) & (g > r + 50) & (g > b + 50)).sum())


def green_top_row(img: np.ndarray) -> int:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    rows = np.flatnonzero(_mask(img, (g > 90) & (g > r + 50) & (g > b + 50)).any(axis=1))
    return int(rows[0]) if rows.size else RENDER_H


def count_blue(img: np.ndarray) -> int:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return int(_mask(img, (b > 150) & (b > r + 60) & (b > g + 20)).sum())


def count_red_orange(img: np.ndarray) -> int:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return int(_mask(img, (r > 140) & (r > g + 40) & (r > b + 80)).sum())


@pytest.fixture(scope="module")
def stack() -> Iterator[Stack]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(ZenohConfig(mode="router", connect=[], listen=[endpoint])) as _router:
        cfg = PreviewConfig(
            port=free_port(),
            solid_rgb=list(GREEN),
            environment_map="none",  # the default's image-based lighting costs ~6 s on SwiftShader
            zenoh=ZenohConfig(connect=[endpoint]),
        )
        preview = MrPreview(cfg)
        stop = threading.Event()
        runner = threading.Thread(target=preview.run, args=(stop,), name="preview")
        runner.start()
        try:
            if not preview.ready.wait(20.0) or preview.view is None or preview.server is None:
                raise AssertionError("preview did not start")
            with (
                open_session(ZenohConfig(connect=[endpoint])) as session,
                HeadlessChromium(preview.url, width=480, height=360) as browser,
            ):
                server = preview.server
                try:
                    _wait(lambda: bool(server.get_clients()), 30.0, "the page never connected")
                except AssertionError:
                    raise AssertionError(browser.log_tail()) from None
                client = next(iter(server.get_clients().values()))
                reports: list[tuple[float, np.ndarray, np.ndarray]] = []
                client.camera.on_update(
                    lambda cam: reports.append(
                        (time.time(), np.array(cam.position), np.array(cam.look_at))
                    )
                )
                keys = preview.keys
                yield Stack(
                    preview=preview,
                    view=preview.view,
                    client=client,
                    session=session,
                    joint_state=Publisher(session, keys.joint_state),
                    ik_preview=Publisher(session, keys.ik_preview),
                    seq=SequenceCounter("test/0"),
                    camera_reports=reports,
                )
        finally:
            stop.set()
            runner.join(timeout=10.0)
            if runner.is_alive():
                raise AssertionError("preview did not stop")


def test_measured_robot_is_drawn_moves_and_hides(stack: Stack) -> None:
    stack.third_person()
    stack.layers(solid=True, ghost=False)
    stack.put_joint_state(stack.q())
    shown = stack.render_until(count_green, lambda n: n > 300)
    assert shown > 300, f"only {shown} robot pixels"
    img = stack.client.get_render(RENDER_H, RENDER_W, transport_format="png")
    top_down = green_top_row(img)

    # Both arms straight up (elbows straight too: bent at neutral's 1.4 rad the hands end
    # barely above the head): the robot's silhouette reaches much higher in the image.
    arms_up = stack.q(
        left_shoulder_pitch=-3.0, right_shoulder_pitch=-3.0, left_elbow=0.0, right_elbow=0.0
    )
    stack.put_joint_state(arms_up)
    n = stack.render_until(green_top_row, lambda row: row < top_down - 8)
    assert n < top_down - 8, f"top row {n} vs {top_down} with arms down"

    stack.layers(solid=False, ghost=False)
    hidden = stack.render_until(count_green, lambda n: n < 10)
    assert hidden < 10
    stack.layers(solid=True, ghost=True)
    stack.put_joint_state(stack.q())


def test_ghost_is_drawn_translucent_and_hides(stack: Stack) -> None:
    stack.third_person()
    stack.layers(solid=False, ghost=True)
    stack.put_ik_preview(stack.q(left_shoulder_pitch=-1.5))
    shown = stack.render_until(count_blue, lambda n: n > 300)
    assert shown > 300, f"only {shown} ghost pixels"
    img = stack.client.get_render(RENDER_H, RENDER_W, transport_format="png")
    r, g, b = (img[..., i].astype(int) for i in range(3))
    blue = (b > 150) & (b > r + 60) & (b > g + 20)
    # Translucent over the light background: lighter than the opaque ghost colour (0, 120, 255).
    assert np.median(r[blue]) > 40 and np.median(g[blue]) > 140

    stack.layers(solid=False, ghost=False)
    hidden = stack.render_until(count_blue, lambda n: n < 10)
    assert hidden < 10
    stack.layers(solid=True, ghost=True)


def test_near_contact_highlight_appears_and_clears(stack: Stack) -> None:
    stack.third_person()
    stack.layers(solid=False, ghost=True)
    q = stack.q()
    pair = ("head_link_0", "left_upper_arm_0")
    stack.put_ik_preview(q, [PairDistance(*pair, 0.2)])
    none = stack.render_until(count_red_orange, lambda n: n < 10)
    assert none < 10

    stack.put_ik_preview(q, [PairDistance(*pair, 0.01)])
    lit = stack.render_until(count_red_orange, lambda n: n > 100)
    assert lit > 100, f"only {lit} highlighted pixels"
    assert [p[:2] for p in stack.view.highlighted] == [pair]

    stack.put_ik_preview(q, [PairDistance(*pair, 0.08)])
    cleared = stack.render_until(count_red_orange, lambda n: n < 10)
    assert cleared < 10
    stack.layers(solid=True, ghost=True)


def test_first_person_camera_rides_on_the_robot_head(stack: Stack) -> None:
    stack.put_joint_state(stack.q())
    t0 = time.time()
    stack.view.set_view(stack.client, "first_person")
    head = stack.preview.builder.solid.frame_pose("head_camera")
    look_at = stack.wait_camera(np.array(head.translation), after=t0)
    forward = look_at - np.array(head.translation)
    assert np.allclose(forward / np.linalg.norm(forward), head.rotation[:, 0], atol=1e-2)

    # The head turns: the camera follows while first person is selected.
    t1 = time.time()
    stack.put_joint_state(stack.q(neck_yaw=0.6))
    head2 = stack.preview.builder.solid.frame_pose("head_camera")
    assert not np.allclose(head2.translation, head.translation, atol=1e-2)
    look_at = stack.wait_camera(np.array(head2.translation), after=t1)
    forward = look_at - np.array(head2.translation)
    assert np.allclose(forward / np.linalg.norm(forward), head2.rotation[:, 0], atol=1e-2)

    stack.third_person()
    assert stack.view.view_mode(stack.client.client_id) == "third_person"
    stack.put_joint_state(stack.q())


def _collect(stack: Stack, duration_s: float, at_least: int = 0) -> list[TrackerFrame]:
    """Tracker frames from the virtual trackers, decoded strictly: over ``duration_s``, and on
    until ``at_least`` have arrived (bounded by 30 s: a busy machine is only slower)."""
    got: queue.Queue[bytes] = queue.Queue()
    sub = stack.session.declare_subscriber(
        stack.preview.keys.trackers, lambda s: got.put(s.payload.to_bytes())
    )
    frames: list[TrackerFrame] = []
    start = time.monotonic()
    while True:
        elapsed = time.monotonic() - start
        if elapsed >= duration_s and (len(frames) >= at_least or elapsed > 30.0):
            break
        try:
            f = decode(got.get(timeout=0.05), TrackerFrame)
        except queue.Empty:
            continue
        if f.header.source == "preview/virtual":
            frames.append(f)
    sub.undeclare()
    return frames


def test_virtual_trackers_publish_only_while_on(stack: Stack) -> None:
    view = stack.view
    stack.put_joint_state(stack.q())
    assert _collect(stack, 0.3) == []

    view.set_virtual_on(True)
    try:
        frames = _collect(stack, 0.0, at_least=25)  # configured at 90 Hz
        assert len(frames) >= 25, f"only {len(frames)} frames in 30 s"
        seqs = [f.header.seq for f in frames]
        assert seqs == sorted(seqs)
        f = frames[-1]
        assert f.frame == "robot_base" and f.operator.calibrated
        assert sorted(t.name for t in f.trackers) == ["head", "left", "right", "waist"]
        # They start at the robot's own frames.
        palm = stack.preview.builder.solid.frame_pose("left_palm")
        left = next(t for t in f.trackers if t.name == "left")
        assert np.allclose(left.pose.position_m, palm.translation, atol=1e-6)
        assert all(g.visible for g in view.gizmos.values())

        # Poses and operator controls set from code and through the GUI handles.
        view.set_virtual_pose("left", np.array([0.45, 0.25, 0.9]), np.array([0.0, 0.0, 0.0, 1.0]))
        view.chk_enable.value = True
        view.chk_sets["left_arm"].value = True
        view.grasp_type["left"].value = "pinch"
        view.closure["left"].value = 0.7
        view.chk_lock.value = True
        f = _collect(stack, 0.0, at_least=3)[-1]  # built after the changes
        left = next(t for t in f.trackers if t.name == "left")
        assert np.allclose(left.pose.position_m, [0.45, 0.25, 0.9])
        assert np.allclose(left.pose.orientation_xyzw, [0.0, 0.0, 1.0, 0.0])
        op = f.operator
        assert op.enabled and op.hand_lock and op.engaged_sets == ["left_arm"]
        grasp = next(g for g in op.grasps if g.side == "left")
        assert grasp.grasp_type == "pinch" and abs(grasp.closure - 0.7) < 1e-9
    finally:
        view.set_virtual_on(False)
        view.chk_enable.value = False
    threading.Event().wait(0.05)
    assert _collect(stack, 0.3) == []
    assert not any(g.visible for g in view.gizmos.values())


def test_malformed_messages_are_dropped_and_counted(stack: Stack) -> None:
    pv = stack.preview
    keys = pv.keys
    before = dict(pv.drops.counts)
    names = pv.robot.joint_names
    stack.session.put(keys.joint_state, b"\x93not msgpack")
    bad_len = encode(
        JointState(header=stack.seq.next(), names=names, position_rad=[0.0], velocity_rad_s=[0.0])
    )
    stack.session.put(keys.joint_state, bad_len)
    stack.ik_preview.put(IkPreview(header=stack.seq.next(), names=["tail"], position_rad=[0.0]))
    stack.session.put(
        keys.trackers, encode(TrackerFrame(header=Header(source="x"), trackers=[], frame="vr"))
    )

    def dropped(tag: str) -> int:
        # Undecodable payloads count as malformed_<type>; decodable ones that fail the preview's
        # checks (unknown joint, wrong frame) as malformed_ or invalid_<type> by runtime version.
        reasons = (f"malformed_{tag}", f"invalid_{tag}")
        return sum(pv.drops.counts.get(r, 0) - before.get(r, 0) for r in reasons)

    def all_counted() -> bool:
        return (
            dropped("joint_state") >= 2 and dropped("ik_preview") >= 1 and dropped("trackers") >= 1
        )

    try:
        _wait(all_counted, 5.0, "drops not counted")
    except AssertionError:
        raise AssertionError(f"drops not counted: {pv.drops.counts}") from None
    # Still alive and serving: a valid state after the garbage is drawn.
    want = stack.q(torso_yaw=0.3)
    stack.put_joint_state(want)
    _wait(lambda: np.allclose(pv.builder.solid.q, want), 5.0, "valid state not drawn")
    assert pv.joint_state.latest() is not None
    stack.put_joint_state(stack.q())


def test_status_panel_shows_services_and_operator(stack: Stack) -> None:
    token = stack.session.liveliness().declare_token(f"{stack.preview.keys.root}/alive/bridge")
    try:
        _wait(lambda: "| bridge | yes |" in stack.view.status.content, 5.0, "bridge not shown up")
        text = stack.view.status.content
        assert "| preview | yes |" in text  # its own token
        assert "**bridge mode:** following" in text
    finally:
        token.undeclare()
    _wait(lambda: "| bridge | **no** |" in stack.view.status.content, 5.0, "bridge not shown down")
