"""Collision geometry for the barrier: turn a URDF's collision geometry into convex coal shapes.

The self-collision barrier and the safety layer need *signed* distances with a usable normal in
penetration. coal gives them for primitives (sphere, capsule, box, cylinder) and for convex
shapes (GJK/EPA). A non-convex triangle mesh (a BVH model, what URDF ``<mesh>`` elements load
as) gets an *unsigned* distance: 0 in penetration with an uninitialised normal, so the barrier
would be blind exactly where it must push, and it is slow (~24 ms for 59 mesh pairs against
~75 us for their convex hulls). So a raw mesh is never used for the barrier. Per robot,
``collision.geometry`` says what to do with the meshes (:data:`GeometryMode`):

* ``primitives`` (default): the URDF must use primitives only; a mesh is a config error.
* ``convex_hull``: every mesh is replaced by its convex hull (coal's qhull, ``Qt``), which
  encloses it (conservative: the hull of a concave part fills its hollows).
* ``mesh_as_hull``: every mesh must already be convex (as shipped convex collision meshes
  are); it is checked (no triangle's plane cuts the mesh deeper than
  :data:`CONVEXITY_TOLERANCE_M`) and used as its own hull. A concave mesh is a config error
  naming it.

Per link, ``collision.links`` replaces the link's geometries by a shape fitted to their points
(:data:`LinkShape`; mesh vertices, hull points, or the AABB corners of a primitive, all in the
geometry's frame, so every fitted shape encloses the original):

* ``sphere``: the smallest enclosing sphere found by Badoiu-Clarkson iterations from the AABB
  centre (its radius is the exact maximum distance to the chosen centre).
* ``box``: the box along the points' principal axes (PCA) that encloses them.
* ``capsule``: the capsule along the principal (largest-variance) axis, of the smallest radius
  that encloses the points across that axis, and the shortest segment for that radius.
* ``fit``: the tightest capsule found automatically: the enclosing capsule of smallest volume
  over many axis directions (the three principal axes and a Fibonacci set over the
  hemisphere, refined locally) and radii (from the smallest to twice it).

Hulls are cached as coal binary archives (``<key>.coal``, coal's own serialisation: loading
one takes ~0.3 ms) keyed by the SHA-256 of the mesh file's bytes, its scale and the qhull
options (:func:`hull_cache_key`), in ``<config dir>/.hull-cache/`` or, if that is not writable, in
``$XDG_CACHE_HOME/astro-teleop/hull-cache/`` (``~/.cache`` by default).
"""

from __future__ import annotations

import hashlib
import logging
import os
from pathlib import Path
from typing import Literal, get_args

import coal
import numpy as np
import pinocchio as pin

from astro_teleop.common.config import ConfigError

log = logging.getLogger(__name__)

GeometryMode = Literal["primitives", "convex_hull", "mesh_as_hull"]
"""What ``collision.geometry`` does with URDF meshes (see the module docstring)."""
LinkShape = Literal["capsule", "sphere", "box", "fit"]
"""Shapes ``collision.links`` can fit to a link's geometry (see the module docstring)."""

CONVEXITY_TOLERANCE_M = 1e-3
"""``mesh_as_hull``: a triangle plane cutting its mesh deeper than this [m] makes it concave."""
HULL_OPTIONS = "Qt"
"""qhull options of the hulls (triangulated output); part of the cache key."""
_CACHE_VERSION = b"astro-teleop hull v1"

MESH_REASON = (
    "non-convex meshes cannot be used for the self-collision barrier: coal's mesh distance is "
    "unsigned (0 in penetration, with no usable normal), so the barrier is blind exactly where "
    "it must push, and slow (~24 ms for 59 mesh pairs against ~75 us for convex hulls)"
)


def convert_geometry(
    model: pin.Model,
    geom_model: pin.GeometryModel,
    mode: GeometryMode,
    links: dict[str, LinkShape],
    cache_dir: Path,
    cylinders_as_capsules: bool = True,
) -> None:
    """Replace, in place, every collision geometry of ``geom_model`` by a convex coal shape.

    Args:
        model: the kinematic model (for link names).
        geom_model: the collision model as loaded from the URDF.
        mode: what to do with meshes (``collision.geometry``).
        links: link name -> fitted shape (``collision.links``), applied before ``mode``.
        cache_dir: preferred hull cache directory (falls back to the user cache dir).
        cylinders_as_capsules: read cylinders as capsules of the same radius and length.

    Raises:
        ConfigError: ``collision.geometry`` for a mesh under ``primitives`` or a concave mesh
            under ``mesh_as_hull``; ``collision.links.<link>`` for an unknown link or shape.
    """
    link_of = [model.frames[o.parentFrame].name for o in geom_model.geometryObjects]
    for link, shape in links.items():
        if shape not in get_args(LinkShape):
            valid = ", ".join(get_args(LinkShape))
            raise ConfigError(
                f"collision.links.{link}", f"invalid choice {shape!r}; valid choices: {valid}"
            )
        if link not in link_of:
            valid = ", ".join(sorted(set(link_of)))
            raise ConfigError(
                f"collision.links.{link}",
                f"no collision geometry on link {link!r}; links with geometry: {valid}",
            )
    cache = HullCache(cache_dir)
    for obj, link in zip(geom_model.geometryObjects, link_of, strict=True):
        if link in links:
            _fit_object(obj, links[link], cache)
        elif _is_mesh(obj.geometry):
            obj.geometry = _mesh_shape(obj, mode, cache)
        elif cylinders_as_capsules and isinstance(obj.geometry, coal.Cylinder):
            obj.geometry = coal.Capsule(obj.geometry.radius, 2.0 * obj.geometry.halfLength)


