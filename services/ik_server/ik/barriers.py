"""Relaxed log barrier on the signed distances of the checked collision pairs.

Barrier function (per pair, of the signed distance ``h`` [m]; ``mu`` weight, ``d_a``
activation distance, ``delta`` relaxation threshold, ``0 < delta < d_a``)::

    b(h)  = mu [ -ln(h / d_a) + 2 (h / d_a - 1) - ((h / d_a)^2 - 1) / 2 ]   delta <= h < d_a
    b'(h) = -mu (d_a - h)^2 / (h d_a^2)            b''(h) = mu (1 / h^2 - 1 / d_a^2)
    b(h)  = 0                                                                h >= d_a
    B(h)  = b(delta) + b'(delta) (h - delta) + b''(delta) (h - delta)^2 / 2   h < delta

i.e. a log barrier whose polynomial correction makes value, slope and curvature vanish at
``d_a`` (pairs farther than ``d_a`` contribute nothing, so free motion is unaffected), relaxed
below ``delta`` by its own second-order Taylor expansion (Feller & Ebenbauer 2016; Grandia
2019): ``B`` is C2, convex, decreasing, finite everywhere and defined in penetration
(``h < 0``), where its slope keeps pushing the shapes apart.

In the QP (variable ``qdot`` [rad/s]) the barrier is expanded at the predicted distance after
the look-ahead ``tau`` [s], ``h(q + tau qdot) ~ h + tau g qdot`` with ``g = dh/dq``
(Gauss-Newton: the curvature of ``h`` is dropped)::

    B~(qdot) = B(h) + tau B'(h) g qdot + tau^2 B''(h) (g qdot)^2 / 2

Signed distance gradient: coal gives the witness points ``p1, p2`` (world) and the unit
normal ``n`` from object 1 to object 2 (world; it keeps this meaning in penetration, unlike
``p2 - p1``). Each witness point moves with its body, ``v_p = v_o + w x p`` with ``(v_o, w)``
the WORLD joint Jacobian (spatial velocity at the world origin), so
``g = [n^T J_v + (p x n)^T J_w]_(body 2) - [n^T J_v + (p x n)^T J_w]_(body 1)``: exact for
smooth shapes (spheres, capsules) by the envelope theorem, batched over the active pairs.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from astro_teleop.common.robot_model import RobotModel

_I1 = np.array([1, 2, 0])
_I2 = np.array([2, 0, 1])


def relaxed_barrier(
    h: np.ndarray, mu: float, activation_m: float, delta_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Value ``B(h)`` [cost], slope ``B'(h)`` [cost/m] and curvature ``B''(h)`` [cost/m^2].

    Vectorised over ``h`` [m]; see the module docstring for the formula. With
    ``x = max(h, delta)`` and ``dh = h - x = min(h - delta, 0)``, the relaxed branch is the
    Taylor expansion at ``x`` in ``dh``, so one expression covers both branches.
    """
    h = np.asarray(h, dtype=float)
    d_a = activation_m
    x = np.maximum(h, delta_m)
    inv_x = 1.0 / x
    r = x * (1.0 / d_a)
    dh = h - x
    slope_x = (-mu / (d_a * d_a)) * (d_a - x) ** 2 * inv_x
    curv = mu * (inv_x * inv_x - 1.0 / (d_a * d_a))
    value = mu * (-np.log(r) + 2.0 * (r - 1.0) - 0.5 * (r * r - 1.0))
    value += dh * (slope_x + 0.5 * curv * dh)
    slope = slope_x + curv * dh
    near = h < d_a
    return value * near, slope * near, curv * near


