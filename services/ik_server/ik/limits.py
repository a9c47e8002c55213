"""Joint position and velocity limits as bounds on the joint velocity ``qdot`` [rad/s].

Position limits on the next configuration ``q_lo <= q + qdot dt <= q_hi`` and velocity limits
``|qdot| <= v_max`` intersect to::

    lb = clip((q_lo - q) / dt, -v_max, v_max)
    ub = clip((q_hi - q) / dt, -v_max, v_max)

Clipping both ends into ``[-v_max, v_max]`` keeps ``lb <= ub`` for every ``q`` (as long as
``q_lo <= q_hi``): a joint that starts below its lower limit gets ``lb > 0`` (it must move
back inside, at most at ``v_max``), never an empty interval, so the QP stays feasible. Passed
to the solver as bounds, never as inequality rows (about 2x faster).

With an acceleration limit ``a_max`` [rad/s^2] and the previous step's velocity ``qdot_prev``,
:func:`acceleration_bounds` narrows them to ``|qdot - qdot_prev| <= a_max dt`` and caps the
speed towards a limit by the braking envelope :func:`braking_speed` (about
``sqrt(2 a_max d)``, ``d`` the distance left), so the joint can always stop in time.
Position and velocity limits keep priority: where the two
sets do not intersect (a joint already too fast near its limit) the result is the point of
the position/velocity interval nearest to the acceleration interval, so ``lb <= ub`` always.
"""

from __future__ import annotations

import numpy as np


def velocity_bounds(
    q: np.ndarray, q_lower: np.ndarray, q_upper: np.ndarray, v_max: np.ndarray, dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds ``(lb, ub)`` [rad/s] on ``qdot`` from position limits [rad] and ``v_max`` [rad/s]."""
    inv_dt = 1.0 / dt_s
    lb = np.maximum((q_lower - q) * inv_dt, -v_max)
    np.minimum(lb, v_max, out=lb)
    ub = np.minimum((q_upper - q) * inv_dt, v_max)
    np.maximum(ub, -v_max, out=ub)
    return lb, ub


def braking_speed(distance: np.ndarray, a_max: float, dt_s: float) -> np.ndarray:
    """Speed [rad/s] from which a joint surely stops within ``distance`` [rad] decelerating at
    ``a_max`` in steps of ``dt_s``: the travel ``dt (v + (v - a dt) + ...)`` is at most
    ``v^2 / (2 a) + v dt``, whose root in ``v`` for ``= d`` this returns."""
    d = np.maximum(distance, 0.0)
    return a_max * (np.sqrt(dt_s * dt_s + 2.0 * d / a_max) - dt_s)


def acceleration_bounds(
    lb: np.ndarray,
    ub: np.ndarray,
    q: np.ndarray,
    q_lower: np.ndarray,
    q_upper: np.ndarray,
    qdot_prev: np.ndarray,
    a_max: float,
    dt_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Narrow velocity bounds ``(lb, ub)`` [rad/s] by the acceleration limit ``a_max``."""
    # Braking envelope towards each limit; dropped where it would empty the interval (a joint
    # outside its limit must come back at the speed the position bound asks for).
    env_ub = np.minimum(ub, braking_speed(q_upper - q, a_max, dt_s))
    env_lb = np.maximum(lb, -braking_speed(q - q_lower, a_max, dt_s))
    empty = env_lb > env_ub
    env_lb = np.where(empty, lb, env_lb)
    env_ub = np.where(empty, ub, env_ub)
    dv = a_max * dt_s
    return np.clip(qdot_prev - dv, env_lb, env_ub), np.clip(qdot_prev + dv, env_lb, env_ub)