def _is_mesh(shape: object) -> bool:
    return isinstance(shape, coal.BVHModelBase)


def _mesh_shape(obj: pin.GeometryObject, mode: GeometryMode, cache: HullCache) -> coal.Convex:
    """The convex shape used for mesh ``obj`` under ``mode``."""
    if mode == "primitives":
        raise ConfigError(
            "collision.geometry",
            f"geometry {obj.name!r} is a mesh ({obj.meshPath}) but collision.geometry is "
            f"'primitives': {MESH_REASON}; set collision.geometry = 'convex_hull' (replace each "
            "mesh by its convex hull) or 'mesh_as_hull' (the meshes are already convex), or fit "
            "a primitive per link in [collision.links]",
        )
    hull = cache.hull(obj)
    if mode == "mesh_as_hull":
        depth = concavity_m(obj.geometry, hull)
        if depth > CONVEXITY_TOLERANCE_M:
            raise ConfigError(
                "collision.geometry",
                f"mesh {obj.meshPath} of geometry {obj.name!r} is not convex (a triangle's plane "
                f"cuts it {depth * 1e3:.1f} mm deep) and non-convex meshes are never used "
                "for the barrier; use collision.geometry = 'convex_hull', or fit a shape in "
                f"[collision.links]",
            )
    return hull


def mesh_points(shape: object) -> np.ndarray:
    """Points ``(n, 3)`` [m] in the geometry frame whose convex hull encloses ``shape``:
    a mesh's vertices, a convex shape's points, a box's corners, else its local AABB's
    corners."""
    if _is_mesh(shape):
        return np.array(shape.vertices(), dtype=float).reshape(-1, 3)
    if isinstance(shape, coal.ConvexBase):
        return np.array(shape.points(), dtype=float).reshape(-1, 3)
    if isinstance(shape, coal.Box):
        lo, hi = -np.asarray(shape.halfSide), np.asarray(shape.halfSide)
    else:
        shape.computeLocalAABB()
        lo, hi = np.asarray(shape.aabb_local.min_), np.asarray(shape.aabb_local.max_)
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)
    return lo + corners * (hi - lo)


def convex_arrays(convex: coal.ConvexBase) -> tuple[np.ndarray, np.ndarray]:
    """Points ``(n, 3)`` [m] and triangles ``(m, 3)`` of a triangulated coal convex shape."""
    points = np.array(convex.points(), dtype=float).reshape(-1, 3)
    triangles = np.array(
        [[convex.polygons(k)[j] for j in range(3)] for k in range(convex.num_polygons)],
        dtype=np.int64,
    ).reshape(-1, 3)
    return points, triangles


def build_hull(points: np.ndarray) -> coal.Convex:
    """Convex hull of ``points`` ``(n, 3)`` [m] by coal (qhull ``Qt``: triangulated)."""
    bvh = coal.BVHModelOBBRSS()
    bvh.beginModel(0, 0)
    bvh.addVertices(np.asarray(points, dtype=float))
    bvh.endModel()
    bvh.buildConvexHull(True, HULL_OPTIONS)
    return bvh.convex


