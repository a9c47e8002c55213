"""Joint position and velocity limits as bounds on the joint velocity ``qdot`` [rad/s].

Position limits on the next configuration ``q_lo <= q + qdot dt <= q_hi`` and velocity limits
``|qdot| <= v_max`` intersect to::

    lb = clip((q_lo - q) / dt, -v_max, v_max)
    ub = clip((q_hi - q) / dt, -v_max, v_max)

Clipping both ends into ``[-v_max, v_max]`` keeps ``lb <= ub`` for every ``q`` (as long as
``q_lo <= q_hi``): a joint that starts below its lower limit gets ``lb > 0`` (it must move
back inside, at most at ``v_max``), never an empty interval, so the QP stays feasible. Passed
to the solver as bounds, never as inequality rows (about 2x faster).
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
