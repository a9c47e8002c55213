"""One IK step: assemble the QP from tasks, regularisation and barriers, solve, integrate.

Per control step, with ``x = qdot`` [rad/s]::

    minimise  sum_i |K_i e_i - J_i S_i x|^2_{W_i} + x^T W x + sum_j B~_j(x)
    s.t.      lb <= x <= ub                                   (limits.velocity_bounds)

* ``e_i`` the (saturated) error of task ``i``, ``J_i S_i`` its selected Jacobian, ``W_i`` its
  diagonal row weights, ``K_i`` its gain [1/s] (``tasks``).
* ``W = (w_bar + lambda_e E) I`` with ``E = sum_i |e_i|^2_{W_i}`` the task error energy: an
  adaptive Levenberg-Marquardt regularisation (Sugihara 2011) that damps large steps, keeps
  singular Jacobians solvable and vanishes (down to ``w_bar``) as the tasks converge.
* ``B~_j`` the second-order expansion of the relaxed barrier of pair ``j`` (``barriers``);
  only pairs closer than the activation distance enter.

As ``1/2 x^T P x + c^T x``: ``P = 2 (sum_i J_i^T W_i J_i + W) + tau^2 G^T diag(B'') G`` and
``c = -2 sum_i J_i^T W_i K_i e_i + tau G^T B'``. Only the *involved* velocities enter the QP:
joints of active tasks, joints moved by an active pair, and joints whose bounds exclude zero
(outside a limit). Every other velocity is exactly zero (its cost is ``w_bar x_k^2`` alone, so
zero is its exact optimum), which also makes the QP smaller. The bounds always contain a
feasible point, so the QP is feasible by construction; a failed or non-finite solve returns
zero velocity, increments :attr:`TeleopIk.failures` and never raises.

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
from astro_teleop.services.ik_server.ik.barriers import SelfCollisionBarrier
from astro_teleop.services.ik_server.ik.limits import acceleration_bounds, velocity_bounds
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
    """Minimum signed distance over all checked pairs at ``q`` [m]."""


def solve_box_qp(
    P: np.ndarray, c: np.ndarray, lb: np.ndarray, ub: np.ndarray, backend: str = "piqp_dense"
) -> np.ndarray | None:
    """Solve ``min 1/2 x^T P x + c^T x  s.t.  lb <= x <= ub`` with piqp; None on failure.

    ``piqp_dense`` calls ``piqp.DenseSolver`` directly (about 10 us less wrapper per call than
    qpsolvers, which also builds a new piqp solver per call); ``qpsolvers`` goes through
    ``qpsolvers.solve_qp(..., solver="piqp")``. Both solve the same problem with piqp.
    """
    if backend == "piqp_dense":
        try:
            solver = piqp.DenseSolver()
            solver.settings.verbose = False
            solver.setup(P, c, None, None, None, None, None, lb, ub)
            status = solver.solve()
        except (ValueError, RuntimeError) as exc:
            _log.warning("piqp raised %s", exc)
            return None
        if status != piqp.PIQP_SOLVED:
            return None
        return np.array(solver.result.x)
    try:
        x = qpsolvers.solve_qp(P, c, lb=lb, ub=ub, solver="piqp")
    except qpsolvers.QPError as exc:
        _log.warning("qpsolvers raised %s", exc)
        return None
    return None if x is None else np.asarray(x)


class TeleopIk:
    """Differential IK for teleoperation of an upper body described by a :class:`RobotModel`.

    Args:
        robot: the loaded robot (its config holds tasks, joint sets, barrier parameters).
        dt_s: default control period [s] (used for the position-limit bounds and integration).

    Attributes:
        tasks: task name -> task, from the robot config.
        barrier: the self-collision barrier over the checked pairs.
        failures: number of failed solves (each returned zero velocity).

    All tasks' rows are stacked into one error vector and one Jacobian, so assembling the QP
    costs a handful of numpy calls whatever the number of tasks. Not thread-safe: use one
    instance per thread.
    """

    def __init__(self, robot: RobotModel, dt_s: float = 0.004) -> None:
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
        self.barrier = SelfCollisionBarrier(robot)
        self._aux_barrier = SelfCollisionBarrier(robot)
        cfg = robot.config.ik
        self.damping_bias = cfg.damping_bias
        self.damping_error_gain = cfg.damping_error_gain
        self.backend = cfg.backend
        self.base_placement = robot.base_placement
        self._base_is_identity = bool(np.array_equal(robot.base_placement.homogeneous, np.eye(4)))
        self.q_lower = robot.q_lower.copy()
        self.q_upper = robot.q_upper.copy()
        self.v_max = robot.v_max.copy()
        self.a_max = robot.config.ik.max_acceleration_rad_s2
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
        self._group_starts = np.array(group_starts, dtype=np.intp)
        self._group_limits = np.array(group_limits)
        self._row_group = (
            np.repeat(np.arange(len(group_starts)), np.diff([*group_starts, m]))
            if m
            else np.zeros(0, dtype=np.intp)
        )
        self._task_selected = {n: t.selection > 0.0 for n, t in self.tasks.items()}

    @property
    def pair_names(self) -> list[tuple[str, str]]:
        """``(geometry a, geometry b)`` of every checked pair, in :meth:`pair_distances` order."""
        return self.barrier.pair_names

    def pair_distances(self, q: np.ndarray) -> np.ndarray:
        """Signed distance [m] of every checked pair at ``q`` (negative in penetration)."""
        pin.forwardKinematics(self.model, self._aux_data, q)
        return self._aux_barrier.distances(self._aux_data)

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
        """Restart the acceleration limit from ``qdot`` (default: at rest), e.g. after the
        caller restarted from a measured configuration."""
        self.qdot_prev = np.zeros(self.nv) if qdot is None else np.asarray(qdot, float).copy()

    def step(
        self, q: np.ndarray, targets: Mapping[str, pin.SE3], dt_s: float | None = None
    ) -> IkStep:
        """One control step from ``q`` [rad] towards ``targets`` (task name -> base-frame pose;
        for a ``relative_pose`` task, the relative pose ``T_a^-1 T_b``).

        A task with no target is inactive this step: its joints are only regularised (they
        hold), unless a barrier or a violated limit moves them. Unknown task names raise
        ``KeyError`` naming the valid tasks. Never raises on a failed solve.
        """
        t0 = time.perf_counter()
        dt = self.dt_s if dt_s is None else dt_s
        model, data, nv = self.model, self.data, self.nv
        for name in targets:
            if name not in self.tasks:
                raise KeyError(f"unknown task {name!r}; valid tasks: {', '.join(self.tasks)}")
        pin.computeJointJacobians(model, data, q)

        # Tasks: stacked error e, Jacobian J S and per-row weights (zero rows when inactive).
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
        JS = J * self._selection
        sq = e * e
        if self._m:
            group_norm = np.sqrt(np.add.reduceat(sq, self._group_starts))
            scale = np.minimum(1.0, self._group_limits / np.maximum(group_norm, 1e-300))
            e_sat = e * scale[self._row_group]
        else:
            e_sat = e
        WJ = JS.T * w
        H = WJ @ JS
        g = WJ @ (self._gains * e_sat)
        energy = float(w @ (e_sat * e_sat))

        h = self.barrier.distances(data)
        active, G, P_bar, c_bar = self.barrier.qp_terms(data, h)

        lb, ub = velocity_bounds(q, self.q_lower, self.q_upper, self.v_max, dt)
        if self.a_max > 0.0:
            lb, ub = acceleration_bounds(
                lb, ub, q, self.q_lower, self.q_upper, self.qdot_prev, self.a_max, dt
            )
        involved |= (lb > 0.0) | (ub < 0.0)

        P = 2.0 * H
        c = -2.0 * g
        if active.size:
            involved |= G.any(axis=0)
            P += P_bar
            c += c_bar
        P.flat[:: nv + 1] += 2.0 * (self.damping_bias + self.damping_error_gain * energy)

        qdot = np.zeros(nv)
        ok = True
        idx = np.flatnonzero(involved)
        if idx.size:
            if idx.size < nv:
                P_r = P.take(idx, 0).take(idx, 1)
                c_r, lb_r, ub_r = c[idx], lb[idx], ub[idx]
            else:
                P_r, c_r, lb_r, ub_r = P, c, lb, ub
            x = None
            if math.isfinite(float(P_r.sum()) + float(c_r.sum())):
                x = solve_box_qp(np.asfortranarray(P_r), c_r, lb_r, ub_r, self.backend)
            if x is None or not math.isfinite(float(x.sum())):
                ok = False
                self.failures += 1
                if self.failures == 1 or self.failures % 1000 == 0:
                    _log.warning("IK solve failed (%d failures so far); holding", self.failures)
            else:
                qdot[idx] = np.minimum(np.maximum(x, lb_r), ub_r)
        if not ok and self.a_max > 0.0:
            # A failed solve holds, but never by an impossible stop: brake within a_max.
            qdot = np.clip(np.zeros(nv), lb, ub)
        self.qdot_prev = qdot
        q_next = pin.integrate(model, q, qdot * dt)

        task_errors = {}
        if active_tasks:
            norms = np.sqrt(np.add.reduceat(sq, self._task_starts()))
            names = list(self.tasks)
            task_errors = {n: float(norms[names.index(n)]) for n in active_tasks}
        pair_names = self.barrier.pair_names
        return IkStep(
            q_next=q_next,
            qdot=qdot,
            ok=ok,
            solve_time_s=time.perf_counter() - t0,
            task_errors=task_errors,
            active_pairs=[(*pair_names[i], float(h[i])) for i in active],
            min_distance_m=float(h.min()) if h.size else math.inf,
        )

    def _task_starts(self) -> np.ndarray:
        return np.array([s.start for s in self._slices.values()], dtype=np.intp)