def concavity_m(mesh: object, hull: coal.ConvexBase) -> float:
    """How far [m] a mesh is from convex: 0 when every triangle's plane supports it.

    A closed mesh is convex when each of its triangles' planes has the whole mesh on one side;
    the mesh's extreme points are its hull's points, so those are tested (both orientations:
    mesh windings are not trusted). Returns the largest violation over the triangles.
    """
    points = np.array(mesh.vertices(), dtype=float).reshape(-1, 3)
    tris = np.array(
        [[mesh.tri_indices(k)[j] for j in range(3)] for k in range(mesh.num_tris)], dtype=np.intp
    ).reshape(-1, 3)
    extreme, _ = convex_arrays(hull)
    a, b, c = points[tris[:, 0]], points[tris[:, 1]], points[tris[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12
    n, a = n[ok] / norm[ok, None], a[ok]
    worst = 0.0
    for start in range(0, len(n), 2048):
        d = extreme @ n[start : start + 2048].T - np.einsum(
            "ij,ij->i", n[start : start + 2048], a[start : start + 2048]
        )
        worst = max(worst, float(np.minimum(d.max(axis=0), -d.min(axis=0)).max(initial=0.0)))
    return worst


def hull_cache_key(mesh_path: str, scale: np.ndarray) -> str:
    """SHA-256 (hex) of the mesh file's bytes, its scale and the hull options."""
    digest = hashlib.sha256(_CACHE_VERSION)
    digest.update(Path(mesh_path).read_bytes())
    digest.update(np.asarray(scale, dtype=np.float64).tobytes())
    digest.update(HULL_OPTIONS.encode())
    return digest.hexdigest()


def user_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/astro-teleop/hull-cache`` (``~/.cache`` when unset)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "astro-teleop" / "hull-cache"


class HullCache:
    """Convex hulls of mesh files, cached on disk as ``<key>.coal`` (coal binary archives).

    Args:
        directory: preferred cache directory (``<config dir>/.hull-cache``); when it cannot
            be created or written, :func:`user_cache_dir` is used instead.

    Attributes:
        built / loaded: hulls computed / read from the cache by this instance [count].
    """

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self._writable: Path | None = None
        self.built = 0
        self.loaded = 0
        self._memo: dict[str, coal.Convex] = {}

    def _dirs(self) -> list[Path]:
        return [self.directory, user_cache_dir()]

    def hull(self, obj: pin.GeometryObject) -> coal.Convex:
        """Convex hull of mesh geometry ``obj`` (from the cache when its key is there)."""
        key = hull_cache_key(obj.meshPath, np.asarray(obj.meshScale))
        if key in self._memo:
            return coal.Convex(self._memo[key])
        for d in self._dirs():
            path = d / f"{key}.coal"
            if path.is_file():
                hull = coal.Convex()
                hull.loadFromBinary(str(path))
                self.loaded += 1
                break
        else:
            hull = build_hull(mesh_points(obj.geometry))
            self.built += 1
            self._store(key, hull)
        self._memo[key] = hull
        return coal.Convex(hull)

    def _store(self, key: str, hull: coal.Convex) -> None:
        for d in self._dirs():
            try:
                d.mkdir(parents=True, exist_ok=True)
                tmp = d / f".{key}.{os.getpid()}.tmp"
                hull.saveToBinary(str(tmp))
                tmp.replace(d / f"{key}.coal")
                return
            except OSError as exc:
                log.info("hull cache %s not writable (%s); trying the next", d, exc)
        log.warning("no writable hull cache directory: hulls are rebuilt at every load")


def _fit_object(obj: pin.GeometryObject, shape: LinkShape, cache: HullCache) -> None:
    """Replace ``obj``'s geometry by ``shape`` fitted to its points (placement updated)."""
    points = mesh_points(cache.hull(obj)) if _is_mesh(obj.geometry) else mesh_points(obj.geometry)
    geometry, local = fit_shape(points, shape)
    obj.geometry = geometry
    obj.placement = obj.placement * local


def fit_shape(points: np.ndarray, shape: LinkShape) -> tuple[coal.ShapeBase, pin.SE3]:
    """``shape`` enclosing ``points`` ``(n, 3)`` [m], and its placement in their frame."""
    points = np.asarray(points, dtype=float)
    if shape == "sphere":
        centre, radius = enclosing_sphere(points)
        return coal.Sphere(radius), pin.SE3(np.eye(3), centre)
    axes = principal_axes(points)
    if shape == "box":
        local = points @ axes
        lo, hi = local.min(axis=0), local.max(axis=0)
        half = np.maximum(0.5 * (hi - lo), 1e-6)
        return coal.Box(*(2.0 * half)), pin.SE3(axes, axes @ (0.5 * (lo + hi)))
    if shape == "capsule":
        radius, length, placement = capsule_along(points, axes[:, 0])
    else:
        radius, length, placement = tightest_capsule(points)
    return coal.Capsule(radius, length), placement


def principal_axes(points: np.ndarray) -> np.ndarray:
    """Rotation ``(3, 3)`` whose columns are the points' principal axes, largest variance
    first (a right-handed frame)."""
    centred = points - points.mean(axis=0)
    _, vectors = np.linalg.eigh(centred.T @ centred)
    axes = vectors[:, ::-1].copy()
    if np.linalg.det(axes) < 0.0:
        axes[:, 2] *= -1.0
    return axes


def enclosing_sphere(points: np.ndarray, iterations: int = 200) -> tuple[np.ndarray, float]:
    """Centre [m] and radius [m] of a small sphere enclosing ``points`` (Badoiu-Clarkson
    iterations from the AABB centre; the radius is exact for the centre returned)."""
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    best, best_r = centre.copy(), float(np.linalg.norm(points - centre, axis=1).max())
    for i in range(1, iterations + 1):
        far = points[int(np.argmax(((points - centre) ** 2).sum(axis=1)))]
        centre = centre + (far - centre) / (i + 1)
        r = float(np.linalg.norm(points - centre, axis=1).max())
        if r < best_r:
            best, best_r = centre.copy(), r
    return best, max(best_r, 1e-6)


def _enclosing_circle(xy: np.ndarray, iterations: int = 100) -> np.ndarray:
    """Centre of a small circle enclosing 2-D points ``xy`` (Badoiu-Clarkson)."""
    centre = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
    best, best_r = centre.copy(), float(((xy - centre) ** 2).sum(axis=1).max())
    for i in range(1, iterations + 1):
        far = xy[int(np.argmax(((xy - centre) ** 2).sum(axis=1)))]
        centre = centre + (far - centre) / (i + 1)
        r = float(((xy - centre) ** 2).sum(axis=1).max())
        if r < best_r:
            best, best_r = centre.copy(), r
    return best


def _frame_with_z(axis: np.ndarray) -> np.ndarray:
    """A rotation whose z column is the unit vector ``axis``."""
    z = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _capsule_on_axis(
    points: np.ndarray, axis: np.ndarray, radius_scales: np.ndarray | None = None
) -> tuple[float, float, float, pin.SE3]:
    """``(volume, radius, length, placement)`` of the smallest-volume capsule along ``axis``
    enclosing ``points``, over radii ``radius_scales`` times the smallest possible one."""
    R = _frame_with_z(axis)
    local = points @ R
    centre_xy = _enclosing_circle(local[:, :2], iterations=40)
    local = local - np.array([centre_xy[0], centre_xy[1], 0.0])
    d2 = (local[:, :2] ** 2).sum(axis=1)
    r_min = max(float(np.sqrt(d2.max())), 1e-6) * (1.0 + 1e-9)
    scales = np.ones(1) if radius_scales is None else np.asarray(radius_scales, dtype=float)
    radii = r_min * scales
    reach = np.sqrt(np.maximum(radii[:, None] ** 2 - d2[None, :], 0.0))
    lo = np.min(local[None, :, 2] + reach, axis=1)
    hi = np.max(local[None, :, 2] - reach, axis=1)
    length = np.maximum(hi - lo, 0.0)
    volume = np.pi * radii**2 * length + 4.0 / 3.0 * np.pi * radii**3
    i = int(np.argmin(volume))
    mid = 0.5 * (lo[i] + hi[i])
    origin = R @ np.array([centre_xy[0], centre_xy[1], mid])
    return float(volume[i]), float(radii[i]), float(length[i]), pin.SE3(R, origin)


def capsule_along(points: np.ndarray, axis: np.ndarray) -> tuple[float, float, pin.SE3]:
    """Radius [m], cylinder length [m] and placement (z along ``axis``) of the thinnest
    capsule along ``axis`` that encloses ``points``."""
    _, radius, length, placement = _capsule_on_axis(points, axis)
    return radius, length, placement


def _fibonacci_hemisphere(n: int) -> np.ndarray:
    """``n`` roughly uniform unit directions over the upper hemisphere ``(n, 3)``."""
    k = np.arange(n) + 0.5
    z = 1.0 - k / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def tightest_capsule(points: np.ndarray, directions: int = 120) -> tuple[float, float, pin.SE3]:
    """Radius [m], cylinder length [m] and placement of the enclosing capsule of smallest
    volume found over axis directions (principal axes, a Fibonacci hemisphere, then a local
    refinement of the best) and radii (1 to 2 times each direction's smallest)."""
    points = np.asarray(points, dtype=float)
    scales = np.linspace(1.0, 2.0, 21)
    candidates = [*principal_axes(points).T, *_fibonacci_hemisphere(directions)]
    fits = [_capsule_on_axis(points, a, scales) for a in candidates]
    k = int(np.argmin([f[0] for f in fits]))
    best, best_axis = fits[k], candidates[k]
    step = 0.1
    for _ in range(5):
        R = _frame_with_z(best_axis)
        for d in (R[:, 0], -R[:, 0], R[:, 1], -R[:, 1]):
            trial_axis = best_axis + step * d
            trial_axis /= np.linalg.norm(trial_axis)
            trial = _capsule_on_axis(points, trial_axis, scales)
            if trial[0] < best[0]:
                best, best_axis = trial, trial_axis
        step *= 0.5
    _, radius, length, placement = best
    return radius, length, placement
