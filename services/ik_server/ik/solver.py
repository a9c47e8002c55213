"""One IK step: stack tasks, damping, the comfort barrier, limits and the safety layer, solve.

Per control step, with ``x = qdot`` [rad/s] and a slack ``s`` [m/s] per safety row::

    minimise  sum_i |K_i e_i - J_i S_i x|^2_{W_i} + x^T W x + sum_j B~_j(x) + rho^T s
    s.t.      lb <= x <= ub                           (limits: position, velocity, acceleration)
              A x + s >= b,  s >= 0                   (safety: braking-aware distance rows)

* ``e_i`` the (saturated) error of task ``i``, ``J_i S_i`` its selected Jacobian, ``W_i`` its
  diagonal row weights, ``K_i`` its gain [1/s] (``tasks``).
* ``W = w_bar I + lambda_e sum_i E_i S_i`` with ``E_i = 1/2 |e_i|^2_{W_i}``: per-joint-set
  Levenberg-Marquardt damping (Sugihara 2011, ``damping``), so one task's large error slows
  only its own joints.
* ``B~_j`` the second-order expansion of the relaxed barrier of pair ``j`` (``barriers``), the
  comfort layer; only pairs closer than the activation distance enter.
* ``A x >= b`` the safety layer (``safety``): no pair within reach goes below the floor during
  this step, the bridge's lead and a stop at the acceleration limit. The exact penalty
  ``rho`` makes the slack zero whenever the rows can hold, whatever the task weights.
* ``lb, ub``: position and velocity limits, a bounded recovery speed outside a limit, and
  the robot's acceleration limit ``|x - x_prev| <= a dt`` with braking envelopes at the
  position limits (``limits``), so the bridge's limiter executes what is commanded.

As ``1/2 z^T P z + c^T z`` in ``z = (x, s)``: ``P = 2 (sum_i J_i^T W_i J_i + W) + tau^2 G^T
diag(B'') G`` (plus a tiny slack term), ``c = (-2 sum_i J_i^T W_i K_i e_i + tau G^T B', rho)``.
Only the *involved* velocities enter the QP: joints of active tasks, joints moved by an
active pair or a safety row, and joints whose bounds exclude zero. Every other velocity is
exactly zero (its cost is ``w_bar x_k^2`` alone). The bounds always contain a point and the
slack makes the rows feasible, so the QP is feasible by construction. A failed or non-finite
solve counts in :attr:`TeleopIk.failures`, never raises, and brakes (the point of the bounds
nearest to zero: a stop within the acceleration limit).

Integration on the configuration manifold: ``q_next = pin.integrate(model, q, x dt)``.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
import piqp
import qpsolvers

from astro_teleop.common.robot_model import RobotModel
from astro_teleop.services.ik_server.ik import kernels as ik_kernels
from astro_teleop.services.ik_server.ik.barriers import SelfCollisionBarrier
from astro_teleop.services.ik_server.ik.damping import joint_set_damping, task_energies
from astro_teleop.services.ik_server.ik.distances import PairDistances
from astro_teleop.services.ik_server.ik.limits import (
    acceleration_bounds,
    task_braking_scale,
    velocity_bounds,
)
from astro_teleop.services.ik_server.ik.safety import SafetyRows, SelfCollisionSafety
from astro_teleop.services.ik_server.ik.tasks import RelativePoseTask, Task, make_task

_log = logging.getLogger(__name__)


@dataclass
class IkStep:
    """Result of one :meth:`TeleopIk.step`."""

    q_next: np.ndarray
    """Next configuration [rad], ``pin.integrate(q, qdot dt)``."""
    qdot: np.ndarray
    """Joint velocity [rad/s] (zero if the solve failed)."""
    ok: bool
    """False if the QP failed (then ``qdot`` is zero)."""
    solve_time_s: float
    """Wall time of the whole step [s]."""
    task_errors: dict[str, float] = field(default_factory=dict)
    """Norm of each active task's (unsaturated) error [m, rad mixed for pose tasks]."""
    active_pairs: list[tuple[str, str, float]] = field(default_factory=list)
    """``(geometry a, geometry b, signed distance [m])`` of pairs within activation distance."""
    min_distance_m: float = float("inf")
    """Minimum signed distance over all checked pairs at ``q`` [m]: exact when some pair is
    within the broad phase's threshold (the barrier's activation or more), else a lower bound
    that is itself beyond that threshold."""
    safety_rows: int = 0
    """Number of safety rows (pairs within reach that the bounds could take below the floor)."""
    guarded_pairs: list[tuple[str, str, float]] = field(default_factory=list)
    """``(geometry a, geometry b, slack [m/s])`` of each safety row."""
    max_slack_m_s: float = 0.0
    """Largest slack of a safety row [m/s]: 0 unless the constraint could not hold."""


