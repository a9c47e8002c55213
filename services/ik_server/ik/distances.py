"""Signed distances of the checked collision pairs, their gradients, and bounds on how fast a
pair can close: shared by the comfort barrier (``barriers``) and the safety layer (``safety``).

Signed distance ``h`` [m]: positive apart, negative in penetration. coal gives the witness
points ``p1, p2`` (world) and the unit normal ``n`` from object 1 to object 2 (world; it keeps
this meaning in penetration, unlike ``p2 - p1``). Each witness point moves with its body,
``v_p = v_o + w x p`` with ``(v_o, w)`` the WORLD joint Jacobian (spatial velocity at the
world origin), so::

    g = dh/dq = [n^T J_v + (p x n)^T J_w]_(body 2) - [n^T J_v + (p x n)^T J_w]_(body 1)

exact for smooth shapes (spheres, capsules) by the envelope theorem, batched over pairs.

**Zero normal.** When two capsule axes cross (the deepest penetration), coal returns
``n = 0``, which would give ``g = 0``: no push at all. The normal is then replaced by a
closest-point direction between the shapes' *cores* (a capsule's or cylinder's axis segment,
a sphere's or any other shape's centre): ``s2 - s1`` of the closest points of the two cores,
or, when the cores meet too (crossed axes), the common perpendicular ``a1 x a2`` of the axes,
oriented from centre 1 to centre 2. Both are directions in which moving body 2 away from
body 1 separates them.

**Lever bounds.** ``lever[p, k]`` [m/rad] bounds ``|dh_p/dq_k|`` over *all* configurations:
a joint moving only one body of the pair moves its points by at most their distance from
the joint's origin, bounded by the sum of the joint-placement offsets along the chain plus
the geometry's offset and bounding radius (triangle inequality, whatever the rotations). A
joint moving both bodies rigidly cannot change their distance: 0. So a pair's distance
changes by at most ``sum_k lever[p, k] |dq_k|`` over any motion: the safety layer uses it to
skip pairs that cannot come within reach, before computing any gradient.

**Broad phase.** Each geometry has a bounding sphere (centre in the geometry frame, radius
[m]; exact for spheres, capsules, boxes and cylinders, a small enclosing sphere of the points
of convex shapes and meshes). With ``c`` the world centres and ``r`` the radii, for every pair
``lb = |c_2 - c_1| - r_1 - r_2 <= h`` (the spheres enclose the shapes, so the shapes are at
least as far apart as their spheres; vectorised over pairs). :meth:`PairDistances.distances`
with a threshold computes coal's exact distance only for pairs with ``lb`` below their
threshold (through pinocchio's active-pair mask, in one C++ loop) and reports the others at
``lb``. Since ``h >= lb``, a pair reported at its bound is at least its threshold away: callers
choose the threshold above every distance at which they act (the barrier's activation, the
safety layer's reach, a slack for one step's motion), so no pair that matters is skipped, and
``h < 0`` (contact) is never a bound: a threshold is > 0.

**Bounds carried over steps.** Given ``q``, :meth:`PairDistances.distances` needs no sphere at
all: by the lever bounds, ``h_p(q) >= h_p(q_p) - sum_k lever[p, k] |q_k - q_p,k|`` for the
configuration ``q_p`` where pair ``p`` was last computed exactly (the straight joint-space
path from ``q_p`` to ``q``; every active joint is 1-DoF, so ``q - q_p`` is that path's
displacement). That bound costs one ``(pairs, nv)`` product, where the spheres cost a read of
every geometry placement from pinocchio, and a pair only comes back to coal once the
motion since its last exact distance could have brought it within its threshold; the next
exact distance resets its reference. Its first step computes every pair exactly.
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin

from astro_teleop.common.collision_geometry import enclosing_sphere, mesh_points
from astro_teleop.common.robot_model import RobotModel
from astro_teleop.services.ik_server.ik import kernels

_I1 = np.array([1, 2, 0])
_I2 = np.array([2, 0, 1])
_ZERO_NORMAL = 0.5
"""A coal normal shorter than this is treated as missing (coal returns 0 or a unit vector)."""


class PairDistances:
    """Signed distances and gradients of the robot's checked pairs.

    Owns a ``pin.GeometryData``; geometry placements follow the ``pin.Data`` passed in.

    Attributes:
        pair_names: ``(geometry a, geometry b)`` of each checked pair (coal's object 1, 2).
        lever: ``(n_pairs, nv)`` bound on ``|dh/dq|`` over all configurations [m/rad].
        fallback_normals: how many gradients used the closest-point direction (zero normal).
        exact: mask of the pairs whose last :meth:`distances` is coal's exact distance (the
            others are the broad phase's lower bound).
        exact_count: how many pairs the last :meth:`distances` computed exactly.
        kernels: whether :meth:`gradients` runs its compiled kernel (else numpy).
    """

    def __init__(self, robot: RobotModel) -> None:
        self.model = robot.model
        self.geom_model = robot.collision_model
        self.geom_data = pin.GeometryData(self.geom_model)
        self.pair_names = list(robot.collision_pairs)
        self.n_pairs = len(self.pair_names)
        pairs = list(self.geom_model.collisionPairs)
        self.first = np.array([p.first for p in pairs], dtype=np.intp)
        self.second = np.array([p.second for p in pairs], dtype=np.intp)
        objects = self.geom_model.geometryObjects
        self.joint1 = np.array([objects[p.first].parentJoint for p in pairs], dtype=np.intp)
        self.joint2 = np.array([objects[p.second].parentJoint for p in pairs], dtype=np.intp)
        self.body_pair = np.zeros(self.n_pairs, dtype=np.intp)
        """Index of each pair's *body* pair (its two parent joints): geometries of one body
        share it."""
        if self.n_pairs:
            _, inverse = np.unique(
                np.stack([self.joint1, self.joint2], axis=1), axis=0, return_inverse=True
            )
            self.body_pair = inverse.reshape(-1)
        self.support = _support_matrix(self.model)
        self.lever = _lever_bounds(self.model, self.geom_model, pairs, self.support)
        s1, s2 = self.support[self.joint1], self.support[self.joint2]
        self.only1 = s1 * (1.0 - s2)
        """``(n_pairs, nv)``: 1 for velocities that move body 1 of the pair but not body 2."""
        self.only2 = s2 * (1.0 - s1)
        """Same for body 2. A velocity moving both bodies rigidly does not change ``h``."""
        self.side = self.only2 - self.only1
        """``(n_pairs, nv)``: +1 for velocities moving body 2 alone, -1 for body 1 alone."""
        self.results = list(self.geom_data.distanceResults)
        for request in self.geom_data.distanceRequests:
            request.enable_signed_distance = True
        self.fallback_normals = 0
        spheres = [_bounding_sphere(o.geometry) for o in objects]
        self.sphere_centre = np.array([c for c, _ in spheres]).reshape(-1, 3)
        """``(n_geometries, 3)``: bounding-sphere centres in each geometry's frame [m]."""
        self.sphere_radius = np.array([r for _, r in spheres])
        """``(n_geometries,)``: bounding-sphere radii [m]."""
        self.exact = np.ones(self.n_pairs, dtype=bool)
        self.exact_count = self.n_pairs
        self._active: np.ndarray | None = None
        """The mask of pairs last activated in pinocchio (None: all, from construction)."""
        self._mask = np.zeros((len(objects), len(objects)), dtype=bool)
        self._centres: np.ndarray | None = None
        self._h_ref = np.full(self.n_pairs, -np.inf)
        """Exact distance [m] of each pair at its reference configuration :attr:`_q_ref`
        (``-inf``: none yet)."""
        self._q_ref = np.zeros((self.n_pairs, self.model.nv))
        """``(n_pairs, nv)``: configuration [rad] of each pair's last exact distance."""
        self.kernels = kernels.ENABLED_BY_DEFAULT

    def distances(
        self,
        data: pin.Data,
        within_m: np.ndarray | float | None = None,
        q: np.ndarray | None = None,
    ) -> np.ndarray:
        """Signed distance [m] of the checked pairs; needs forward kinematics in ``data``.

        Args:
            data: kinematics at the configuration.
            within_m: broad-phase threshold [m] (per pair, or one for all, > 0): pairs whose
                lower bound is below it get coal's exact distance, the others their bound
                (``<= h``, and ``>= within_m``). None: every pair exactly.
            q: the configuration [rad] of ``data``: the lower bound is then the one carried
                over from each pair's last exact distance (module docstring); without it,
                the bounding spheres'.
        """
        if self.n_pairs == 0:
            return np.zeros(0)
        if within_m is None:
            return self.exact_where(data, np.ones(self.n_pairs, dtype=bool), None, q)
        if q is None:
            pin.updateGeometryPlacements(self.model, data, self.geom_model, self.geom_data)
            self._centres = None
            bound = self.lower_bounds()
        else:
            bound = self.carried_bound(q)
        return self.exact_where(data, bound < within_m, bound, q)

    def carried_bound(self, q: np.ndarray) -> np.ndarray:
        """Lower bound [m] on each pair's distance at ``q`` [rad], carried over from its last
        exact distance by the lever bounds (module docstring); ``-inf`` before the first."""
        return self._h_ref - (self.lever * np.abs(q - self._q_ref)).sum(axis=1)

    def exact_where(
        self, data: pin.Data, need: np.ndarray, bound: np.ndarray | None, q: np.ndarray | None
    ) -> np.ndarray:
        """Distances [m]: coal's exact one for the pairs of mask ``need``, ``bound`` (a lower
        bound, reused as the output) for the others. With ``q`` [rad], the exact distances
        become the pairs' references for :meth:`carried_bound`."""
        pin.updateGeometryPlacements(self.model, data, self.geom_model, self.geom_data)
        self._centres = None
        results = self.results
        if bound is None or need.all():
            self._set_active(np.ones(self.n_pairs, dtype=bool))
            pin.computeDistances(self.geom_model, self.geom_data)
            h = np.array([r.min_distance for r in results])
            idx = None
        else:
            self._set_active(need)
            pin.computeDistances(self.geom_model, self.geom_data)
            idx = need.nonzero()[0]
            h = bound
            if idx.size:
                h[idx] = [results[k].min_distance for k in idx]
        if q is not None:
            if idx is None:
                self._h_ref[:] = h
                self._q_ref[:] = q
            elif idx.size:
                self._h_ref[idx] = h[idx]
                self._q_ref[idx] = q
        self.exact = need
        self.exact_count = self.n_pairs if idx is None else int(idx.size)
        return h

    def sphere_centres(self) -> np.ndarray:
        """World centres ``(n_geometries, 3)`` [m] of the bounding spheres at the geometry
        placements of the last :meth:`distances`."""
        if self._centres is None:
            H = np.array([M.homogeneous for M in self.geom_data.oMg])
            self._centres = np.einsum("gij,gj->gi", H[:, :3, :3], self.sphere_centre) + H[:, :3, 3]
        return self._centres

    def lower_bounds(self) -> np.ndarray:
        """Sphere lower bound ``|c_2 - c_1| - r_1 - r_2 <= h`` [m] of every pair, at the
        geometry placements of the last :meth:`distances`."""
        centres = self.sphere_centres()
        gap = np.linalg.norm(centres[self.second] - centres[self.first], axis=1)
        return gap - self.sphere_radius[self.first] - self.sphere_radius[self.second]

    def _set_active(self, need: np.ndarray) -> None:
        """Activate exactly the pairs of mask ``need`` in pinocchio's collision-pair mask: the
        pairs that changed since the last call, one by one (a few from one step to the next),
        or the whole mask at once when many did."""
        active = self._active
        changed = np.arange(self.n_pairs) if active is None else (need != active).nonzero()[0]
        if changed.size > self.n_pairs // 4:
            mask = self._mask
            mask[:] = False
            mask[self.first[need], self.second[need]] = True
            mask[self.second[need], self.first[need]] = True
            self.geom_data.setActiveCollisionPairs(self.geom_model, mask, True)
        else:
            gd = self.geom_data
            for k in changed.tolist():
                if need[k]:
                    gd.activateCollisionPair(k)
                else:
                    gd.deactivateCollisionPair(k)
        self._active = need.copy()

    def in_contact(self, h: np.ndarray) -> np.ndarray:
        """Mask of the pairs whose two *bodies* touch: some geometry pair of the same two
        bodies has ``h < 0`` [m]. Contact is a property of the bodies: a second geometry of
        a body already in contact deepens the same contact."""
        penetrating = h < 0.0
        if not penetrating.any():
            return penetrating
        touching = np.zeros(int(self.body_pair.max()) + 1, dtype=bool)
        touching[self.body_pair[penetrating]] = True
        return touching[self.body_pair]

    def gradients(self, data: pin.Data, pairs: np.ndarray) -> np.ndarray:
        """``dh/dq`` of the given pairs (rows, shape ``(len(pairs), nv)``) [m/rad].

        Requires :meth:`distances` and ``pin.computeJointJacobians`` for the same ``q``.
        """
        if len(pairs) == 0:
            return np.zeros((0, self.model.nv))
        results = self.results
        n = len(pairs)
        # Rows [n, p_1] of coal's normal and witness point 1, then [n, p_1 x n]: the row that
        # maps a world joint twist to the approach of the witness points. It is the same for
        # both points (p_2 = p_1 + h n and n x n = 0), so body 2 adds it, body 1 subtracts it.
        W = np.concatenate(
            [a for r in map(results.__getitem__, pairs) for a in (r.normal, r.getNearestPoint1())]
        ).reshape(n, 6)
        N, P = W[:, :3], W[:, 3:]
        if float((N * N).sum(axis=1).min()) < _ZERO_NORMAL**2:
            for row in np.flatnonzero((N * N).sum(axis=1) < _ZERO_NORMAL**2):
                N[row] = self.core_direction(int(pairs[row]))
                self.fallback_normals += 1
        if self.kernels:
            G = np.empty((n, self.model.nv))
            kernels.gradient_rows(W, data.J, self.side[pairs], G)
            return G
        W[:, 3:] = P[:, _I1] * N[:, _I2] - P[:, _I2] * N[:, _I1]
        return (W @ data.J) * self.side[pairs]

    def core_direction(self, pair: int) -> np.ndarray:
        """Unit direction from body 1 to body 2 of ``pair`` from the closest points of the two
        shapes' cores (axis segments or centres), for when coal gives no normal."""
        segments = [
            _core_segment(self.geom_model.geometryObjects[g].geometry, self.geom_data.oMg[g])
            for g in (int(self.first[pair]), int(self.second[pair]))
        ]
        (a0, a1), (b0, b1) = segments
        s1, s2 = _closest_points(a0, a1, b0, b1)
        d = s2 - s1
        norm = float(np.linalg.norm(d))
        if norm > 1e-9:
            return d / norm
        d = np.cross(a1 - a0, b1 - b0)
        centres = 0.5 * (b0 + b1) - 0.5 * (a0 + a1)
        if np.linalg.norm(d) < 1e-12:
            d = centres if np.linalg.norm(centres) > 1e-12 else np.array([0.0, 0.0, 1.0])
        elif float(d @ centres) < 0.0:
            d = -d
        return d / np.linalg.norm(d)


def _support_matrix(model: pin.Model) -> np.ndarray:
    """``support[j, k] = 1`` if velocity ``k`` moves joint ``j`` (in its kinematic support)."""
    support = np.zeros((model.njoints, model.nv))
    for j in range(1, model.njoints):
        for a in model.supports[j]:
            if a > 0:
                idx, nv = model.joints[a].idx_v, model.joints[a].nv
                support[j, idx : idx + nv] = 1.0
    return support


def _reach_from(model: pin.Model, joint: int, target: int) -> float:
    """Upper bound [m] of the distance from ``joint``'s origin to ``target``'s origin (an
    descendant of it, or itself): the sum of the joint-placement offsets between them."""
    total = 0.0
    j = target
    while j != joint and j > 0:
        total += float(np.linalg.norm(model.jointPlacements[j].translation))
        j = model.parents[j]
    return total


def _geometry_radius(obj: pin.GeometryObject) -> float:
    """Upper bound [m] of the distance of the geometry's points from its parent joint's origin."""
    shape = obj.geometry
    shape.computeLocalAABB()
    centre = np.asarray(shape.aabb_center, dtype=float)
    return float(
        np.linalg.norm(obj.placement.translation + obj.placement.rotation @ centre)
        + shape.aabb_radius
    )


def _lever_bounds(
    model: pin.Model, geom_model: pin.GeometryModel, pairs: list, support: np.ndarray
) -> np.ndarray:
    """``lever[p, k]``: bound on ``|dh_p/dq_k|`` over all configurations [m/rad] (or [m/m])."""
    objects = geom_model.geometryObjects
    lever = np.zeros((len(pairs), model.nv))
    for p, pair in enumerate(pairs):
        sides = [objects[pair.first], objects[pair.second]]
        joints = [o.parentJoint for o in sides]
        for k in range(1, model.njoints):
            moves = [bool(support[j, model.joints[k].idx_v]) if j > 0 else False for j in joints]
            if moves[0] == moves[1]:
                continue
            side = 0 if moves[0] else 1
            if model.joints[k].shortname().startswith("JointModelP"):
                bound = 1.0  # a prismatic joint moves every point by its own travel
            else:
                bound = _reach_from(model, k, joints[side]) + _geometry_radius(sides[side])
            lever[p, model.joints[k].idx_v] = bound
    return lever


def _bounding_sphere(shape: object) -> tuple[np.ndarray, float]:
    """Centre (geometry frame) [m] and radius [m] of a sphere enclosing ``shape``."""
    zero = np.zeros(3)
    if isinstance(shape, coal.Sphere):
        return zero, float(shape.radius)
    if isinstance(shape, coal.Capsule):
        return zero, float(shape.radius + shape.halfLength)
    if isinstance(shape, coal.Cylinder):
        return zero, float(np.hypot(shape.radius, shape.halfLength))
    if isinstance(shape, coal.Box):
        return zero, float(np.linalg.norm(shape.halfSide))
    if isinstance(shape, coal.ConvexBase | coal.BVHModelBase):
        centre, radius = enclosing_sphere(mesh_points(shape))
        return centre, radius * (1.0 + 1e-9) + 1e-9
    shape.computeLocalAABB()
    return np.asarray(shape.aabb_center, dtype=float), float(shape.aabb_radius)


def _core_segment(shape: object, placement: pin.SE3) -> tuple[np.ndarray, np.ndarray]:
    """World end points of a shape's core: the axis segment of a capsule or cylinder, else
    the centre twice."""
    centre = np.asarray(placement.translation, dtype=float)
    half = getattr(shape, "halfLength", None)
    if half is None:
        return centre, centre
    axis = np.asarray(placement.rotation, dtype=float)[:, 2] * float(half)
    return centre - axis, centre + axis


def _closest_points(
    a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closest points of segments ``[a0, a1]`` and ``[b0, b1]`` (either may be a point)."""
    u, v, w = a1 - a0, b1 - b0, a0 - b0
    uu, vv, uv, uw, vw = u @ u, v @ v, u @ v, u @ w, v @ w
    eps = 1e-18
    denom = uu * vv - uv * uv
    if uu < eps:
        s = 0.0
    elif denom <= eps * max(uu * vv, eps):
        s = float(np.clip(-uw / uu, 0.0, 1.0))  # parallel: any point; take b0's projection
    else:
        s = float(np.clip((uv * vw - vv * uw) / denom, 0.0, 1.0))
    t = 0.0 if vv < eps else float(np.clip((uv * s + vw) / vv, 0.0, 1.0))
    if uu >= eps:
        s = float(np.clip((uv * t - uw) / uu, 0.0, 1.0))
    return a0 + s * u, b0 + t * v
