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

The barrier is the *comfort* layer: a cost, so a strong enough task can push through it. The
guarantee beneath it is the safety layer (``safety``), a hard constraint no weight overpowers.
Distances and gradients come from :class:`~.distances.PairDistances`.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from astro_teleop.common.robot_model import RobotModel
from astro_teleop.services.ik_server.ik import kernels
from astro_teleop.services.ik_server.ik.distances import PairDistances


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
    """The relaxed barrier's QP terms on the robot's checked pairs.

    Args:
        robot: the loaded robot (barrier parameters in ``config.collision``).
        pairs: the pair distances to use (shared with the safety layer); a new one if None.

    Attributes:
        pairs: the :class:`PairDistances` (distances, gradients).
        pair_names: ``(geometry a, geometry b)`` of each checked pair (coal's object 1, 2).
        activation_m, margin_m, delta_m, mu, horizon_s: barrier parameters from the config.
    """

    def __init__(self, robot: RobotModel, pairs: PairDistances | None = None) -> None:
        self.pairs = PairDistances(robot) if pairs is None else pairs
        self.model = robot.model
        cfg = robot.config.collision
        self.activation_m = cfg.activation_distance_m
        self.margin_m = cfg.safety_margin_m
        self.delta_m = cfg.barrier.relaxation_m
        self.mu = cfg.barrier.weight
        self.horizon_s = cfg.barrier.horizon_s
        self.pair_names = self.pairs.pair_names
        self.n_pairs = self.pairs.n_pairs
        self.kernels = kernels.ENABLED_BY_DEFAULT
        """Whether :meth:`qp_terms` runs its compiled kernel (else numpy)."""

    def distances(self, data: pin.Data) -> np.ndarray:
        """Signed distance [m] of every checked pair (see :meth:`PairDistances.distances`)."""
        return self.pairs.distances(data)

    def gradients(self, data: pin.Data, pairs: np.ndarray) -> np.ndarray:
        """``dh/dq`` of the given pairs [m/rad] (see :meth:`PairDistances.gradients`)."""
        return self.pairs.gradients(data, pairs)

    def cost(self, h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``B(h - m)``, ``B'``, ``B''`` per pair: the relaxed barrier shifted by the safety
        margin ``m`` (activation distance ``d_a`` still measured in ``h``)."""
        m = self.margin_m
        return relaxed_barrier(np.asarray(h) - m, self.mu, self.activation_m - m, self.delta_m)

    def active(self, h: np.ndarray, exclude: np.ndarray | None = None) -> np.ndarray:
        """Indices of the pairs within the activation distance, except the ``exclude`` mask
        (bodies in contact, which the safety layer's recovery moves instead)."""
        near = h < self.activation_m
        return np.flatnonzero(near if exclude is None else near & ~exclude)

    def qp_terms(
        self,
        data: pin.Data,
        h: np.ndarray,
        G: np.ndarray | None = None,
        exclude: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Active pairs and their contribution to the QP ``1/2 x^T P x + c^T x``.

        Returns ``(active, G, P_add, c_add)``: indices of pairs with ``h < d_a`` (not in the
        ``exclude`` mask), their gradient rows (``G`` if given, rows of the active pairs in
        order, else computed), ``P_add = tau^2 G^T diag(B'') G`` and ``c_add = tau G^T B'``.
        """
        active = self.active(h, exclude)
        nv = self.model.nv
        if active.size == 0:
            return active, np.zeros((0, nv)), np.zeros((nv, nv)), np.zeros(nv)
        if G is None:
            G = self.gradients(data, active)
        m = self.margin_m
        if self.kernels:
            P_add, c_add = np.zeros((nv, nv)), np.zeros(nv)
            kernels.barrier_qp(
                G, h[active] - m, self.mu, self.activation_m - m, self.delta_m,
                self.horizon_s, P_add, c_add,
            )  # fmt: skip
            return active, G, P_add, c_add
        slope, curv = barrier_slope_curvature(
            h[active] - m, self.mu, self.activation_m - m, self.delta_m
        )
        tau = self.horizon_s
        P_add = (tau * tau) * (G.T * curv) @ G
        c_add = tau * (G.T @ slope)
        return active, G, P_add, c_add
