"""The robot inside the operator's headset: what the gateway relays to the WebXR page.

The page (``webxr/scene3d.js``) draws the measured robot solid, the IK solution as a
translucent ghost with its near-contact pairs highlighted, the IK targets and the robot's
camera image, and does no kinematics of its own. Per connection the gateway sends:

- once, :meth:`HeadsetScene.geometry_frame`: the drawable shapes of the robot config (the
  renderer-independent :class:`~astro_teleop.services.mr_preview.shapes.ShapeLayer` of its
  visual geometry, or of its collision geometry when the visual one is heavier than
  ``max_triangles``): three unit meshes (sphere, cylinder, box) with per-instance scale and
  colour, and low-poly triangle meshes;
- at the headset's frame rate (the page reports it, ``display``), newest wins,
  :meth:`ViewStream.robot_frame`: the pose of every shape of both copies, computed here with
  Pinocchio forward kinematics (:class:`~astro_teleop.services.mr_preview.scene.RobotPoser`)
  of the latest ``joint_state`` (measured) and ``ik/preview`` (ghost), with the ghost's
  near-contact geometries and targets; a copy whose message did not change is left out;
- at most ``camera_rate_hz``, :meth:`ViewStream.camera_frames`: the newest
  :class:`~astro_teleop.common.messages.CameraFrame` of each configured camera (key
  ``camera/<name>``; its JPEG bytes as the robot published them).

Every frame is one msgpack map (binary WebSocket message); the layouts are in
``sources/webxr_protocol.py`` and ``docs/webxr.md``. Frames: poses in the robot base frame
(x forward, y left, z up), positions [m] and quaternions ``[x, y, z, w]`` (three.js's order),
as little-endian float32 arrays in msgpack ``bin`` fields.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np

from astro_teleop.common.messages import (
    CameraFrame,
    IkPreview,
    JointState,
    MessageError,
    now_ns,
)
from astro_teleop.common.robot_model import RobotModel
from astro_teleop.common.rotations import matrix_to_quat
from astro_teleop.common.runtime import Inbox, Received
from astro_teleop.services.mr_preview.robot import PreviewRobot
from astro_teleop.services.mr_preview.scene import RobotPoser
from astro_teleop.services.mr_preview.shapes import (
    KINDS,
    LayerPlacement,
    ShapeLayer,
    unit_meshes,
)
from astro_teleop.services.tracker_gateway.config import VIEWS, HeadsetViewConfig

log = logging.getLogger("astro_teleop.gateway")

VIEW_PROTOCOL_VERSION = 1


# --------------------------------------------------------------------------- camera frames


def check_camera_frame(expected_name: str) -> Callable[[CameraFrame], None]:
    """Validator of one camera's inbox: the frame names the camera of its key (the codec
    checks the rest: JPEG data, a plausible size)."""

    def check(msg: CameraFrame) -> None:
        if msg.name != expected_name:
            raise MessageError("name", f"{msg.name!r} on the key of camera {expected_name!r}")

    return check


# --------------------------------------------------------------------------- geometry


def _f32(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype="<f4").tobytes()


def _u32(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype="<u4").tobytes()


def _u16(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype="<u2").tobytes()


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """Quaternions ``(..., 4)`` from ``wxyz`` (the shape layer's) to ``xyzw`` (three.js's)."""
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def mesh_triangles(layer: ShapeLayer) -> int:
    """Triangles of a layer's individual meshes (the primitives are cheap instances)."""
    return int(sum(len(m.faces) for m in layer.meshes))


