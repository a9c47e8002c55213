"""Robot geometry as instanced primitives, independent of any renderer.

A :class:`ShapeLayer` turns a Pinocchio ``GeometryModel`` into instances of three unit meshes
(sphere of radius 1, cylinder of radius 1 and height 1 along z, box of side 1), each with a
per-axis scale, a fixed offset in its geometry frame and a colour; a capsule is one cylinder
plus two spheres. Placing a whole robot is then one ``(K, 3)`` position array and one ``(K, 4)``
quaternion array per primitive kind, which a renderer can push as a few batched updates
(viser's batched meshes here; a WebXR page later). Other geometry (meshes, convex hulls) is kept
as individual triangle meshes.

Quaternions are ``wxyz`` here (viser's convention), unlike the ``xyzw`` of wire messages.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Literal

import coal
import numpy as np
import pinocchio as pin
import trimesh

log = logging.getLogger("astro_teleop.preview")

Kind = Literal["sphere", "cylinder", "box"]
KINDS: tuple[Kind, ...] = ("sphere", "cylinder", "box")


def rotations_to_wxyz(R: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` -> unit quaternions ``(..., 4)`` as ``wxyz``.

    Shepperd's method: per matrix, the branch of the largest of ``trace, R00, R11, R22`` keeps
    the divisor ``s >= 1``. The sign is fixed so that ``w >= 0``.
    """
    R = np.asarray(R, dtype=float)
    shape = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    r00, r11, r22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    choice = np.argmax(np.stack([r00 + r11 + r22, r00, r11, r22], axis=1), axis=1)
    q = np.empty((R.shape[0], 4))
    for case in range(4):
        m = choice == case
        if not m.any():
            continue
        Rm = R[m]
        a00, a11, a22 = Rm[:, 0, 0], Rm[:, 1, 1], Rm[:, 2, 2]
        a01, a02, a10 = Rm[:, 0, 1], Rm[:, 0, 2], Rm[:, 1, 0]
        a12, a20, a21 = Rm[:, 1, 2], Rm[:, 2, 0], Rm[:, 2, 1]
        if case == 0:
            s = 2.0 * np.sqrt(np.maximum(1.0 + a00 + a11 + a22, 1e-12))
            q[m] = np.stack([s / 4, (a21 - a12) / s, (a02 - a20) / s, (a10 - a01) / s], axis=1)
        elif case == 1:
            s = 2.0 * np.sqrt(np.maximum(1.0 + a00 - a11 - a22, 1e-12))
            q[m] = np.stack([(a21 - a12) / s, s / 4, (a01 + a10) / s, (a02 + a20) / s], axis=1)
        elif case == 2:
            s = 2.0 * np.sqrt(np.maximum(1.0 + a11 - a00 - a22, 1e-12))
            q[m] = np.stack([(a02 - a20) / s, (a01 + a10) / s, s / 4, (a12 + a21) / s], axis=1)
        else:
            s = 2.0 * np.sqrt(np.maximum(1.0 + a22 - a00 - a11, 1e-12))
            q[m] = np.stack([(a10 - a01) / s, (a02 + a20) / s, (a12 + a21) / s, s / 4], axis=1)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape(*shape, 4)


@dataclass
class UnitMesh:
    """Triangles of one unit primitive: ``vertices (V, 3)`` [m], ``faces (F, 3)``."""

    vertices: np.ndarray
    faces: np.ndarray


def unit_meshes(sphere_subdivisions: int = 1, cylinder_sections: int = 12) -> dict[Kind, UnitMesh]:
    """Low-poly unit sphere, cylinder (z axis, height 1) and box."""
    sphere = trimesh.creation.icosphere(subdivisions=sphere_subdivisions, radius=1.0)
    cylinder = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=cylinder_sections)
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    return {
        k: UnitMesh(np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32))
        for k, m in (("sphere", sphere), ("cylinder", cylinder), ("box", box))
    }


@dataclass
class Instances:
    """All instances of one primitive kind.

    Attributes:
        geom: index of the geometry object each instance belongs to, ``(K,)``.
        offset: fixed transform geometry frame -> instance, ``(K, 4, 4)``.
        scale: per-axis scale of the unit mesh, ``(K, 3)`` [m].
        rgb: colour, ``(K, 3)`` [0..255].
    """

    geom: np.ndarray
    offset: np.ndarray
    scale: np.ndarray
    rgb: np.ndarray

    def __len__(self) -> int:
        return int(self.geom.shape[0])


@dataclass
class MeshShape:
    """A geometry drawn as its own triangle mesh (not a primitive)."""

    geom: int
    vertices: np.ndarray
    faces: np.ndarray
    rgb: tuple[int, int, int]


@dataclass
class LayerPlacement:
    """World placement of every instance of a layer: per kind ``(positions, wxyz)``."""

    primitives: dict[Kind, tuple[np.ndarray, np.ndarray]]
    meshes: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)


def _rgb(color: np.ndarray) -> tuple[int, int, int]:
    r, g, b = (int(v) for v in np.rint(np.clip(np.asarray(color[:3], float), 0.0, 1.0) * 255))
    return (r, g, b)