def solve_qp(
    P: np.ndarray,
    c: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    G: np.ndarray | None = None,
    h: np.ndarray | None = None,
    backend: str = "piqp_dense",
) -> np.ndarray | None:
    """Solve ``min 1/2 x^T P x + c^T x  s.t.  G x <= h,  lb <= x <= ub`` with piqp; None on
    failure. Bounds may be infinite; ``G`` None means bounds only.

    ``piqp_dense`` calls ``piqp.DenseSolver`` directly (about 10 us less wrapper per call than
    qpsolvers, which also builds a new piqp solver per call); ``qpsolvers`` goes through
    ``qpsolvers.solve_qp(..., solver="piqp")``. Both solve the same problem with piqp.
    """
    if backend == "piqp_dense":
        try:
            solver = piqp.DenseSolver()
            solver.settings.verbose = False
            if G is None:
                solver.setup(P, c, None, None, None, None, None, lb, ub)
            else:
                solver.setup(P, c, None, None, np.asfortranarray(G), None, h, lb, ub)
            status = solver.solve()
        except (ValueError, RuntimeError) as exc:
            _log.warning("piqp raised %s", exc)
            return None
        if status != piqp.PIQP_SOLVED:
            return None
        return np.array(solver.result.x)
    try:
        x = qpsolvers.solve_qp(P, c, G, h, lb=lb, ub=ub, solver="piqp")
    except qpsolvers.QPError as exc:
        _log.warning("qpsolvers raised %s", exc)
        return None
    return None if x is None else np.asarray(x)


_SLACK_CURVATURE = 1.0
"""Quadratic weight [cost/(m/s)^2] on each safety slack: keeps ``P`` positive definite; next to
the linear exact penalty (>= 10 per m/s, usually far more) it changes nothing measurable."""