class HeadsetScene:
    """The robot as the headset draws it: one shape layer, two posers (measured, ghost).

    Args:
        robot: the robot model of the gateway's robot config.
        config: the ``[headset_view]`` config.
    """

    def __init__(self, robot: RobotModel, config: HeadsetViewConfig) -> None:
        self.config = config
        self.robot = PreviewRobot.from_robot_model(robot)
        self.robot_name = robot.config.name
        self.base_height_m = float(robot.config.teleop.base_height_m)
        self.collision = ShapeLayer(self.robot.model, self.robot.collision_model)
        self.geometry = config.geometry
        if self.geometry == "auto":
            visual = ShapeLayer(self.robot.model, self.robot.visual_model)
            heavy = mesh_triangles(visual) > config.max_triangles
            self.geometry = "collision" if heavy else "visual"
            self.layer = self.collision if heavy else visual
            if heavy:
                log.info(
                    "headset view: visual meshes have %d triangles (> max_triangles %d): "
                    "drawing the collision geometry (%d)",
                    mesh_triangles(visual),
                    config.max_triangles,
                    mesh_triangles(self.collision),
                )
        elif self.geometry == "visual":
            self.layer = ShapeLayer(self.robot.model, self.robot.visual_model)
        else:
            self.layer = self.collision
        self._pose_of = (
            RobotPoser.collision_placements
            if self.geometry == "collision"
            else RobotPoser.visual_placements
        )
        self._link_of_collision = dict(zip(self.collision.names, self.collision.links, strict=True))
        self.eye_frame = self.robot.first_person_frame
        self._geometry_frame = self._make_geometry_frame()

    # ------------------------------------------------------------------ validation

    def check_joint_state(self, msg: JointState) -> None:
        """Raise :class:`MessageError` for joint names the robot does not have."""
        self._names_ok(msg.names)

    def check_ik_preview(self, msg: IkPreview) -> None:
        self._names_ok(msg.names)

    def _names_ok(self, names: list[str]) -> None:
        known = set(self.robot.joint_names)
        unknown = [n for n in names if n not in known]
        if unknown:
            raise MessageError("names", f"unknown joint {unknown[0]!r}")

    # ------------------------------------------------------------------ frames

    @property
    def instance_count(self) -> int:
        """Shapes drawn per copy: every primitive instance, then every mesh."""
        return sum(len(self.layer.instances[k]) for k in KINDS) + len(self.layer.meshes)

    def geometry_frame(self) -> bytes:
        """The ``robot_geometry`` frame (computed once)."""
        return self._geometry_frame

    def _make_geometry_frame(self) -> bytes:
        cfg = self.config
        units = unit_meshes(cfg.sphere_subdivisions, cfg.cylinder_sections)
        solid = list(cfg.solid_rgb) or None
        kinds = {}
        for k in KINDS:
            inst = self.layer.instances[k]
            rgb = inst.rgb if solid is None else np.tile(np.array(solid, np.uint8), (len(inst), 1))
            kinds[k] = {
                "count": len(inst),
                "geom": _u16(inst.geom),
                "scale": _f32(inst.scale),
                "rgb": np.ascontiguousarray(rgb, dtype=np.uint8).tobytes(),
            }
        body = {
            "v": VIEW_PROTOCOL_VERSION,
            "type": "robot_geometry",
            "robot": self.robot_name,
            "geometry": self.geometry,
            "frame": "robot_base",
            "base_height_m": self.base_height_m,
            "eye_frame": self.eye_frame,
            "names": list(self.layer.names),
            "links": list(self.layer.links),
            "units": {
                k: {"vertices": _f32(units[k].vertices), "faces": _u32(units[k].faces)}
                for k in KINDS
            },
            "kinds": kinds,
            "meshes": [
                {
                    "geom": m.geom,
                    "vertices": _f32(m.vertices),
                    "faces": _u32(m.faces),
                    "rgb": list(solid or m.rgb),
                }
                for m in self.layer.meshes
            ],
            "style": {
                "ghost_rgb": list(cfg.ghost_rgb),
                "ghost_opacity": cfg.ghost_opacity,
                "highlight_rgb": list(cfg.highlight_rgb),
            },
            "view": {
                "initial": cfg.initial_view,
                "views": list(VIEWS),
                "third_person_distance_m": cfg.third_person_distance_m,
                "third_person_scale": cfg.third_person_scale,
                "third_person_yaw_deg": cfg.third_person_yaw_deg,
                "hide_near_eye_m": cfg.hide_near_eye_m,
            },
            "cameras": list(cfg.cameras),
            "camera_hfov_deg": cfg.camera_hfov_deg,
        }
        return msgpack.packb(body, use_bin_type=True)

    def placement(self, poser: RobotPoser) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(N, 3)`` [m] and ``xyzw`` quaternions ``(N, 4)`` of every drawn shape
        (primitive instances of each kind in :data:`KINDS` order, then the meshes)."""
        placed: LayerPlacement = self.layer.place(self._pose_of(poser))
        ps = [placed.primitives[k][0] for k in KINDS] + [p[None] for p, _ in placed.meshes]
        qs = [placed.primitives[k][1] for k in KINDS] + [q[None] for _, q in placed.meshes]
        p = np.concatenate(ps).reshape(-1, 3) if ps else np.zeros((0, 3))
        q = np.concatenate(qs).reshape(-1, 4) if qs else np.zeros((0, 4))
        return p.astype(np.float32), wxyz_to_xyzw(q).astype(np.float32)

    def near_geometries(self, ik: IkPreview) -> np.ndarray:
        """Indices of the drawn layer's geometries on a link of a pair closer than
        ``near_contact_m`` (the pairs name collision geometries)."""
        names: set[str] = set()
        for p in ik.near_pairs:
            if p.distance_m < self.config.near_contact_m:
                for n in (p.a, p.b):
                    names.add(n)
                    link = self._link_of_collision.get(n)
                    if link is not None:
                        names.add(link)
        return np.flatnonzero(self.layer.select(names)).astype(np.uint16)

    def new_poser(self) -> RobotPoser:
        return RobotPoser(self.robot)


# --------------------------------------------------------------------------- feed


class HeadsetFeed:
    """The latest robot messages and camera images, for the page's streams.

    The gateway's Zenoh subscriptions fill the inboxes (its one subscription path,
    :class:`~astro_teleop.common.node.ServiceNode`); each page connection reads them through
    its own :class:`ViewStream` (newest wins: nothing is queued).
    """

    def __init__(
        self,
        scene: HeadsetScene,
        joint_state: Inbox[JointState],
        ik_preview: Inbox[IkPreview],
        cameras: dict[str, Inbox[CameraFrame]],
    ) -> None:
        self.scene = scene
        self.joint_state = joint_state
        self.ik_preview = ik_preview
        self.cameras = cameras
        self.config = scene.config
        self._lock = threading.Lock()
        self.frames_sent = {"robot_geometry": 0, "robot_pose": 0, "camera_frame": 0}

    def open_stream(self) -> ViewStream:
        return ViewStream(self)

    def count(self, kind: str) -> None:
        with self._lock:
            self.frames_sent[kind] += 1

    def status(self) -> dict[str, int]:
        with self._lock:
            return {f"view_{k}": v for k, v in self.frames_sent.items()}


class ViewStream:
    """One page connection's view of the feed: what it was last sent."""

    def __init__(self, feed: HeadsetFeed) -> None:
        self.feed = feed
        self.scene = feed.scene
        self._solid = self.scene.new_poser()
        self._ghost = self.scene.new_poser()
        self._last_js: Received[JointState] | None = None
        self._last_ik: Received[IkPreview] | None = None
        self._last_camera: dict[str, Received[CameraFrame]] = {}
        self.seq = 0

    @property
    def robot_rate_hz(self) -> float:
        return self.feed.config.default_rate_hz

    def clamp_rate(self, rate_hz: float) -> float:
        """The robot update rate for a page that reports ``rate_hz`` [Hz]."""
        return min(max(1.0, rate_hz), self.feed.config.max_rate_hz)

    @property
    def camera_period_s(self) -> float:
        return 1.0 / self.feed.config.camera_rate_hz

    def geometry_frame(self) -> bytes:
        self.feed.count("robot_geometry")
        return self.scene.geometry_frame()

    def robot_frame(self) -> bytes | None:
        """A ``robot_pose`` frame with the copies whose message changed since the last call,
        or None if neither did."""
        js = self.feed.joint_state.latest()
        ik = self.feed.ik_preview.latest()
        body: dict[str, Any] = {}
        if js is not None and js is not self._last_js:
            self._last_js = js
            msg = js.msg
            self._solid.update(self._solid.q_from(msg.names, msg.position_rad))
            p, q = self.scene.placement(self._solid)
            eye = self._solid.frame_pose(self.scene.eye_frame)
            eye_q = matrix_to_quat(eye.rotation).tolist()
            body["solid"] = {
                "msg_seq": msg.header.seq,
                "stamp_ns": msg.header.stamp_ns,
                "origin_ns": msg.header.origin_ns,
                "mode": msg.mode,
                "p": _f32(p),
                "q": _f32(q),
                "eye_p": [float(v) for v in eye.translation],
                "eye_q": eye_q,
            }
        if ik is not None and ik is not self._last_ik:
            self._last_ik = ik
            msg = ik.msg
            self._ghost.update(self._ghost.q_from(msg.names, msg.position_rad))
            p, q = self.scene.placement(self._ghost)
            body["ghost"] = {
                "msg_seq": msg.header.seq,
                "stamp_ns": msg.header.stamp_ns,
                "origin_ns": msg.header.origin_ns,
                "p": _f32(p),
                "q": _f32(q),
                "near": _u16(self.scene.near_geometries(msg)),
                "near_pairs": [
                    [pd.a, pd.b, pd.distance_m]
                    for pd in msg.near_pairs
                    if pd.distance_m < self.feed.config.near_contact_m
                ],
                "targets": [
                    {
                        "task": t.task,
                        "p": list(t.pose.position_m),
                        "q": list(t.pose.orientation_xyzw),
                    }
                    for t in msg.targets
                ],
            }
        if not body:
            return None
        body.update(v=VIEW_PROTOCOL_VERSION, type="robot_pose", seq=self.seq, stamp_ns=now_ns())
        self.seq += 1
        self.feed.count("robot_pose")
        return msgpack.packb(body, use_bin_type=True)

    def camera_frames(self) -> list[bytes]:
        """A ``camera_frame`` frame per camera with an image not sent yet (its newest)."""
        out = []
        for name, inbox in self.feed.cameras.items():
            rec = inbox.latest()
            if rec is None or rec is self._last_camera.get(name):
                continue
            self._last_camera[name] = rec
            img = rec.msg
            out.append(
                msgpack.packb(
                    {
                        "v": VIEW_PROTOCOL_VERSION,
                        "type": "camera_frame",
                        "name": img.name,
                        "width": img.width,
                        "height": img.height,
                        "encoding": img.encoding,
                        "seq": img.header.seq,
                        "stamp_ns": img.header.stamp_ns,
                        "origin_ns": img.header.origin_ns,
                        "data": bytes(img.data),
                    },
                    use_bin_type=True,
                )
            )
            self.feed.count("camera_frame")
        return out