class ShapeLayer:
    """The drawable shapes of one ``GeometryModel``.

    Args:
        model: kinematic model the geometry hangs on.
        geom_model: visual or collision geometry.
        rgb: colour of every shape; None keeps each geometry's ``meshColor``.
    """

    def __init__(
        self,
        model: pin.Model,
        geom_model: pin.GeometryModel,
        rgb: tuple[int, int, int] | None = None,
    ) -> None:
        self.names: list[str] = [g.name for g in geom_model.geometryObjects]
        self.links: list[str] = [
            model.frames[g.parentFrame].name for g in geom_model.geometryObjects
        ]
        rows: dict[Kind, list[tuple[int, np.ndarray, np.ndarray, tuple[int, int, int]]]] = {
            k: [] for k in KINDS
        }
        self.meshes: list[MeshShape] = []
        for i, g in enumerate(geom_model.geometryObjects):
            color = rgb if rgb is not None else _rgb(g.meshColor)
            geo = g.geometry
            eye = np.eye(4)
            if isinstance(geo, coal.Sphere):
                rows["sphere"].append((i, eye, np.full(3, geo.radius), color))
            elif isinstance(geo, coal.Capsule):
                r, h = geo.radius, geo.halfLength
                rows["cylinder"].append((i, eye, np.array([r, r, 2 * h]), color))
                for z in (-h, h):
                    cap = np.eye(4)
                    cap[2, 3] = z
                    rows["sphere"].append((i, cap, np.full(3, r), color))
            elif isinstance(geo, coal.Cylinder):
                r = geo.radius
                rows["cylinder"].append((i, eye, np.array([r, r, 2 * geo.halfLength]), color))
            elif isinstance(geo, coal.Box):
                rows["box"].append((i, eye, 2.0 * np.asarray(geo.halfSide), color))
            else:
                mesh = self._as_mesh(g)
                if mesh is None:
                    log.warning("geometry %s (%s) is not drawn", g.name, type(geo).__name__)
                    continue
                vertices, faces = mesh
                self.meshes.append(MeshShape(i, vertices, faces, color))
        self.instances: dict[Kind, Instances] = {}
        for k in KINDS:
            r = rows[k]
            self.instances[k] = Instances(
                geom=np.array([x[0] for x in r], dtype=int),
                offset=np.array([x[1] for x in r]).reshape(-1, 4, 4),
                scale=np.array([x[2] for x in r], dtype=np.float32).reshape(-1, 3),
                rgb=np.array([x[3] for x in r], dtype=np.uint8).reshape(-1, 3),
            )

    @staticmethod
    def _as_mesh(g: pin.GeometryObject) -> tuple[np.ndarray, np.ndarray] | None:
        """Vertices [m] and triangles of a mesh geometry: the mesh Pinocchio already loaded
        (its loader applied ``meshScale``; any format assimp reads, COLLADA included), a
        convex hull's own points, or else the file read again with trimesh."""
        scale = np.asarray(g.meshScale, dtype=float)
        geo = g.geometry
        if isinstance(geo, coal.BVHModelBase) and geo.num_tris > 0:
            faces = np.empty((geo.num_tris, 3), dtype=np.uint32)
            for k in range(geo.num_tris):
                tri = geo.tri_indices(k)
                faces[k] = (tri[0], tri[1], tri[2])
            return np.asarray(geo.vertices(), dtype=np.float32), faces
        if g.meshPath and not isinstance(geo, coal.ConvexBase):
            mesh = trimesh.load_mesh(g.meshPath, force="mesh")
            return (np.asarray(mesh.vertices) * scale).astype(np.float32), np.asarray(
                mesh.faces, np.uint32
            )
        if isinstance(geo, coal.Convex):
            points = np.asarray(geo.points(), dtype=np.float32)
            faces = np.array(
                [[geo.polygons(k)[j] for j in range(3)] for k in range(geo.num_polygons)],
                dtype=np.uint32,
            )
            return points * scale.astype(np.float32), faces
        return None

    def __len__(self) -> int:
        return len(self.names)

    def place(self, oMg: np.ndarray) -> LayerPlacement:
        """World placement of every instance given each geometry's pose ``oMg (G, 4, 4)``."""
        prims: dict[Kind, tuple[np.ndarray, np.ndarray]] = {}
        for k, inst in self.instances.items():
            if len(inst) == 0:
                prims[k] = (np.zeros((0, 3), np.float32), np.zeros((0, 4), np.float32))
                continue
            T = oMg[inst.geom] @ inst.offset
            prims[k] = (
                T[:, :3, 3].astype(np.float32),
                rotations_to_wxyz(T[:, :3, :3]).astype(np.float32),
            )
        meshes = [
            (
                oMg[m.geom][:3, 3].astype(np.float32),
                rotations_to_wxyz(oMg[m.geom][:3, :3]).astype(np.float32),
            )
            for m in self.meshes
        ]
        return LayerPlacement(prims, meshes)

    def select(self, names: set[str]) -> np.ndarray:
        """Boolean mask ``(G,)`` of geometries named in ``names`` (geometry or link names)."""
        return np.array(
            [n in names or link in names for n, link in zip(self.names, self.links, strict=True)]
        )