class TeleopIk:
    """Differential IK for teleoperation of an upper body described by a :class:`RobotModel`.

    Args:
        robot: the loaded robot (its config holds tasks, joint sets, barrier and safety
            parameters; ``robot.a_max`` the acceleration limits).
        dt_s: default control period [s] (used for the bounds, the safety rows, integration).
        kernels: run the hot path's compiled kernels (:mod:`.kernels`; default: on unless
            ``ASTRO_TELEOP_IK_KERNELS=0``); False runs the numpy reference of each.

    Attributes:
        tasks: task name -> task, from the robot config.
        barrier: the comfort layer, the relaxed barrier over the checked pairs.
        safety: the safety layer, hard braking-aware distance rows on pairs within reach.
        failures: number of failed solves (each braked within the acceleration limit).

    All tasks' rows are stacked into one error vector and one Jacobian, so assembling the QP
    costs a handful of numpy calls whatever the number of tasks. Not thread-safe: use one
    instance per thread.
    """

    def __init__(self, robot: RobotModel, dt_s: float = 0.004, kernels: bool | None = None) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self._aux_data = robot.model.createData()
        self.dt_s = dt_s
        self.nv = nv = robot.nv
        self.tasks: dict[str, Task] = {
            name: make_task(name, cfg, robot) for name, cfg in robot.config.tasks.items()
        }
        self.pairs = PairDistances(robot)
        self.barrier = SelfCollisionBarrier(robot, self.pairs)
        cfg = robot.config.ik
        self.safety = SelfCollisionSafety(
            robot, self.pairs, cfg.acceleration_share * np.asarray(robot.a_max, dtype=float)
        )
        self._aux_pairs = PairDistances(robot)
        self.damping_bias = cfg.damping_bias
        self.damping_error_gain = cfg.damping_error_gain
        self.recovery_speed_rad_s = cfg.recovery_speed_rad_s
        self.backend = cfg.backend
        self.base_placement = robot.base_placement
        self._base_is_identity = bool(np.array_equal(robot.base_placement.homogeneous, np.eye(4)))
        self.q_lower = robot.q_lower.copy()
        self.q_upper = robot.q_upper.copy()
        self.v_max = robot.v_max.copy()
        self.a_max = cfg.acceleration_share * np.asarray(robot.a_max, dtype=float)
        """Acceleration limits of the commands [rad/s^2]: ``ik.acceleration_share`` of the
        robot's ``acceleration_limit_rad_s2`` (the rest is the bridge limiter's headroom)."""
        self.qdot_prev = np.zeros(robot.nv)
        """Velocity of the previous step [rad/s], for the acceleration limit."""
        self.failures = 0

        # Stacked rows of all tasks: slices, weights, gains, selection, saturation groups.
        self._slices: dict[str, slice] = {}
        row = 0
        group_starts: list[int] = []
        group_limits: list[float] = []
        for name, task in self.tasks.items():
            self._slices[name] = slice(row, row + task.dim)
            for rows, limit in task.saturation_groups:
                group_starts.append(row + rows.start)
                group_limits.append(limit)
            row += task.dim
        self._m = m = row
        self._e = np.zeros(m)
        self._J = np.zeros((m, nv))
        self._weights = np.concatenate([t.row_weights for t in self.tasks.values()] or [[]])
        self._gains = np.concatenate(
            [np.full(t.dim, t.gain_per_s) for t in self.tasks.values()] or [[]]
        )
        self._selection = (
            np.vstack([np.tile(t.selection, (t.dim, 1)) for t in self.tasks.values()])
            if m
            else np.zeros((0, nv))
        )
        self._task_selection = (
            np.vstack([t.selection for t in self.tasks.values()])
            if self.tasks
            else np.zeros((0, nv))
        )
        self._task_start_rows = np.array([s.start for s in self._slices.values()], dtype=np.intp)
        self._group_starts = np.array(group_starts, dtype=np.intp)
        self._group_limits = np.array(group_limits)
        self._group_gains = self._gains[self._group_starts] if m else np.zeros(0)
        self._row_group = (
            np.repeat(np.arange(len(group_starts)), np.diff([*group_starts, m]))
            if m
            else np.zeros(0, dtype=np.intp)
        )
        self._task_selected = {n: t.selection > 0.0 for n, t in self.tasks.items()}
        self._task_index = {name: i for i, name in enumerate(self.tasks)}
        self._braking_share = 0.5
        """``kappa`` of :func:`~.limits.task_braking_scale`: the share of the joints'
        deceleration a task's braking counts on."""
        self.kernels = ik_kernels.ENABLED_BY_DEFAULT if kernels is None else bool(kernels)

    @property
    def kernels(self) -> bool:
        """Whether the step runs the compiled kernels (:mod:`.kernels`) or numpy."""
        return self._kernels

    @kernels.setter
    def kernels(self, on: bool) -> None:
        self._kernels = on
        self.pairs.kernels = self.barrier.kernels = self.safety.kernels = on

    @property
    def pair_names(self) -> list[tuple[str, str]]:
        """``(geometry a, geometry b)`` of every checked pair, in :meth:`pair_distances` order."""
        return self.pairs.pair_names

    def pair_distances(self, q: np.ndarray) -> np.ndarray:
        """Signed distance [m] of every checked pair at ``q`` (negative in penetration)."""
        pin.forwardKinematics(self.model, self._aux_data, q)
        return self._aux_pairs.distances(self._aux_data)

    def task_poses(self, q: np.ndarray) -> dict[str, pin.SE3]:
        """Current pose, in the base frame, of the frame of every single-frame task.

        Relative tasks are left out (their value is no base-frame pose, and passing every
        entry back as a target must not engage them): see :meth:`relative_poses`.
        """
        pin.forwardKinematics(self.model, self._aux_data, q)
        base_inv = self.base_placement.inverse()
        out = {}
        for name, task in self.tasks.items():
            if task.frame_id >= 0 and task.target_in_base:
                oMf = pin.updateFramePlacement(self.model, self._aux_data, task.frame_id)
                out[name] = base_inv * oMf
        return out

    def relative_poses(self, q: np.ndarray) -> dict[str, pin.SE3]:
        """Current value ``T_a^-1 T_b`` of every ``relative_pose`` task (frame-free)."""
        pin.forwardKinematics(self.model, self._aux_data, q)
        return {
            name: task.relative_pose(self._aux_data)
            for name, task in self.tasks.items()
            if isinstance(task, RelativePoseTask)
        }

    def reset_motion(self, qdot: np.ndarray | None = None) -> None:
        """Restart the acceleration limit from ``qdot`` [rad/s] (default: at rest), e.g. after
        the caller restarted from a measured configuration."""
        self.qdot_prev = np.zeros(self.nv) if qdot is None else np.asarray(qdot, float).copy()

    def bounds(self, q: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Velocity bounds ``(lb, ub)`` [rad/s] of this step: position, velocity, recovery and
        acceleration limits (``limits``), from ``q`` [rad] and :attr:`qdot_prev`."""
        if self._kernels:
            lb, ub = np.empty(self.nv), np.empty(self.nv)
            ik_kernels.joint_bounds(
                np.asarray(q, dtype=float), self.q_lower, self.q_upper, self.v_max,
                self.recovery_speed_rad_s, self.qdot_prev, self.a_max, float(dt_s), lb, ub,
            )  # fmt: skip
            return lb, ub
        lb, ub = velocity_bounds(
            q, self.q_lower, self.q_upper, self.v_max, dt_s, self.recovery_speed_rad_s
        )
        return acceleration_bounds(
            lb, ub, q, self.q_lower, self.q_upper, self.qdot_prev, self.a_max, dt_s
        )

    def step(
        self, q: np.ndarray, targets: Mapping[str, pin.SE3], dt_s: float | None = None
    ) -> IkStep:
        """One control step from ``q`` [rad] towards ``targets`` (task name -> base-frame pose;
        for a ``relative_pose`` task, the relative pose ``T_a^-1 T_b``).

        A task with no target is inactive this step: its joints are only damped (they brake
        to a hold within the acceleration limit), unless a barrier, a safety row or a violated
        limit moves them. Unknown task names raise ``KeyError`` naming the valid tasks. Never
        raises on a failed solve.
        """
        t0 = time.perf_counter()
        dt = self.dt_s if dt_s is None else float(dt_s)
        q = np.asarray(q, dtype=float)
        for name in targets:
            if name not in self.tasks:
                raise KeyError(f"unknown task {name!r}; valid tasks: {', '.join(self.tasks)}")
        pin.computeJointJacobians(self.model, self.data, q)
        P, c, involved, sq, active_tasks = self._task_terms(q, targets)
        lb, ub = self.bounds(q, dt)
        involved |= (lb > 0.0) | (ub < 0.0)

        reach_m, bound, need = self.safety.broad_phase(self.barrier.activation_m, lb, ub, dt, q)
        h = self.pairs.exact_where(self.data, need, bound, q)
        contact, near, near_slot, reach, reach_slot, needed = self._classify_pairs(h, reach_m)
        rows = self.safety.empty
        if needed.size:
            G_all = self.pairs.gradients(self.data, needed)
            if near.size:
                _, G_near, P_bar, c_bar = self.barrier.qp_terms(
                    self.data, h, G_all[near_slot], contact
                )
                involved |= G_near.any(axis=0)
                P += P_bar
                c += c_bar
            if reach.size:
                rows = self.safety.rows(reach, h[reach], G_all[reach_slot], lb, ub, dt)
                if rows.size:
                    involved |= rows.A.any(axis=0)
        if contact.any():
            P_rec, c_rec, joints = self.safety.recovery_terms(q, contact)
            P.flat[:: self.nv + 1] += P_rec
            c += c_rec
            involved |= joints

        qdot, slack, ok = self._solve(P, c, lb, ub, rows, involved)
        self.qdot_prev = qdot
        q_next = pin.integrate(self.model, q, qdot * dt)

        task_errors = {}
        if active_tasks:
            norms = np.sqrt(np.add.reduceat(sq, self._task_start_rows)).tolist()
            index = self._task_index
            task_errors = {n: norms[index[n]] for n in active_tasks}
        pair_names = self.pairs.pair_names
        return IkStep(
            q_next=q_next,
            qdot=qdot,
            ok=ok,
            solve_time_s=time.perf_counter() - t0,
            task_errors=task_errors,
            active_pairs=[(*pair_names[i], float(h[i])) for i in near],
            min_distance_m=float(h.min()) if h.size else math.inf,
            safety_rows=rows.size,
            guarded_pairs=[
                (*pair_names[i], float(v)) for i, v in zip(rows.pairs, slack, strict=True)
            ],
            max_slack_m_s=float(slack.max()) if slack.size else 0.0,
        )

    def _classify_pairs(
        self, h: np.ndarray, reach_m: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(contact mask, near, near_slot, within, within_slot, needed)`` of this step's
        distances ``h`` and reach [m]: bodies in contact (:meth:`PairDistances.in_contact`),
        the barrier's pairs (:meth:`SelfCollisionBarrier.active`), the safety layer's
        (:meth:`SelfCollisionSafety.within_reach`), their sorted union (the pairs that need a
        gradient), and the rows of ``near`` and ``within`` in it."""
        if self._kernels:
            contact = np.empty(h.size, dtype=bool)
            out = ik_kernels.classify_pairs(
                h, reach_m, self.pairs.body_pair, self.barrier.activation_m,
                self.safety.floor_m, self.safety.gain, contact,
            )  # fmt: skip
            return (contact, *out)
        contact = self.pairs.in_contact(h)
        near = self.barrier.active(h, contact)
        within = self.safety.within_reach(h, reach_m, contact)
        needed = np.union1d(near, within)
        return (
            contact,
            near,
            np.searchsorted(needed, near),
            within,
            np.searchsorted(needed, within),
            needed,
        )

    def _task_terms(
        self, q: np.ndarray, targets: Mapping[str, pin.SE3]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[str]]:
        """Tasks' and damping's ``(P, c)`` of ``1/2 x^T P x + c^T x``, the joints of active
        tasks, the squared unsaturated errors per row, and the active task names."""
        data, nv = self.data, self.nv
        e, J = self._e, self._J
        w = self._weights.copy()
        involved = np.zeros(nv, dtype=bool)
        active_tasks = []
        for name, task in self.tasks.items():
            rows = self._slices[name]
            target = targets.get(name)
            if target is None and task.needs_target:
                w[rows] = 0.0
                e[rows] = 0.0
                J[rows] = 0.0
                continue
            if target is None:
                M = None
            elif self._base_is_identity or not task.target_in_base:
                M = target.homogeneous
            else:
                M = (self.base_placement * target).homogeneous
            task.evaluate_into(q, data, M, e[rows], J[rows])
            involved |= self._task_selected[name]
            active_tasks.append(name)
        if self._kernels:
            P, c, sq = np.empty((nv, nv)), np.empty(nv), np.empty(self._m)
            ik_kernels.task_qp(
                e, J, w, self._selection, self._gains, self._group_starts,
                self._group_limits, self._group_gains, self._task_start_rows,
                self._task_selection, self.a_max, self.damping_bias,
                self.damping_error_gain, self._braking_share, P, c, sq,
            )  # fmt: skip
            return P, c, involved, sq, active_tasks
        JS = J * self._selection
        sq = e * e
        if self._m:
            group_norm = np.sqrt(np.add.reduceat(sq, self._group_starts))
            scale = np.minimum(1.0, self._group_limits / np.maximum(group_norm, 1e-300))
            e_sat = e * scale[self._row_group]
            brake = task_braking_scale(
                JS,
                e_sat,
                group_norm,
                self._group_starts,
                self._group_gains,
                self.a_max,
                self._braking_share,
            )[self._row_group]
        else:
            e_sat, brake = e, np.ones(0)
        energies = task_energies(w * e_sat * e_sat, self._task_start_rows, len(self.tasks))
        # Braking: the rate asked is scaled by s and its weight by 1/s, so a row's pull at rest
        # (2 w K e: what balances tasks against each other and the limits) is unchanged.
        WJ = JS.T * (w / brake)
        P = 2.0 * (WJ @ JS)
        c = -2.0 * (WJ @ (self._gains * e_sat * brake))
        damping = joint_set_damping(
            energies, self._task_selection, self.damping_bias, self.damping_error_gain
        )
        P.flat[:: nv + 1] += 2.0 * damping
        return P, c, involved, sq, active_tasks

    def _solve(
        self,
        P: np.ndarray,
        c: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        rows: SafetyRows,
        involved: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """Solve the QP over the involved joints (plus one slack per safety row); returns
        ``(qdot [rad/s], slack [m/s], ok)``. A failure brakes: ``qdot`` is the point of the
        bounds nearest to zero."""
        nv = self.nv
        idx = involved.nonzero()[0]
        if idx.size == 0:
            return np.zeros(nv), np.zeros(rows.size), True
        if self._kernels:
            P_z, c_z, lb_z, ub_z, G_z, h_z, finite = ik_kernels.reduced_qp(
                P, c, lb, ub, idx, rows.A, rows.b, self.safety.penalty_factor, _SLACK_CURVATURE
            )
            x = None
            if finite:
                G, h = (G_z, h_z) if rows.size else (None, None)
                x = solve_qp(P_z, c_z, lb_z, ub_z, G, h, backend=self.backend)
            return self._result(x, idx, lb, ub, lb_z[: idx.size], ub_z[: idx.size], rows.size)
        if idx.size < nv:
            P_r = P.take(idx, 0).take(idx, 1)
            c_r, lb_r, ub_r = c[idx], lb[idx], ub[idx]
        else:
            P_r, c_r, lb_r, ub_r = P, c, lb, ub
        x = None
        if math.isfinite(float(P_r.sum()) + float(c_r.sum())):
            if rows.size:
                x = self._solve_with_rows(P_r, c_r, lb_r, ub_r, rows.A[:, idx], rows.b, rows)
            else:
                x = solve_qp(np.asfortranarray(P_r), c_r, lb_r, ub_r, backend=self.backend)
        return self._result(x, idx, lb, ub, lb_r, ub_r, rows.size)

    def _result(
        self,
        x: np.ndarray | None,
        idx: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        lb_r: np.ndarray,
        ub_r: np.ndarray,
        n_rows: int,
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """``(qdot, slack, ok)`` from the solution ``x`` over the involved velocities ``idx``
        (then the slacks), clipped to the bounds; a missing or non-finite ``x`` counts as a
        failure and brakes (the point of the bounds nearest to zero)."""
        qdot = np.zeros(self.nv)
        if x is None or not math.isfinite(float(x.sum())):
            self.failures += 1
            if self.failures == 1 or self.failures % 1000 == 0:
                _log.warning("IK solve failed (%d failures so far); braking", self.failures)
            return np.clip(qdot, lb, ub), np.zeros(n_rows), False
        qdot[idx] = np.minimum(np.maximum(x[: idx.size], lb_r), ub_r)
        return qdot, np.maximum(x[idx.size :], 0.0), True

    def _solve_with_rows(
        self,
        P_r: np.ndarray,
        c_r: np.ndarray,
        lb_r: np.ndarray,
        ub_r: np.ndarray,
        A_r: np.ndarray,
        b: np.ndarray,
        rows: SafetyRows,
    ) -> np.ndarray | None:
        """The QP in ``z = (x, s)``: rows ``-A x - s <= -b``, ``s >= 0``, cost ``rho s``."""
        n, m = P_r.shape[0], rows.size
        rho = self.safety.slack_weights(rows, P_r, c_r, lb_r, ub_r)
        P_z = np.zeros((n + m, n + m), order="F")
        P_z[:n, :n] = P_r
        P_z.flat[n * (n + m) + n :: n + m + 1] = 2.0 * _SLACK_CURVATURE
        c_z = np.concatenate([c_r, rho])
        G_z = np.hstack([-A_r, -np.eye(m)])
        lb_z = np.concatenate([lb_r, np.zeros(m)])
        ub_z = np.concatenate([ub_r, np.full(m, np.inf)])
        return solve_qp(P_z, c_z, lb_z, ub_z, G_z, -b, backend=self.backend)