def barrier_slope_curvature(
    h: np.ndarray, mu: float, activation_m: float, delta_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(B'(h), B''(h))`` for distances already below the activation distance (QP hot path)."""
    d_a = activation_m
    x = np.maximum(h, delta_m)
    inv_x = 1.0 / x
    curv = mu * (inv_x * inv_x - 1.0 / (d_a * d_a))
    slope = (-mu / (d_a * d_a)) * (d_a - x) ** 2 * inv_x + curv * (h - x)
    return slope, curv


class SelfCollisionBarrier:
    """Signed distances of the robot's checked pairs, their gradients and QP terms.

    Owns a ``pin.GeometryData``; geometry placements follow the ``pin.Data`` passed in.

    Attributes:
        pair_names: ``(geometry a, geometry b)`` of each checked pair (coal's object 1, 2).
        activation_m, delta_m, mu, horizon_s: barrier parameters from the robot config.
    """

    def __init__(self, robot: RobotModel) -> None:
        self.model = robot.model
        self.geom_model = robot.collision_model
        self.geom_data = pin.GeometryData(self.geom_model)
        cfg = robot.config.collision
        self.activation_m = cfg.activation_distance_m
        self.margin_m = cfg.safety_margin_m
        self.delta_m = cfg.barrier.relaxation_m
        self.mu = cfg.barrier.weight
        self.horizon_s = cfg.barrier.horizon_s
        self.pair_names = list(robot.collision_pairs)
        self.n_pairs = len(self.pair_names)
        pairs = list(self.geom_model.collisionPairs)
        objects = self.geom_model.geometryObjects
        self.joint1 = np.array([objects[p.first].parentJoint for p in pairs], dtype=np.intp)
        self.joint2 = np.array([objects[p.second].parentJoint for p in pairs], dtype=np.intp)
        # support[j, k] = 1 if velocity k moves joint j (k is in j's kinematic support).
        support = np.zeros((self.model.njoints, self.model.nv))
        for j in range(1, self.model.njoints):
            for a in self.model.supports[j]:
                if a > 0:
                    idx, nv = self.model.joints[a].idx_v, self.model.joints[a].nv
                    support[j, idx : idx + nv] = 1.0
        self.support = support
        self.results = list(self.geom_data.distanceResults)
        for request in self.geom_data.distanceRequests:
            request.enable_signed_distance = True

    def distances(self, data: pin.Data) -> np.ndarray:
        """Signed distance [m] of every checked pair (negative in penetration).

        Requires forward kinematics in ``data`` (``data.oMi``).
        """
        if self.n_pairs == 0:
            return np.zeros(0)
        pin.updateGeometryPlacements(self.model, data, self.geom_model, self.geom_data)
        pin.computeDistances(self.geom_model, self.geom_data)
        return np.array([r.min_distance for r in self.results])

    def cost(self, h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``B(h - m)``, ``B'``, ``B''`` per pair: the relaxed barrier shifted by the safety
        margin ``m`` (activation distance ``d_a`` still measured in ``h``)."""
        m = self.margin_m
        return relaxed_barrier(np.asarray(h) - m, self.mu, self.activation_m - m, self.delta_m)

    def gradients(self, data: pin.Data, pairs: np.ndarray) -> np.ndarray:
        """``dh/dq`` of the given pairs (rows, shape ``(len(pairs), nv)``) [m/rad].

        Requires :meth:`distances` and ``pin.computeJointJacobians`` for the same ``q``.
        """
        results = self.results
        W = np.array(
            [
                (r.normal, r.getNearestPoint1(), r.getNearestPoint2())
                for r in map(results.__getitem__, pairs)
            ]
        )
        N = W[:, 0]
        # p x n for both witness points at once (rows: body 1 points, then body 2 points).
        Pts = W[:, 1:].reshape(-1, 3)
        N2 = np.repeat(N, 2, axis=0)
        C = Pts[:, _I1] * N2[:, _I2] - Pts[:, _I2] * N2[:, _I1]
        J = data.J
        A = N @ J[:3]
        CJ = C @ J[3:]
        return (A + CJ[1::2]) * self.support[self.joint2[pairs]] - (A + CJ[0::2]) * self.support[
            self.joint1[pairs]
        ]

    def qp_terms(
        self, data: pin.Data, h: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Active pairs and their contribution to the QP ``1/2 x^T P x + c^T x``.

        Returns ``(active, G, P_add, c_add)``: indices of pairs with ``h < d_a``, their
        gradient rows, ``P_add = tau^2 G^T diag(B'') G`` and ``c_add = tau G^T B'``.
        """
        active = np.flatnonzero(h < self.activation_m)
        nv = self.model.nv
        if active.size == 0:
            return active, np.zeros((0, nv)), np.zeros((nv, nv)), np.zeros(nv)
        G = self.gradients(data, active)
        m = self.margin_m
        slope, curv = barrier_slope_curvature(
            h[active] - m, self.mu, self.activation_m - m, self.delta_m
        )
        tau = self.horizon_s
        P_add = (tau * tau) * (G.T * curv) @ G
        c_add = tau * (G.T @ slope)
        return active, G, P_add, c_add
