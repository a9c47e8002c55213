"""The simulated robot's head camera: a small software renderer, no GPU.

What it draws, in the robot base frame (x forward, y left, z up): the robot's visual geometry
(spheres, cylinders, boxes and meshes, heavy meshes as their convex hulls, as
:class:`~astro_teleop.services.mr_preview.shapes.ShapeLayer` makes them, placed by Pinocchio
forward kinematics), a checkered floor
``teleop.base_height_m`` below the base, and a table in front of the robot with a red box on
it, so there is something to look at and to reach for.

How: every shape is triangles; each triangle is transformed into the camera frame, culled
(back faces, behind the near plane, outside the image), clipped against the near plane,
flat-shaded by its normal (ambient plus one directional light) and projected with a pinhole
model; Pillow's ``ImageDraw.polygon`` then paints them far to near (the painter's algorithm).
Planes that nothing below them can hide are painted first, in layers (floor, then table legs,
then the table top), so the objects standing on them are never painted over; the robot and the
box are sorted together by mean depth, which is right for convex shapes that do not
interpenetrate (close enough here: the robot's parts overlap only at their joints).

The renderer runs in a process of its own (:class:`RenderProcess`): its Python and numpy
work would otherwise hold the bridge's GIL against the control loop.

The camera rides on the robot's ``first_person_frame`` (x forward, z up), pitched down by
``pitch_down_deg`` (its mount), with a horizontal field of view ``fov_x_deg``; the body that
carries it (the head) is not drawn: from inside it would only hide the view.

Projection of a point ``(x, y, z)`` in the camera frame (``x`` the depth)::

    u = W / 2 - f y / x,    v = H / 2 - f z / x,    f = (W / 2) / tan(fov_x / 2)   [px]
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import trimesh
from PIL import Image, ImageDraw

from astro_teleop.services.mr_preview.shapes import KINDS, MeshShape, ShapeLayer, unit_meshes

NEAR_M = 0.02
"""Near plane [m]: closer geometry is clipped."""
LIGHT_DIRECTION = np.array([0.4, 0.5, 1.0]) / np.linalg.norm([0.4, 0.5, 1.0])
"""Towards the light, base frame (above, in front, on the left)."""
AMBIENT = 0.35
"""Share of a colour lit by ambient light; the rest by the directional light [1]."""
BACKGROUND_RGB = (176, 190, 204)
FLOOR_RGB = ((120, 124, 128), (150, 154, 158))
TABLE_RGB = (150, 105, 62)
BOX_RGB = (205, 40, 35)
FLOOR_TILE_M = 0.5
FLOOR_HALF_SIZE_M = 6.0
MAX_MESH_FACES = 400
"""Meshes with more triangles are drawn as their convex hull."""


@dataclass(frozen=True)
class TableScene:
    """The props in front of the robot, base frame [m].

    Attributes:
        top_center_m: centre of the table top's upper face.
        top_size_m: table top extent (x, y) and thickness.
        leg_size_m: side of the square legs.
        box_center_m: centre of the box's bottom face (on the table top).
        box_size_m: box extent (x, y, z).
    """

    top_center_m: tuple[float, float, float] = (0.62, 0.0, 0.0)
    top_size_m: tuple[float, float, float] = (0.6, 1.1, 0.04)
    leg_size_m: float = 0.05
    box_center_m: tuple[float, float, float] = (0.55, -0.12, 0.0)
    box_size_m: tuple[float, float, float] = (0.12, 0.12, 0.12)


def _box_triangles(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The 12 outward-wound triangles ``(12, 3, 3)`` of the axis-aligned box ``lo..hi`` [m]."""
    c = np.array(
        [
            [
                lo[0] if i & 1 == 0 else hi[0],
                lo[1] if i & 2 == 0 else hi[1],
                lo[2] if i & 4 == 0 else hi[2],
            ]
            for i in range(8)
        ]
    )
    quads = [
        (0, 2, 3, 1),  # z- (bottom)
        (4, 5, 7, 6),  # z+ (top)
        (0, 1, 5, 4),  # y-
        (2, 6, 7, 3),  # y+
        (0, 4, 6, 2),  # x-
        (1, 3, 7, 5),  # x+
    ]
    tris = []
    for a, b, cc, d in quads:
        tris += [(c[a], c[b], c[cc]), (c[a], c[cc], c[d])]
    return np.array(tris)


