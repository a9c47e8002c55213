"""The viser page: draws :class:`~.scene.SceneFrame` updates and hosts the GUI.

Scene tree::

    /solid/<kind>        measured robot, batched primitives (URDF colours)
    /ghost/<kind>        IK solution, batched primitives, translucent
    /near/<kind>         IK solution collision shapes; only those near contact have a size
    /trackers/<name>     tracker axes (hidden while invalid or absent)
    /targets/<task>      IK task targets (small axes)
    /virtual/<name>      transform gizmos of the virtual trackers (shown while they are on)

All scene updates of one render tick go out in one ``server.atomic()`` block. The GUI callbacks
only touch :class:`~.virtual_trackers.VirtualTrackers` and per-client camera modes.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Literal

import numpy as np
import viser

from astro_teleop.services.mr_preview.config import TRACKER_NAMES, PreviewConfig
from astro_teleop.services.mr_preview.scene import PoseWxyz, SceneFrame
from astro_teleop.services.mr_preview.shapes import (
    KINDS,
    Kind,
    LayerPlacement,
    ShapeLayer,
    unit_meshes,
)
from astro_teleop.services.mr_preview.virtual_trackers import JOINT_SETS, VirtualTrackers

log = logging.getLogger("astro_teleop.preview")

ViewMode = Literal["third_person", "first_person"]

THIRD_PERSON_POSITION = np.array([1.3, -0.9, 1.2])
"""Third-person camera position in the robot base frame [m]."""
THIRD_PERSON_LOOK_AT = np.array([0.0, 0.0, 0.6])
EYE_LOOK_DISTANCE_M = 1.0
TRACKER_AXES_M = 0.12
NEAR_INFLATE = 1.04
"""Highlighted collision shapes are drawn this much larger so they show over the ghost [1]."""
GHOST_INFLATE = 1.02
"""The ghost is drawn this much larger so its facets do not cut through the measured robot's
(sphere facets sit up to ~1.2 % inside the true radius at 2 subdivisions) [1]."""


class _BatchedLayer:
    """One layer of batched primitives (plus individual meshes) in the viser scene."""

    def __init__(
        self,
        server: viser.ViserServer,
        root: str,
        shapes: ShapeLayer,
        cfg: PreviewConfig,
        rgb: tuple[int, int, int] | None,
        opacity: float | None,
        scale: float = 1.0,
    ) -> None:
        self.shapes = shapes
        self.scale = {k: shapes.instances[k].scale * scale for k in KINDS}
        self.handles: dict[Kind, viser.BatchedMeshHandle] = {}
        self.root = server.scene.add_frame(root, show_axes=False)
        units = unit_meshes(cfg.sphere_subdivisions, cfg.cylinder_sections)
        for k in KINDS:
            inst = shapes.instances[k]
            n = len(inst)
            if n == 0:
                continue
            colors = inst.rgb if rgb is None else np.tile(np.array(rgb, np.uint8), (n, 1))
            self.handles[k] = server.scene.add_batched_meshes_simple(
                f"{root}/{k}",
                units[k].vertices,
                units[k].faces,
                batched_wxyzs=np.tile(np.array([1.0, 0, 0, 0], np.float32), (n, 1)),
                batched_positions=np.zeros((n, 3), np.float32),
                batched_scales=self.scale[k].astype(np.float32),
                batched_colors=colors,
                opacity=opacity,
                lod="off",
                cast_shadow=False,
                receive_shadow=False,
            )
        self.meshes = [
            server.scene.add_mesh_simple(
                f"{root}/mesh_{i}",
                m.vertices,
                m.faces,
                color=m.rgb if rgb is None else rgb,
                opacity=opacity,
                scale=scale,
                cast_shadow=False,
                receive_shadow=False,
            )
            for i, m in enumerate(shapes.meshes)
        ]

    def place(self, placement: LayerPlacement) -> None:
        for k, h in self.handles.items():
            pos, wxyz = placement.primitives[k]
            h.batched_positions = pos
            h.batched_wxyzs = wxyz
        for h, (pos, wxyz) in zip(self.meshes, placement.meshes, strict=True):
            h.position = pos
            h.wxyz = wxyz

    def show_only(self, geom_mask: np.ndarray) -> None:
        """Give size only to the instances of the geometries in ``geom_mask (G,)``."""
        for k, h in self.handles.items():
            inst = self.shapes.instances[k]
            keep = geom_mask[inst.geom].astype(np.float32)[:, None]
            h.batched_scales = (self.scale[k] * keep).astype(np.float32)
        for h, m in zip(self.meshes, self.shapes.meshes, strict=True):
            h.visible = bool(geom_mask[m.geom])

    @property
    def visible(self) -> bool:
        return self.root.visible

    @visible.setter
    def visible(self, value: bool) -> None:
        self.root.visible = value


class ViserView:
    """The preview page on a running ``ViserServer``.

    Args:
        server: the viser server (shared with other pages if wanted).
        visual / collision: shape layers of the robot's visual and collision geometry.
        cfg: the preview config (colours, opacity, tesselation).
        virtual: virtual tracker state the GUI and gizmos edit.
        tracker_start_poses: current robot frame pose per tracker name, used when the virtual
            trackers are switched on.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        visual: ShapeLayer,
        collision: ShapeLayer,
        cfg: PreviewConfig,
        virtual: VirtualTrackers,
        tracker_start_poses: Callable[[], dict[str, PoseWxyz]],
    ) -> None:
        self.server = server
        self.cfg = cfg
        self.virtual = virtual
        self._start_poses = tracker_start_poses
        self._lock = threading.Lock()
        self._modes: dict[int, ViewMode] = {}
        self._eye: PoseWxyz | None = None
        self.highlighted: list[tuple[str, str, float]] = []
        self._has_ghost = False
        self._tracker_valid: dict[str, bool] = {}

        server.scene.set_up_direction("+z")
        env = cfg.environment_map
        server.scene.configure_environment_map(None if env == "none" else env)
        server.initial_camera.position = tuple(THIRD_PERSON_POSITION)
        server.initial_camera.look_at = tuple(THIRD_PERSON_LOOK_AT)
        server.initial_camera.up = (0.0, 0.0, 1.0)
        server.scene.add_grid("/grid", width=3.0, height=3.0, cell_size=0.25)

        solid_rgb = tuple(cfg.solid_rgb) if cfg.solid_rgb else None
        self.solid = _BatchedLayer(server, "/solid", visual, cfg, solid_rgb, None)  # type: ignore[arg-type]
        self.ghost = _BatchedLayer(
            server,
            "/ghost",
            visual,
            cfg,
            tuple(cfg.ghost_rgb),
            cfg.ghost_opacity,  # type: ignore[arg-type]
        )
        self.ghost.visible = False  # until the first IK preview
        self.near = _BatchedLayer(
            server,
            "/near",
            collision,
            cfg,
            tuple(cfg.highlight_rgb),
            None,
            NEAR_INFLATE,  # type: ignore[arg-type]
        )
        self.near.show_only(np.zeros(len(collision), dtype=bool))
        self.trackers = {
            name: server.scene.add_frame(
                f"/trackers/{name}",
                axes_length=TRACKER_AXES_M,
                axes_radius=0.008,
                visible=False,
            )
            for name in TRACKER_NAMES
        }
        self.targets: dict[str, viser.FrameHandle] = {}
        self.gizmos = {
            name: server.scene.add_transform_controls(f"/virtual/{name}", scale=0.18, visible=False)
            for name in TRACKER_NAMES
        }
        for name, g in self.gizmos.items():
            g.on_update(self._gizmo_callback(name))
        self._build_gui()
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)

    # ------------------------------------------------------------------ GUI

    def _build_gui(self) -> None:
        gui = self.server.gui
        with gui.add_folder("View"):
            self.btn_third = gui.add_button("third person")
            self.btn_first = gui.add_button("first person (robot head)")
            self.chk_solid = gui.add_checkbox("show measured robot", True)
            self.chk_ghost = gui.add_checkbox("show IK ghost", True)
            self.chk_trackers = gui.add_checkbox("show trackers", True)
        self.btn_third.on_click(lambda e: self._clicked_view(e.client, "third_person"))
        self.btn_first.on_click(lambda e: self._clicked_view(e.client, "first_person"))
        self.chk_solid.on_update(lambda _: setattr(self.solid, "visible", self.chk_solid.value))
        self.chk_ghost.on_update(lambda _: self._update_ghost_visibility())
        self.chk_trackers.on_update(lambda _: self._update_tracker_visibility())
        with gui.add_folder("Status"):
            self.status = gui.add_markdown("waiting for data ...")
        with gui.add_folder("Virtual trackers", expand_by_default=False):
            self.chk_virtual = gui.add_checkbox("virtual trackers", False)
            self.chk_enable = gui.add_checkbox("enable (deadman)", False)
            self.chk_sets = {s: gui.add_checkbox(f"engage {s}", False) for s in JOINT_SETS}
            self.chk_lock = gui.add_checkbox("hand lock", False)
            types = tuple(self.virtual.grasp_types)
            self.grasp_type = {
                side: gui.add_dropdown(f"{side} grasp", types, initial_value=types[0])
                for side in ("left", "right")
            }
            self.closure = {
                side: gui.add_slider(f"{side} closure", 0.0, 1.0, 0.01, 0.0)
                for side in ("left", "right")
            }
        self.chk_virtual.on_update(lambda _: self.set_virtual_on(self.chk_virtual.value))
        self.chk_enable.on_update(lambda _: setattr(self.virtual, "enabled", self.chk_enable.value))
        self.chk_lock.on_update(lambda _: setattr(self.virtual, "hand_lock", self.chk_lock.value))
        for s, chk in self.chk_sets.items():
            chk.on_update(lambda _, s=s, chk=chk: self.virtual.set_engaged(s, chk.value))
        for side in ("left", "right"):
            dd, sl = self.grasp_type[side], self.closure[side]
            dd.on_update(
                lambda _, side=side, dd=dd: self.virtual.set_grasp(side, grasp_type=dd.value)
            )  # type: ignore[arg-type]
            sl.on_update(lambda _, side=side, sl=sl: self.virtual.set_grasp(side, closure=sl.value))  # type: ignore[arg-type]

    def _gizmo_callback(self, name: str) -> Callable[[viser.TransformControlsEvent], None]:
        def cb(event: viser.TransformControlsEvent) -> None:
            self.virtual.set_pose(name, event.target.position, event.target.wxyz)

        return cb

    def set_virtual_on(self, on: bool) -> None:
        """Switch the virtual trackers on (gizmos at the robot's frames) or off."""
        if self.chk_virtual.value != on:
            self.chk_virtual.value = on  # its callback calls back here with the value set
            return
        if on:
            for name, (pos, wxyz) in self._start_poses().items():
                self.set_virtual_pose(name, pos, wxyz)
        self.virtual.on = on
        with self.server.atomic():
            for g in self.gizmos.values():
                g.visible = on

    def set_virtual_pose(self, name: str, position: np.ndarray, wxyz: np.ndarray) -> None:
        """Move a virtual tracker (state and gizmo) from code."""
        self.virtual.set_pose(name, position, wxyz)
        g = self.gizmos[name]
        g.position = np.asarray(position, dtype=float)
        g.wxyz = np.asarray(wxyz, dtype=float)

    def _update_ghost_visibility(self) -> None:
        self.ghost.visible = self.chk_ghost.value and self._has_ghost
        self.near.visible = self.chk_ghost.value and self._has_ghost

    def _update_tracker_visibility(self) -> None:
        show = self.chk_trackers.value
        for name, h in self.trackers.items():
            h.visible = show and self._tracker_valid.get(name, False)

    # ------------------------------------------------------------------ cameras

    def _on_connect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._modes[client.client_id] = "third_person"

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._modes.pop(client.client_id, None)

    def _clicked_view(self, client: viser.ClientHandle | None, mode: ViewMode) -> None:
        if client is not None:
            self.set_view(client, mode)

    def view_mode(self, client_id: int) -> ViewMode | None:
        with self._lock:
            return self._modes.get(client_id)

    def set_view(self, client: viser.ClientHandle, mode: ViewMode) -> None:
        """Third person: a fixed viewpoint; first person: ride on the robot's eye frame."""
        with self._lock:
            self._modes[client.client_id] = mode
            eye = self._eye
        if mode == "third_person":
            cam = client.camera
            with client.atomic():
                cam.up_direction = (0.0, 0.0, 1.0)
                cam.position = THIRD_PERSON_POSITION
                cam.look_at = THIRD_PERSON_LOOK_AT
        elif eye is not None:
            self._put_eye(client, eye)

    @staticmethod
    def _put_eye(client: viser.ClientHandle, eye: PoseWxyz) -> None:
        pos, wxyz = eye
        w, x, y, z = wxyz
        # Rotation matrix columns of the eye frame: x forward, z up.
        R = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        cam = client.camera
        with client.atomic():
            cam.up_direction = R[:, 2]
            cam.position = pos
            cam.look_at = pos + EYE_LOOK_DISTANCE_M * R[:, 0]

    # ------------------------------------------------------------------ drawing

    def apply(self, frame: SceneFrame) -> None:
        """Push one scene update (one atomic batch); cheap when nothing changed."""
        if frame.empty:
            return
        with self.server.atomic():
            if frame.solid is not None:
                self.solid.place(frame.solid)
            if frame.ghost is not None:
                self.ghost.place(frame.ghost)
                if not self._has_ghost:
                    self._has_ghost = True
                    self._update_ghost_visibility()
            if frame.highlight is not None:
                self.near.place(frame.highlight)
            if frame.highlight_mask is not None:
                self.near.show_only(frame.highlight_mask)
                self.highlighted = frame.near_pairs or []
            if frame.trackers is not None:
                self._tracker_valid = {}
                for name, h in self.trackers.items():
                    m = frame.trackers.get(name)
                    if m is not None:
                        h.position = m.position
                        h.wxyz = m.wxyz
                    self._tracker_valid[name] = m is not None and m.valid
                self._update_tracker_visibility()
            if frame.targets is not None:
                self._place_targets(frame.targets)
        if frame.eye is not None:
            self._follow_eye(frame.eye)

    def _place_targets(self, targets: dict[str, PoseWxyz]) -> None:
        for task, (pos, wxyz) in targets.items():
            h = self.targets.get(task)
            if h is None:
                h = self.server.scene.add_frame(
                    f"/targets/{task}", axes_length=0.06, axes_radius=0.004
                )
                self.targets[task] = h
            h.position = pos
            h.wxyz = wxyz
            h.visible = True
        for task, h in self.targets.items():
            if task not in targets:
                h.visible = False

    def _follow_eye(self, eye: PoseWxyz) -> None:
        with self._lock:
            self._eye = eye
            followers = [cid for cid, m in self._modes.items() if m == "first_person"]
        clients = self.server.get_clients()
        for cid in followers:
            c = clients.get(cid)
            if c is not None:
                self._put_eye(c, eye)

    def set_status(self, markdown: str) -> None:
        if self.status.content != markdown:
            self.status.content = markdown
