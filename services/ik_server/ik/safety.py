r"""Safety layer: a hard, braking-aware distance constraint on every pair within reach.

The relaxed barrier (``barriers``) is a cost, so a strong enough task (the hand-offset lock,
a saturated orientation error) can push a pair through it. Beneath it, this layer adds one
linear inequality per pair that could otherwise come within the floor ``h_s``
(``collision.safety_floor_m``) during this step, the bridge's one-step lead and a stop:

**The constraint.** With ``x`` this step's joint velocity [rad/s], ``dt`` [s], ``g = dh/dq``
[m/rad], ``a_k`` each joint's acceleration limit [rad/s^2] and ``gamma``
(``collision.safety_gain``), the predicted clearance after this step, one more step at ``x``
(the bridge's lead) and a stop of every joint at ``a_k`` is bounded below by::

    C(x) = gamma (h - h_s) + dt g x + sum_k phi_k(x_k),
    phi_k(x) = min(0, g_k S_k(x)),      S_k(x) = x dt + x |x| / (2 a_k)

``S_k`` is joint ``k``'s travel during the lead and the stop. ``phi_k`` keeps only the
approaching contributions: a joint moving the pair apart gets no credit for the stop, since
it may stop first. That makes the bound hold along the *whole* stop path, not only at its end.
The layer asks for ``C(x) >= 0``.

``phi_k`` is concave: ``-|g_k| (x dt + x^2 / (2 a_k))`` on the approaching side, 0 on the
other, with its slope falling through 0. The constraint is therefore convex. Over the joint's
bounds ``[l_k, u_k]`` (which already hold the acceleration limit ``|x - x_prev| <= a dt``) it
is replaced by its chord, which lies below it, so the linear row is an inner approximation
(it allows less, never more). The chord error is at most ``|g_k| (u_k - l_k)^2 / (8 a_k)``,
about 0.04 mm for a 0.5 m lever at 10 rad/s^2 and 4 ms. Per pair, in m/s::

    (g + sigma / dt) x >= -(gamma (h - h_s) + sum_k beta_k) / dt   (below h_s: at most v_sep)

with ``sigma_k, beta_k`` the chord's slope and intercept. The row is normalised to a unit
gradient. Below the floor (only there) the demand is capped at ``v_sep``
(``collision.separation_speed_m_s``), so the layer separates the pair at a bounded speed.

**Why it is safe.** Suppose step ``k`` met ``C >= 0`` for every pair. At step ``k + 1``
braking every joint by ``a dt`` (towards rest) is in the bounds: the acceleration limit allows
it, and the position envelopes of ``limits`` were built for it. It is also the first step of
the stop that step ``k`` checked, so no joint's approaching travel grows and every pair's
``C`` stays ``>= 0``. A feasible point therefore exists at every step, for all pairs, joint
limits and the acceleration limit at once (to first order in ``h``: the floor takes the
curvature of ``h`` over a step and the chord error). The robot can always stop without
going below the floor, and that includes the bridge's own brake to a hold. Commanded
accelerations stay within the limit, so the bridge executes the commands as sent.

**Slack.** Every row gets a slack ``s >= 0`` with linear cost ``rho s``: an exact penalty,
which gives the hard constraint's solution whenever one exists, if ``rho`` exceeds the row's
multiplier. The multiplier of a unit row is at most ``|grad f(x*)| <= |c| + |P| |x|_max``.
``rho`` is ``safety_penalty_factor`` times that bound, recomputed each step from the QP, so
no task weight can outweigh it. The QP is therefore always feasible. Where the constraint
cannot hold (starts in penetration, beyond a joint limit that blocks the way out), the slack
measures the violation and the solver minimises it.

**Contact (no dead ends).** Two bodies in contact (some geometry pair of theirs at
``h < 0``: a start in penetration) get no rows and no barrier: near a joint-limit corner the
local gradient can point out of the limits, where no separating step exists, and a deep
penetration may need to go deeper before it comes out. Instead the joints that move them
follow a recovery towards the neutral posture (contact-free, checked by the loader) at the
bounded speed ``v_r`` (``ik.recovery_speed_rad_s``), with weight ``w_r``
(``collision.recovery_weight``), ramped within the acceleration limit. All other pairs keep
their rows, so the recovery makes no new contact. Once the bodies are apart, the rows take
over again.

**Pairs within reach.** A pair can close by at most ``sum_k lever[p, k] T_k`` (see
``distances``), with ``T_k`` the worst travel of joint ``k`` within its bounds during the
step, the lead and a stop. Pairs farther than that cannot reach the floor and get no
gradient. Rows that no ``x`` within the bounds can violate are dropped too. The broad phase
(:meth:`SelfCollisionSafety.broad_phase_m`) computes exact distances only below that reach
(or the barrier's activation) plus one step's motion; the pairs above it are reported at a
lower bound that is itself above the threshold, so the test here, run on the bound, finds
them out of reach exactly as it would on the exact distance. Contact (``h < 0``) is always
an exact distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from astro_teleop.common.robot_model import RobotModel
from astro_teleop.services.ik_server.ik import kernels
from astro_teleop.services.ik_server.ik.distances import PairDistances

_RECOVERY_GAIN_PER_S = 20.0
"""Gain [1/s] of the recovery towards the neutral posture (then capped at ``v_r``)."""


@dataclass
class SafetyRows:
    """Rows ``A x >= b`` of the safety layer (unit rows, [m/s]) and their slack weights."""

    pairs: np.ndarray
    """Pair index of each row."""
    A: np.ndarray
    """``(rows, nv)`` unit-norm rows [1]."""
    b: np.ndarray
    """Right-hand sides [m/s]."""

    @property
    def size(self) -> int:
        """Number of rows."""
        return int(self.pairs.size)


class SelfCollisionSafety:
    """The hard, braking-aware distance constraint on the pairs within reach.

    Args:
        robot: the loaded robot (``config.collision`` floor, gain, separation speed, penalty).
        pairs: the shared pair distances.
        a_max: acceleration limits of the stop [rad/s^2] (those the IK's commands respect).
    """

    def __init__(self, robot: RobotModel, pairs: PairDistances, a_max: np.ndarray) -> None:
        cfg = robot.config.collision
        self.pairs = pairs
        self.floor_m = cfg.safety_floor_m
        self.gain = cfg.safety_gain
        self.separation_speed_m_s = cfg.separation_speed_m_s
        self.penalty_factor = cfg.safety_penalty_factor
        self.a_max = np.asarray(a_max, dtype=float)
        self.q_neutral = robot.q_neutral.copy()
        self.v_rec = np.minimum(robot.config.ik.recovery_speed_rad_s, robot.v_max)
        self.recovery_weight = cfg.recovery_weight
        self.empty = SafetyRows(np.zeros(0, dtype=np.intp), np.zeros((0, robot.nv)), np.zeros(0))
        self.kernels = kernels.ENABLED_BY_DEFAULT
        """Whether :meth:`broad_phase` and :meth:`rows` run their compiled kernels."""
        self.broad_phase_on = True
        """False: :meth:`broad_phase` asks for every pair's exact distance (an ablation)."""

    def reach_m(self, lb: np.ndarray, ub: np.ndarray, dt_s: float) -> np.ndarray:
        """Per pair, a bound [m] on ``|g| T``: the most the linearised distance closes during
        this step, the lead and a stop for any ``x`` within ``[lb, ub]`` [rad/s], with the
        lever bounds of :class:`PairDistances` (which bound the exact gradients :meth:`rows`
        filters with, at every configuration)."""
        v = np.maximum(np.abs(lb), np.abs(ub))
        travel = v * (2.0 * dt_s + v / (2.0 * self.a_max))
        return self.pairs.lever @ travel

    def broad_phase_m(
        self,
        activation_m: float,
        lb: np.ndarray,
        ub: np.ndarray,
        dt_s: float,
        reach_m: np.ndarray | None = None,
    ) -> np.ndarray:
        """Per-pair broad-phase threshold [m] for :meth:`PairDistances.distances`: above every
        distance at which the barrier (``activation_m``) or this layer (:meth:`within_reach`)
        acts, plus the pair's largest closing over one step at the bounds (and 0.1 mm), so a
        pair reported at its lower bound gets neither a barrier term nor a row. ``reach_m``:
        this step's :meth:`reach_m`, if already computed."""
        v = np.maximum(np.abs(lb), np.abs(ub))
        if reach_m is None:
            reach_m = self.reach_m(lb, ub, dt_s)
        reach = self.floor_m + (reach_m + 1e-9) / self.gain
        step = self.pairs.lever @ (v * dt_s)
        return np.maximum(reach, activation_m) + step + 1e-4

    def broad_phase(
        self, activation_m: float, lb: np.ndarray, ub: np.ndarray, dt_s: float, q: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """This step's ``(reach [m], bound [m], need)`` per pair: :meth:`reach_m`, the bound
        carried from the pair's last exact distance (:meth:`PairDistances.carried_bound`),
        and whether that bound is below :meth:`broad_phase_m` (then the pair needs coal's
        exact distance: :meth:`PairDistances.exact_where`)."""
        pairs = self.pairs
        if self.kernels:
            n = pairs.n_pairs
            reach, bound, need = np.empty(n), np.empty(n), np.empty(n, dtype=np.bool_)
            kernels.broad_phase(
                lb, ub, dt_s, self.a_max, pairs.lever, self.floor_m, self.gain,
                activation_m, pairs._h_ref, pairs._q_ref, q, reach, bound, need,
            )  # fmt: skip
        else:
            reach = self.reach_m(lb, ub, dt_s)
            bound = pairs.carried_bound(q)
            need = bound < self.broad_phase_m(activation_m, lb, ub, dt_s, reach)
        if not self.broad_phase_on:
            need[:] = True
        return reach, bound, need

    def within_reach(
        self,
        h: np.ndarray,
        reach_m: np.ndarray,
        exclude: np.ndarray | None = None,
    ) -> np.ndarray:
        """Indices of the pairs that could reach the floor during this step, the lead and a
        stop, for any ``x`` within this step's bounds (``reach_m``, from :meth:`reach_m`; see
        the module docstring), except the ``exclude`` mask (bodies in contact: see
        :meth:`recovery_terms`). The rows of the pairs left out would all be dropped by
        :meth:`rows`' own test, which uses the exact gradients (bounded by the levers)."""
        if h.size == 0:
            return np.zeros(0, dtype=np.intp)
        near = self.gain * (h - self.floor_m) < reach_m + 1e-9
        return np.flatnonzero(near if exclude is None else near & ~exclude)

    def rows(
        self,
        pairs: np.ndarray,
        h: np.ndarray,
        G: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        dt_s: float,
    ) -> SafetyRows:
        """Rows for ``pairs`` (their distances ``h`` [m] and gradients ``G`` [m/rad]) over the
        bounds ``[lb, ub]`` [rad/s]; rows no ``x`` in the bounds can violate are dropped."""
        if pairs.size == 0:
            return self.empty
        if self.kernels:
            A = np.empty(G.shape)
            b = np.empty(pairs.size)
            kept = kernels.safety_rows(
                G, h, lb, ub, dt_s, self.a_max, self.floor_m, self.gain,
                self.separation_speed_m_s, A, b,
            )  # fmt: skip
            if kept.size == 0:
                return self.empty
            return SafetyRows(pairs[kept], A[: kept.size], b[: kept.size])
        # Cheap pre-filter with the exact gradients: C(x) >= gamma (h - h_s) - |G| T.
        v = np.maximum(np.abs(lb), np.abs(ub))
        travel = v * (2.0 * dt_s) + v * v / (2.0 * self.a_max)
        maybe = self.gain * (h - self.floor_m) < np.abs(G) @ travel + 1e-9
        if not maybe.all():
            pairs, h, G = pairs[maybe], h[maybe], G[maybe]
            if pairs.size == 0:
                return self.empty
        sigma, beta = self._stop_chords(G, lb, ub, dt_s)
        A = G + sigma * (1.0 / dt_s)
        b = -(self.gain * (h - self.floor_m) + beta.sum(axis=1)) / dt_s
        below = h < self.floor_m
        if below.any():
            b[below] = np.minimum(b[below], self.separation_speed_m_s)
        norm = np.linalg.norm(A, axis=1)
        worst = np.minimum(A * lb, A * ub).sum(axis=1)
        keep = (worst < b) & (norm > 1e-9)
        if not keep.any():
            return self.empty
        inv = 1.0 / norm[keep]
        return SafetyRows(pairs[keep], A[keep] * inv[:, None], b[keep] * inv)

    def _stop_chords(
        self, G: np.ndarray, lb: np.ndarray, ub: np.ndarray, dt_s: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Chord slope ``sigma`` [m/(rad/s)] and intercept ``beta`` [m] of each ``phi_k`` over
        ``[lb_k, ub_k]`` (shape ``(pairs, nv)``): ``phi_k(x) >= sigma_k x + beta_k`` there."""
        phi_lo = self._phi(G, lb, dt_s)
        phi_hi = self._phi(G, ub, dt_s)
        width = ub - lb
        wide = width > 1e-12
        sigma = np.where(wide, (phi_hi - phi_lo) / np.where(wide, width, 1.0), 0.0)
        beta = phi_lo - sigma * lb
        return sigma, beta

    def _phi(self, G: np.ndarray, x: np.ndarray, dt_s: float) -> np.ndarray:
        """``phi_k(x_k) = min(0, g_k (x dt + x |x| / (2 a_k)))`` per pair and joint [m]."""
        travel = x * dt_s + x * np.abs(x) / (2.0 * self.a_max)
        return np.minimum(G * travel, 0.0)

    def recovery_terms(
        self, q: np.ndarray, contact: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The recovery out of a contact as ``(P_diag, c, joints)`` of ``1/2 x^T P x + c^T x``:
        ``w_r |v_des - x|^2`` on the joints that move a pair in ``contact`` (mask), with
        ``v_des = clip(K (q_neutral - q), -v_r, v_r)`` [rad/s] (``K = 1 / (4 dt)``-like
        stiffness: 20 /s) towards the neutral posture."""
        joints = (self.pairs.lever[contact] > 0.0).any(axis=0)
        v_des = np.clip(_RECOVERY_GAIN_PER_S * (self.q_neutral - q), -self.v_rec, self.v_rec)
        w = self.recovery_weight * joints
        return 2.0 * w, -2.0 * w * v_des, joints

    def slack_weights(
        self, rows: SafetyRows, P: np.ndarray, c: np.ndarray, lb: np.ndarray, ub: np.ndarray
    ) -> np.ndarray:
        """Exact-penalty weight [cost/(m/s)] of each row's slack: ``safety_penalty_factor``
        times ``|c| + |P|_F |x|_max``, a bound on the multiplier of a unit row."""
        x_max = float(np.linalg.norm(np.maximum(np.abs(lb), np.abs(ub))))
        bound = float(np.linalg.norm(c)) + float(np.linalg.norm(P)) * x_max
        return np.full(rows.size, self.penalty_factor * max(bound, 1.0))