def _static_props(floor_z_m: float, table: TableScene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triangles ``(N, 3, 3)`` [m], colours ``(N, 3)`` and paint layers ``(N,)`` of the floor,
    the table and the box."""
    tris, rgb, layer = [], [], []
    n = int(FLOOR_HALF_SIZE_M / FLOOR_TILE_M)
    s = FLOOR_TILE_M
    for i in range(-n, n):
        for j in range(-n, n):
            x0, y0 = i * s, j * s
            a = np.array([x0, y0, floor_z_m])
            b, c, d = a + np.array([s, 0, 0]), a + np.array([s, s, 0]), a + np.array([0, s, 0])
            tris += [(a, b, c), (a, c, d)]
            rgb += [FLOOR_RGB[(i + j) % 2]] * 2
            layer += [0, 0]
    top_c = np.asarray(table.top_center_m, dtype=float)
    sx, sy, th = table.top_size_m
    top_lo = top_c - np.array([sx / 2, sy / 2, th])
    top_hi = top_c + np.array([sx / 2, sy / 2, 0.0])
    leg = table.leg_size_m
    for fx in (0, 1):
        for fy in (0, 1):
            x = top_lo[0] + leg / 2 + fx * (sx - leg)
            y = top_lo[1] + leg / 2 + fy * (sy - leg)
            legs = _box_triangles(
                np.array([x - leg / 2, y - leg / 2, floor_z_m]),
                np.array([x + leg / 2, y + leg / 2, top_lo[2]]),
            )
            tris += list(legs)
            rgb += [TABLE_RGB] * len(legs)
            layer += [1] * len(legs)
    top = _box_triangles(top_lo, top_hi)
    tris += list(top)
    rgb += [TABLE_RGB] * len(top)
    layer += [2] * len(top)
    bc = np.asarray(table.box_center_m, dtype=float)
    bs = np.asarray(table.box_size_m, dtype=float)
    half = np.array([bs[0] / 2, bs[1] / 2, 0.0])
    box = _box_triangles(bc - half, bc + half + np.array([0.0, 0.0, bs[2]]))
    tris += list(box)
    rgb += [BOX_RGB] * len(box)
    layer += [3] * len(box)
    return np.array(tris, dtype=float), np.array(rgb, dtype=float), np.array(layer, dtype=int)


def _low_poly(mesh: MeshShape) -> MeshShape:
    """``mesh``, or its convex hull when it has more than :data:`MAX_MESH_FACES` triangles
    (a scanned robot's meshes have 10^4-10^5 each: far too many to paint in Python)."""
    if len(mesh.faces) <= MAX_MESH_FACES:
        return mesh
    hull = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).convex_hull
    return MeshShape(
        mesh.geom,
        np.asarray(hull.vertices, dtype=np.float32),
        np.asarray(hull.faces, dtype=np.uint32),
        mesh.rgb,
    )


def _clip_near(poly: np.ndarray, near_m: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-frame polygon ``(V, 3)`` to ``x >= near_m``."""
    out = []
    n = len(poly)
    for k in range(n):
        a, b = poly[k], poly[(k + 1) % n]
        a_in, b_in = a[0] >= near_m, b[0] >= near_m
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (near_m - a[0]) / (b[0] - a[0])
            out.append(a + t * (b - a))
    return np.array(out)


class SimCameraRenderer:
    """Renders the robot's first-person view at one configuration.

    Args:
        robot: a loaded :class:`~astro_teleop.common.robot_model.RobotModel`.
        width_px / height_px: image size [px].
        fov_x_deg: horizontal field of view [deg], in (10, 170).
        pitch_down_deg: the camera's mount pitch below the frame's x axis [deg].
        table: the props in front of the robot (None: floor only).
    """

    def __init__(
        self,
        robot: object,
        width_px: int,
        height_px: int,
        fov_x_deg: float = 90.0,
        pitch_down_deg: float = 30.0,
        table: TableScene | None = None,
    ) -> None:
        if not 10.0 < fov_x_deg < 170.0:
            raise ValueError(f"fov_x_deg must be in (10, 170), got {fov_x_deg}")
        self.robot = robot
        self.model: pin.Model = robot.model  # type: ignore[attr-defined]
        self.data = self.model.createData()
        self.width_px = int(width_px)
        self.height_px = int(height_px)
        self.focal_px = 0.5 * self.width_px / math.tan(math.radians(fov_x_deg) / 2)
        self.frame_id = self.model.getFrameId(robot.first_person_frame)  # type: ignore[attr-defined]
        pitch = math.radians(pitch_down_deg)
        self.mount = pin.SE3(pin.utils.rotate("y", pitch), np.zeros(3))
        self.base_inv = pin.SE3(robot.base_placement).inverse()  # type: ignore[attr-defined]
        visual = robot.visual_model  # type: ignore[attr-defined]
        self.geom_model = visual
        self.geom_data = pin.GeometryData(visual)
        camera_joint = self.model.frames[self.frame_id].parentJoint
        hidden = {i for i, g in enumerate(visual.geometryObjects) if g.parentJoint == camera_joint}
        self.layer = ShapeLayer(self.model, visual)
        meshes = unit_meshes(sphere_subdivisions=1, cylinder_sections=12)
        self._prims = []
        for kind in KINDS:
            inst = self.layer.instances[kind]
            keep = np.array([g not in hidden for g in inst.geom], dtype=bool)
            if len(inst) == 0 or not keep.any():
                continue
            mesh = meshes[kind]
            self._prims.append(
                (
                    inst.geom[keep],
                    inst.offset[keep],
                    inst.scale[keep].astype(float),
                    inst.rgb[keep].astype(float),
                    mesh.vertices.astype(float),
                    mesh.faces.astype(np.intp),
                )
            )
        self._meshes = [_low_poly(m) for m in self.layer.meshes if m.geom not in hidden]
        floor_z = -float(robot.config.teleop.base_height_m)  # type: ignore[attr-defined]
        self._static = _static_props(floor_z, table if table is not None else TableScene())
        self._q_index = {
            self.model.names[j]: self.model.joints[j].idx_q
            for j in range(1, self.model.njoints)
            if self.model.joints[j].nq == 1
        }
        self.last_triangles = 0
        """Triangles painted in the last image [count]."""

    def q_from(self, names: tuple[str, ...] | list[str], q: np.ndarray) -> np.ndarray:
        """The model configuration with the named joints at ``q`` [rad] (others at neutral)."""
        out = np.asarray(self.robot.q_neutral, dtype=float).copy()  # type: ignore[attr-defined]
        for name, v in zip(names, q, strict=True):
            out[self._q_index[name]] = v
        return out

    def camera_pose(self, q: np.ndarray) -> pin.SE3:
        """The camera in the base frame (x forward, z up) at configuration ``q``."""
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        return self.base_inv * self.data.oMf[self.frame_id] * self.mount

    def _robot_triangles(self) -> tuple[np.ndarray, np.ndarray]:
        pin.updateGeometryPlacements(self.model, self.data, self.geom_model, self.geom_data)
        oMg = np.array([M.homogeneous for M in self.geom_data.oMg]).reshape(-1, 4, 4)
        oMg = self.base_inv.homogeneous @ oMg
        tris, rgb = [], []
        for geom, offset, scale, colour, verts, faces in self._prims:
            T = oMg[geom] @ offset
            M = T[:, :3, :3] * scale[:, None, :]
            world = np.einsum("kij,vj->kvi", M, verts) + T[:, None, :3, 3]
            tris.append(world[:, faces].reshape(-1, 3, 3))
            rgb.append(np.repeat(colour, len(faces), axis=0))
        for m in self._meshes:
            T = oMg[m.geom]
            world = m.vertices.astype(float) @ T[:3, :3].T + T[:3, 3]
            tris.append(world[m.faces.astype(np.intp)])
            rgb.append(np.tile(np.asarray(m.rgb, dtype=float), (len(m.faces), 1)))
        if not tris:
            return np.zeros((0, 3, 3)), np.zeros((0, 3))
        return np.concatenate(tris), np.concatenate(rgb)

    def render(self, q: np.ndarray) -> np.ndarray:
        """The image ``(H, W, 3)`` uint8 (writable) at model configuration ``q`` [rad]."""
        cam = self.camera_pose(q)
        robot_tris, robot_rgb = self._robot_triangles()
        s_tris, s_rgb, s_layer = self._static
        tris = np.concatenate([s_tris, robot_tris])
        rgb = np.concatenate([s_rgb, robot_rgb])
        layer = np.concatenate([s_layer, np.full(len(robot_tris), 3)])
        two_sided = layer < 3  # the props' planes are seen from either side
        two_sided[: len(s_tris)] = True

        a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
        normal = np.cross(b - a, c - a)
        norm = np.linalg.norm(normal, axis=1)
        ok = norm > 1e-12
        normal[ok] /= norm[ok, None]
        eye = np.asarray(cam.translation)
        facing = np.einsum("ij,ij->i", normal, a - eye) < 0.0
        normal[~facing] *= -1.0  # two-sided triangles seen from behind
        keep = ok & (facing | two_sided)
        light = AMBIENT + (1.0 - AMBIENT) * np.clip(normal @ LIGHT_DIRECTION, 0.0, 1.0)
        shade = np.clip(rgb * light[:, None], 0, 255).astype(np.int64)

        R = np.asarray(cam.rotation)
        local = (tris - eye) @ R  # (N, 3, 3) in the camera frame: p_cam = R^T (p - eye)
        depth = local[..., 0]
        keep &= depth.max(axis=1) > NEAR_M
        f, cx, cy = self.focal_px, 0.5 * self.width_px, 0.5 * self.height_px
        straddle = keep & (depth.min(axis=1) < NEAR_M)
        whole = keep & ~straddle
        x = np.maximum(depth, NEAR_M)
        u = cx - f * local[..., 1] / x
        v = cy - f * local[..., 2] / x
        W, H = self.width_px, self.height_px
        offscreen = (
            (u.max(axis=1) < 0) | (u.min(axis=1) > W) | (v.max(axis=1) < 0) | (v.min(axis=1) > H)
        )
        whole &= ~offscreen
        ink = shade[:, 0] | (shade[:, 1] << 8) | (shade[:, 2] << 16)

        order_key = depth.mean(axis=1)
        polys: list[tuple[int, float, list[float], int]] = []
        idx = np.flatnonzero(whole)
        coords = np.stack([u[idx], v[idx]], axis=2).reshape(len(idx), 6).tolist()
        for i, xy in zip(idx.tolist(), coords, strict=True):
            polys.append((int(layer[i]), float(order_key[i]), xy, int(ink[i])))
        for i in np.flatnonzero(straddle).tolist():
            clipped = _clip_near(local[i], NEAR_M)
            if len(clipped) < 3:
                continue
            cu = cx - f * clipped[:, 1] / clipped[:, 0]
            cv = cy - f * clipped[:, 2] / clipped[:, 0]
            xy = np.stack([cu, cv], axis=1).reshape(-1).tolist()
            polys.append((int(layer[i]), float(order_key[i]), xy, int(ink[i])))
        polys.sort(key=lambda p: (p[0], -p[1]))

        image = Image.new("RGB", (W, H), BACKGROUND_RGB)
        draw = ImageDraw.Draw(image)
        for _, _, xy, colour in polys:
            draw.polygon(xy, fill=colour)
        self.last_triangles = len(polys)
        return np.array(image)  # a writable copy


# ---------------------------------------------------------------------- the render process

RENDER_SCHED_IDLE = True
"""Run the render process under ``SCHED_IDLE``: on a busy robot computer the control loop gets
the CPU first, and the camera's rate gives (its overruns are counted)."""
RENDER_NICENESS = 10
"""... or, where ``SCHED_IDLE`` is refused, added to its nice value."""
READY = b"R"
DONE = b"D"


class RenderProcess:
    """A :class:`SimCameraRenderer` in its own process, so its Python and numpy work never
    holds the bridge's GIL (measured: rendering at 20 Hz in a thread took a 2 ms loop's p99
    period in the same process from 3.5 to 7 ms and its worst from 7 to 32 ms).

    Protocol on the child's stdin/stdout: the parent writes ``q`` (``n`` float64, native
    order), the child renders it and answers ``D`` followed by the ``H x W x 3`` RGB bytes.
    The child started with ``R`` once its robot loaded; it exits when its stdin closes (and
    on SIGTERM when the thread that started it ends, as every child of the launcher does).

    Args:
        robot_config: the robot TOML the child loads (the same robot as the bridge's).
        n_q: length of the model's configuration vector.
        width_px / height_px / fov_x_deg / pitch_down_deg: as :class:`SimCameraRenderer`.
        start_timeout_s: how long the child may take to load the robot [s].
    """

    def __init__(
        self,
        robot_config: str,
        n_q: int,
        width_px: int,
        height_px: int,
        fov_x_deg: float,
        pitch_down_deg: float,
        start_timeout_s: float = 60.0,
    ) -> None:
        import subprocess
        import sys

        from astro_teleop.services.launcher import die_with_parent

        self.n_q = n_q
        self.shape = (height_px, width_px, 3)
        self._image = bytearray(height_px * width_px * 3)
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "astro_teleop.services.robot_bridge.drivers.sim_camera",
                robot_config,
                str(width_px),
                str(height_px),
                repr(fov_x_deg),
                repr(pitch_down_deg),
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            bufsize=0,  # raw pipes: select() sees every byte that is not read yet
            preexec_fn=die_with_parent,
        )
        self._expect(READY, start_timeout_s)

    def _expect(self, token: bytes, timeout_s: float) -> None:
        import select

        out = self.proc.stdout
        if out is None:  # pragma: no cover (always a pipe)
            raise RuntimeError("render process has no stdout")
        ready, _, _ = select.select([out], [], [], timeout_s)
        got = out.read(1) if ready else b""
        if got != token:
            code = self.proc.poll()
            self.close()
            state = f"exited with {code}" if code is not None else f"silent for {timeout_s} s"
            raise RuntimeError(
                f"camera render process {state} (expected {token!r}, got {got!r}); its "
                "errors are on the bridge's stderr"
            )

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def render(self, q: np.ndarray, timeout_s: float = 5.0) -> np.ndarray:
        """The image ``(H, W, 3)`` uint8 at configuration ``q`` [rad] (a new array)."""
        stdin, stdout = self.proc.stdin, self.proc.stdout
        if stdin is None or stdout is None:  # pragma: no cover (always pipes)
            raise RuntimeError("render process has no pipes")
        q = np.ascontiguousarray(q, dtype=np.float64)
        if q.shape != (self.n_q,):
            raise ValueError(f"q has shape {q.shape}, expected ({self.n_q},)")
        try:
            data = memoryview(q.tobytes())
            while data:
                data = data[stdin.write(data) :]
        except (BrokenPipeError, OSError) as exc:
            raise RuntimeError(f"camera render process gone: {exc}") from None
        self._expect(DONE, timeout_s)
        view = memoryview(self._image)
        got = 0
        while got < len(view):
            n = stdout.readinto(view[got:])
            if not n:
                raise RuntimeError("camera render process closed its output mid-image")
            got += n
        return np.frombuffer(self._image, dtype=np.uint8).reshape(self.shape).copy()

    def close(self) -> None:
        """Close its stdin (it exits), wait a moment, then kill it."""
        import subprocess

        if self.proc.stdin is not None:
            with contextlib.suppress(OSError):  # already gone: nothing to close
                self.proc.stdin.close()
        try:
            self.proc.wait(2.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(2.0)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


def _yield_cpu() -> None:
    """Run the render process below every normal task: ``SCHED_IDLE`` where Linux offers it
    (a waking control loop preempts it at once; no privilege needed), else nice +10."""
    import os

    if RENDER_SCHED_IDLE and hasattr(os, "SCHED_IDLE"):
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
            return
        except OSError:
            pass  # not allowed here (a container's seccomp profile): nice instead
    os.nice(RENDER_NICENESS)


def _serve(args: list[str]) -> int:
    """The render process: load the robot, then render every ``q`` read from stdin."""
    import os
    import signal
    import sys

    from astro_teleop.common.robot_model import load_robot

    # Ctrl-C reaches the whole process group: the bridge stops, then closes the pipe.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    out = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    sys.stdout = sys.stderr  # anything printed goes to the log, never into the protocol
    _yield_cpu()
    robot_config, w, h, fov, pitch = args
    robot = load_robot(robot_config)
    renderer = SimCameraRenderer(robot, int(w), int(h), float(fov), float(pitch))
    n = int(robot.model.nq)
    inp = sys.stdin.buffer
    out.write(READY)
    out.flush()
    while True:
        raw = inp.read(8 * n)
        if len(raw) < 8 * n:
            return 0  # the bridge closed the pipe
        image = renderer.render(np.frombuffer(raw, dtype=np.float64))
        out.write(DONE)
        out.write(image.tobytes())
        out.flush()


if __name__ == "__main__":
    import sys

    sys.exit(_serve(sys.argv[1:]))
