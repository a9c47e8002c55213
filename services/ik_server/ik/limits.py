"""Joint position, velocity and acceleration limits as bounds on the joint velocity ``x``.

Everything here is per joint, in [rad], [rad/s], [rad/s^2], and ends as bounds
``lb <= x <= ub`` of the QP (never rows: about 2x faster).

**Position and velocity** (:func:`velocity_bounds`). On the next configuration
``q_lo <= q + x dt <= q_hi`` with ``|x| <= v_max``::

    lb = clip((q_lo - q) / dt, -v_max, v_rec)        ub = clip((q_hi - q) / dt, -v_rec, v_max)

``v_rec = min(recovery_speed, v_max)``. Inside the limits this is the plain intersection. A
joint outside a limit is brought back at a bounded speed: below ``q_lo`` it gets
``lb = min((q_lo - q) / dt, v_rec) > 0``, so it returns at ``v_rec`` (not at ``v_max``, nor
pinned to ``lb = ub``) and may go faster if a task asks for it. ``lb <= ub`` for any ``q``.

**Acceleration** (:func:`acceleration_bounds`), with ``a`` the robot's acceleration limit
(``acceleration_limit_rad_s2``, the one the bridge's limiter enforces) and ``x_prev`` the
previous command:

* ``|x - x_prev| <= a dt``;
* the speed towards each position limit at most the braking envelope
  :func:`braking_speed` of the distance ``d`` left: ``x (2 dt) + x^2 / (2 a) <= d``. One
  ``dt`` is this step, one the bridge's lead (it reads ``position_rad = q_next`` as where to
  be now and integrates ``velocity_rad_s``, so its reference runs one step ahead of the IK's),
  and ``x^2 / (2 a)`` is the stop. Braking by ``a dt`` per step keeps a joint inside the
  envelope, so the bridge executes the command without clipping it at a limit.

**Tasks** (:func:`task_braking_scale`). A task asks for the rate ``K e``; under an acceleration
limit a fast approach cannot stop at the target and overshoots (then rings). Each error group
``e_g`` (a task's position or rotation rows, saturated) is therefore scaled so that its rate
is at most the braking speed of the distance left, ``K |e_g| <= sqrt(2 alpha_g d_g)`` with
``d_g`` the unsaturated error (a far target is not braked for), and ``alpha_g`` the
deceleration of that rate the joints can give, ``kappa |J_g diag(a)|_F`` (``kappa = 1/2``
leaves half for the other tasks). It does not depend on the error's direction, so it does not
vanish where the arm cannot move along the error (at the edge of the workspace, where the
task's pull must stay what it is). The row's weight is divided by the same scale, so its pull
at rest, ``2 w K e``, is unchanged: tasks balance against each other and the limits where they
did. Near the target (``|e_g| < 2 alpha_g / K^2``) the scale is 1.

Priorities when the sets do not intersect: a joint inside its limits but too fast for the
envelope (after a restart from a measured velocity) brakes at once (position limits win);
a joint outside a limit ramps its recovery at ``a`` (the acceleration limit wins: it keeps
moving outwards while it brakes, as the robot would). Either way ``lb <= ub``.
"""

from __future__ import annotations

import numpy as np


def velocity_bounds(
    q: np.ndarray,
    q_lower: np.ndarray,
    q_upper: np.ndarray,
    v_max: np.ndarray,
    dt_s: float,
    recovery_speed_rad_s: float = np.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds ``(lb, ub)`` [rad/s] on ``x`` from position limits [rad], ``v_max`` [rad/s] and
    the speed [rad/s] at which a joint outside its limits is brought back."""
    inv_dt = 1.0 / dt_s
    v_rec = np.minimum(recovery_speed_rad_s, v_max)
    lb = np.maximum((q_lower - q) * inv_dt, -v_max)
    np.minimum(lb, v_rec, out=lb)
    ub = np.minimum((q_upper - q) * inv_dt, v_max)
    np.maximum(ub, -v_rec, out=ub)
    return lb, ub


def braking_speed(
    distance: np.ndarray, a_max: np.ndarray | float, dt_s: float, lead_steps: float = 2.0
) -> np.ndarray:
    """Largest speed ``v`` [rad/s] with ``v lead_steps dt + v^2 / (2 a) <= distance`` [rad]:
    ``lead_steps`` steps at ``v`` (this one and the bridge's lead), then a stop at ``a``
    [rad/s^2] (the discrete stop travels less than ``v^2 / (2 a)``)."""
    d = np.maximum(distance, 0.0)
    lead = lead_steps * dt_s
    return a_max * (np.sqrt(lead * lead + 2.0 * d / a_max) - lead)


def acceleration_bounds(
    lb: np.ndarray,
    ub: np.ndarray,
    q: np.ndarray,
    q_lower: np.ndarray,
    q_upper: np.ndarray,
    qdot_prev: np.ndarray,
    a_max: np.ndarray | float,
    dt_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Narrow ``(lb, ub)`` [rad/s] (from :func:`velocity_bounds`) by the acceleration limit
    ``a_max`` [rad/s^2] and the braking envelope of each position limit."""
    dv = a_max * dt_s
    lo, hi = qdot_prev - dv, qdot_prev + dv
    env_ub = np.minimum(ub, braking_speed(q_upper - q, a_max, dt_s))
    env_lb = np.maximum(lb, -braking_speed(q - q_lower, a_max, dt_s))
    # Inside: the envelope wins over the acceleration limit (env_lb <= 0 <= env_ub).
    out_lb = np.minimum(np.maximum(lo, env_lb), env_ub)
    out_ub = np.minimum(np.maximum(hi, env_lb), env_ub)
    below, above = q < q_lower, q > q_upper
    if not (below.any() or above.any()):
        return out_lb, out_ub
    # Outside: the recovery bound (lb > 0 below, ub < 0 above) is ramped within a dt.
    rec_lb = np.clip(lb, lo, hi)
    out_lb = np.where(below, rec_lb, out_lb)
    out_ub = np.where(below, np.maximum(np.clip(env_ub, lo, hi), rec_lb), out_ub)
    rec_ub = np.clip(ub, lo, hi)
    out_ub = np.where(above, rec_ub, out_ub)
    out_lb = np.where(above, np.minimum(np.clip(env_lb, lo, hi), rec_ub), out_lb)
    return out_lb, out_ub


def task_braking_scale(
    JS: np.ndarray,
    e: np.ndarray,
    distance: np.ndarray,
    group_starts: np.ndarray,
    group_gains: np.ndarray,
    a_max: np.ndarray,
    share: float = 0.5,
) -> np.ndarray:
    """Scale in [1e-3, 1] of each error group so that its rate ``K |e_g|`` can brake to rest
    within the distance ``d_g`` left to the target (see the module docstring):
    ``min(1, sqrt(2 alpha_g d_g) / (K |e_g|))``.

    Args:
        JS: stacked selected task Jacobians (rows, nv); ``e``: stacked (saturated) errors.
        distance: ``d_g``, norm of each group's unsaturated error (task units).
        group_starts: first row of each group; ``group_gains``: ``K`` of each group [1/s].
        a_max: acceleration limits [rad/s^2]; ``share``: ``kappa``.
    """
    J_sq = np.add.reduceat(JS * JS, group_starts, axis=0)
    alpha = share * np.sqrt(J_sq @ (a_max * a_max))
    norm = np.maximum(np.sqrt(np.add.reduceat(e * e, group_starts)), 1e-300)
    return np.clip(np.sqrt(2.0 * alpha * distance) / (group_gains * norm), 1e-3, 1.0)
