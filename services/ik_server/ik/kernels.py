"""Compiled kernels of the IK's hot path (numba), each the loop form of a numpy function.

A control step is a few hundred tiny array operations; in numpy each costs about a
microsecond of interpreter and dispatch, whatever its size. The kernels here do the same
arithmetic in one compiled call per stage. Every kernel mirrors one numpy reference, which
stays the readable definition (and the one documented in ``docs/ik.md``):

===========================  =====================================================
kernel                       numpy reference
===========================  =====================================================
:func:`joint_bounds`         ``limits.velocity_bounds`` + ``limits.acceleration_bounds``
:func:`task_qp`              ``TeleopIk._task_terms`` after the task evaluations
                             (saturation, ``limits.task_braking_scale``, ``damping``)
:func:`broad_phase`          ``SelfCollisionSafety.reach_m`` / ``broad_phase_m`` and the
                             carried bound of ``PairDistances.distances``
:func:`gradient_rows`        ``PairDistances.gradients`` after reading coal's results
:func:`barrier_qp`           ``SelfCollisionBarrier.qp_terms``
:func:`safety_rows`          ``SelfCollisionSafety.rows``
===========================  =====================================================

``tests/test_ik_kernels.py`` checks each against its reference to 1e-12 on inputs recorded
from the adversarial scripts, and a closed-loop run with the kernels against one without.
``TeleopIk(..., kernels=False)`` (or ``ASTRO_TELEOP_IK_KERNELS=0``) runs the numpy path.

Every kernel has an explicit signature, so it is compiled when this module is imported,
never in a control step. The machine code is cached on disk (``cache=True``: next to this
file, numba's user cache when that is read-only, or ``NUMBA_CACHE_DIR``): only the first
import after an install compiles (about 7 s here); later imports load it (about 0.5 s on top
of numba's own 0.4 s). Matrix products are written as loops: the sizes are tiny (17 joints,
~20 task rows) and numba's ``@`` would need SciPy's BLAS.
"""

from __future__ import annotations

import math
import os

import numpy as np
from numba import boolean, float64, intp, njit, types, void

ENABLED_BY_DEFAULT = os.environ.get("ASTRO_TELEOP_IK_KERNELS", "1") != "0"
"""Whether a new ``TeleopIk`` uses the kernels (``ASTRO_TELEOP_IK_KERNELS=0``: numpy)."""

_JIT = {"cache": True, "nogil": True, "fastmath": False}
# Explicit signatures: every kernel is compiled (or loaded from the cache) at import, never in
# a control step. Arrays are any-layout (pinocchio's matrices are column-major).
_F1, _F2, _I1, _B1 = float64[:], float64[:, :], intp[:], boolean[:]
_F = float64
_TASK_QP = void(_F1, _F2, _F1, _F2, _F1, _I1, _F1, _F1, _I1, _F2, _F1, _F, _F, _F, _F2, _F1, _F1)
_BROAD_PHASE = void(_F1, _F1, _F, _F1, _F2, _F, _F, _F, _F1, _F2, _F1, _F1, _F1, _B1)


@njit(float64(float64, float64, float64), **_JIT)
def _braking_speed(distance: float, a: float, lead_s: float) -> float:
    d = max(distance, 0.0)
    return a * (math.sqrt(lead_s * lead_s + 2.0 * d / a) - lead_s)


@njit(void(_F1, _F1, _F1, _F1, float64, _F1, _F1, float64, _F1, _F1), **_JIT)
def joint_bounds(
    q: np.ndarray,
    q_lower: np.ndarray,
    q_upper: np.ndarray,
    v_max: np.ndarray,
    recovery_speed: float,
    qdot_prev: np.ndarray,
    a_max: np.ndarray,
    dt_s: float,
    lb: np.ndarray,
    ub: np.ndarray,
) -> None:
    """Velocity bounds ``lb, ub`` [rad/s] (written in place): position, velocity, recovery,
    acceleration and braking envelopes, as ``velocity_bounds`` then ``acceleration_bounds``."""
    inv_dt = 1.0 / dt_s
    lead = 2.0 * dt_s
    for k in range(q.size):
        v_rec = min(recovery_speed, v_max[k])
        lb0 = min(max((q_lower[k] - q[k]) * inv_dt, -v_max[k]), v_rec)
        ub0 = max(min((q_upper[k] - q[k]) * inv_dt, v_max[k]), -v_rec)
        dv = a_max[k] * dt_s
        lo, hi = qdot_prev[k] - dv, qdot_prev[k] + dv
        env_ub = min(ub0, _braking_speed(q_upper[k] - q[k], a_max[k], lead))
        env_lb = max(lb0, -_braking_speed(q[k] - q_lower[k], a_max[k], lead))
        if q[k] < q_lower[k]:
            rec_lb = min(max(lb0, lo), hi)
            lb[k] = rec_lb
            ub[k] = max(min(max(env_ub, lo), hi), rec_lb)
        elif q[k] > q_upper[k]:
            rec_ub = min(max(ub0, lo), hi)
            ub[k] = rec_ub
            lb[k] = min(min(max(env_lb, lo), hi), rec_ub)
        else:
            lb[k] = min(max(lo, env_lb), env_ub)
            ub[k] = min(max(hi, env_lb), env_ub)


@njit(_TASK_QP, **_JIT)
def task_qp(
    e: np.ndarray,
    J: np.ndarray,
    weights: np.ndarray,
    selection: np.ndarray,
    gains: np.ndarray,
    group_starts: np.ndarray,
    group_limits: np.ndarray,
    group_gains: np.ndarray,
    task_starts: np.ndarray,
    task_selection: np.ndarray,
    a_max: np.ndarray,
    w_bar: float,
    lambda_e: float,
    braking_share: float,
    P: np.ndarray,
    c: np.ndarray,
    sq: np.ndarray,
) -> None:
    """Tasks' and damping's ``P, c`` of ``1/2 x^T P x + c^T x`` and the squared unsaturated
    errors ``sq`` (all written in place), from the stacked errors ``e`` and Jacobians ``J``
    (before selection) of the tasks, as ``TeleopIk._task_terms`` does with numpy.

    Groups are contiguous row ranges starting at ``group_starts`` (tasks likewise at
    ``task_starts``); ``weights`` are zero on the rows of inactive tasks.
    """
    m, nv = J.shape
    n_groups, n_tasks = group_starts.size, task_starts.size
    JS = J * selection
    for r in range(m):
        sq[r] = e[r] * e[r]
    e_sat = np.empty(m)
    brake_row = np.empty(m)
    a_sq = a_max * a_max
    for g in range(n_groups):
        r0 = group_starts[g]
        r1 = group_starts[g + 1] if g + 1 < n_groups else m
        dist_sq = 0.0
        for r in range(r0, r1):
            dist_sq += sq[r]
        dist = math.sqrt(dist_sq)
        scale = min(1.0, group_limits[g] / max(dist, 1e-300))
        sat_sq = 0.0
        for r in range(r0, r1):
            e_sat[r] = e[r] * scale
            sat_sq += e_sat[r] * e_sat[r]
        j_sq_a = 0.0
        for k in range(nv):
            col = 0.0
            for r in range(r0, r1):
                col += JS[r, k] * JS[r, k]
            j_sq_a += col * a_sq[k]
        alpha = braking_share * math.sqrt(j_sq_a)
        norm = max(math.sqrt(sat_sq), 1e-300)
        brake = min(max(math.sqrt(2.0 * alpha * dist) / (group_gains[g] * norm), 1e-3), 1.0)
        for r in range(r0, r1):
            brake_row[r] = brake
    damping = np.full(nv, w_bar)
    for t in range(n_tasks):
        r0 = task_starts[t]
        r1 = task_starts[t + 1] if t + 1 < n_tasks else m
        energy = 0.0
        for r in range(r0, r1):
            energy += weights[r] * e_sat[r] * e_sat[r]
        energy *= 0.5
        for k in range(nv):
            damping[k] += lambda_e * energy * task_selection[t, k]
    P[:, :] = 0.0
    c[:] = 0.0
    for r in range(m):
        wr = weights[r] / brake_row[r]
        if wr == 0.0:
            continue
        rate = gains[r] * e_sat[r] * brake_row[r]
        for i in range(nv):
            wj = JS[r, i] * wr
            if wj == 0.0:
                continue
            c[i] -= 2.0 * wj * rate
            for k in range(nv):
                P[i, k] += 2.0 * wj * JS[r, k]
    for k in range(nv):
        P[k, k] += 2.0 * damping[k]


@njit(_BROAD_PHASE, **_JIT)
def broad_phase(
    lb: np.ndarray,
    ub: np.ndarray,
    dt_s: float,
    a_max: np.ndarray,
    lever: np.ndarray,
    floor_m: float,
    gain: float,
    activation_m: float,
    h_ref: np.ndarray,
    q_ref: np.ndarray,
    q: np.ndarray,
    reach: np.ndarray,
    bound: np.ndarray,
    need: np.ndarray,
) -> None:
    """Per pair (written in place): ``reach`` [m], the most the linearised distance closes
    during the step, the lead and a stop within ``[lb, ub]``; ``bound`` [m], the lower bound
    carried from the pair's last exact distance; ``need``, whether that bound is below the
    broad-phase threshold (the pair then needs coal's exact distance)."""
    n_pairs, nv = lever.shape
    travel = np.empty(nv)
    step = np.empty(nv)
    for k in range(nv):
        v = max(abs(lb[k]), abs(ub[k]))
        travel[k] = v * (2.0 * dt_s + v / (2.0 * a_max[k]))
        step[k] = v * dt_s
    for p in range(n_pairs):
        closing, moved, drift = 0.0, 0.0, 0.0
        for k in range(nv):
            lev = lever[p, k]
            if lev == 0.0:
                continue
            closing += lev * travel[k]
            moved += lev * step[k]
            drift += lev * abs(q[k] - q_ref[p, k])
        reach[p] = closing
        threshold = max(floor_m + (closing + 1e-9) / gain, activation_m) + moved + 1e-4
        bound[p] = h_ref[p] - drift
        need[p] = bound[p] < threshold


@njit(void(_F2, _F2, _F2, _F2), **_JIT)
def gradient_rows(W: np.ndarray, J: np.ndarray, side: np.ndarray, G: np.ndarray) -> None:
    """Signed-distance gradients ``G`` (rows, written in place) [m/rad] from each pair's
    ``W = [n, p_1]`` (coal's normal, witness point 1), the world joint Jacobian ``J`` (6, nv)
    and ``side`` (+1 body 2 alone, -1 body 1 alone, 0 both or neither; rows of the pairs)."""
    n = W.shape[0]
    nv = J.shape[1]
    for i in range(n):
        nx, ny, nz = W[i, 0], W[i, 1], W[i, 2]
        px, py, pz = W[i, 3], W[i, 4], W[i, 5]
        cx = py * nz - pz * ny
        cy = pz * nx - px * nz
        cz = px * ny - py * nx
        for k in range(nv):
            s = side[i, k]
            if s == 0.0:
                G[i, k] = 0.0
                continue
            linear = nx * J[0, k] + ny * J[1, k] + nz * J[2, k]
            G[i, k] = s * (linear + cx * J[3, k] + cy * J[4, k] + cz * J[5, k])


@njit(void(_F2, _F1, float64, float64, float64, float64, _F2, _F1), **_JIT)
def barrier_qp(
    G: np.ndarray,
    h: np.ndarray,
    mu: float,
    activation_m: float,
    delta_m: float,
    horizon_s: float,
    P: np.ndarray,
    c: np.ndarray,
) -> None:
    """Add the relaxed barrier's ``tau^2 G^T diag(B'') G`` to ``P`` and ``tau G^T B'`` to
    ``c`` (in place), for pairs at (margin-shifted) distances ``h`` [m] below the activation
    distance, as ``SelfCollisionBarrier.qp_terms`` with ``barrier_slope_curvature``."""
    n, nv = G.shape
    d_a = activation_m
    tau_sq = horizon_s * horizon_s
    for i in range(n):
        x = max(h[i], delta_m)
        inv_x = 1.0 / x
        curv = mu * (inv_x * inv_x - 1.0 / (d_a * d_a))
        slope = (-mu / (d_a * d_a)) * (d_a - x) ** 2 * inv_x + curv * (h[i] - x)
        for a in range(nv):
            ga = G[i, a]
            if ga == 0.0:
                continue
            c[a] += horizon_s * ga * slope
            for b in range(nv):
                P[a, b] += tau_sq * ga * curv * G[i, b]


@njit(float64(float64, float64, float64, float64), **_JIT)
def _phi(g: float, x: float, dt_s: float, a: float) -> float:
    return min(g * (x * dt_s + x * abs(x) / (2.0 * a)), 0.0)


@njit(_I1(_F2, _F1, _F1, _F1, float64, _F1, float64, float64, float64, _F2, _F1), **_JIT)
def safety_rows(
    G: np.ndarray,
    h: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    dt_s: float,
    a_max: np.ndarray,
    floor_m: float,
    gain: float,
    separation_speed_m_s: float,
    A: np.ndarray,
    b: np.ndarray,
) -> np.ndarray:
    """Unit rows ``A x >= b`` [m/s] of the safety layer for pairs with gradients ``G`` and
    distances ``h`` [m] (written in place, first rows), as ``SelfCollisionSafety.rows``;
    returns the indices (into ``G``'s rows) of the rows kept, in order."""
    n, nv = G.shape
    travel = np.empty(nv)
    for k in range(nv):
        v = max(abs(lb[k]), abs(ub[k]))
        travel[k] = v * (2.0 * dt_s) + v * v / (2.0 * a_max[k])
    kept = np.empty(n, dtype=np.intp)
    n_kept = 0
    row = np.empty(nv)
    for i in range(n):
        margin = gain * (h[i] - floor_m)
        bound = 0.0
        for k in range(nv):
            bound += abs(G[i, k]) * travel[k]
        if not margin < bound + 1e-9:
            continue
        beta_sum = 0.0
        for k in range(nv):
            g = G[i, k]
            phi_lo = _phi(g, lb[k], dt_s, a_max[k])
            phi_hi = _phi(g, ub[k], dt_s, a_max[k])
            width = ub[k] - lb[k]
            sigma = (phi_hi - phi_lo) / width if width > 1e-12 else 0.0
            beta_sum += phi_lo - sigma * lb[k]
            row[k] = g + sigma * (1.0 / dt_s)
        rhs = -(margin + beta_sum) / dt_s
        if h[i] < floor_m:
            rhs = min(rhs, separation_speed_m_s)
        norm_sq, worst = 0.0, 0.0
        for k in range(nv):
            norm_sq += row[k] * row[k]
            worst += min(row[k] * lb[k], row[k] * ub[k])
        norm = math.sqrt(norm_sq)
        if not (worst < rhs and norm > 1e-9):
            continue
        inv = 1.0 / norm
        for k in range(nv):
            A[n_kept, k] = row[k] * inv
        b[n_kept] = rhs * inv
        kept[n_kept] = i
        n_kept += 1
    return kept[:n_kept]


_CLASSIFY = types.Tuple((_I1, _I1, _I1, _I1, _I1))(_F1, _F1, _I1, _F, _F, _F, _B1)


@njit(_CLASSIFY, **_JIT)
def classify_pairs(
    h: np.ndarray,
    reach: np.ndarray,
    body_pair: np.ndarray,
    activation_m: float,
    floor_m: float,
    gain: float,
    contact: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Which pairs need what this step, from their distances ``h`` [m] and ``reach`` [m], as
    ``PairDistances.in_contact``, ``SelfCollisionBarrier.active`` and
    ``SelfCollisionSafety.within_reach``: writes ``contact`` (the pair's bodies touch) in
    place and returns ``(near, near_slot, within, within_slot, needed)``: the barrier's pairs,
    the safety layer's, both sorted, their union ``needed``, and each one's position in it."""
    n = h.size
    touching = np.zeros(body_pair.max() + 1 if n else 0, dtype=np.bool_)
    for p in range(n):
        if h[p] < 0.0:
            touching[body_pair[p]] = True
    near = np.empty(n, dtype=np.intp)
    near_slot = np.empty(n, dtype=np.intp)
    within = np.empty(n, dtype=np.intp)
    within_slot = np.empty(n, dtype=np.intp)
    needed = np.empty(n, dtype=np.intp)
    n_near = n_within = n_needed = 0
    for p in range(n):
        contact[p] = touching[body_pair[p]]
        if contact[p]:
            continue
        is_near = h[p] < activation_m
        is_within = gain * (h[p] - floor_m) < reach[p] + 1e-9
        if not (is_near or is_within):
            continue
        if is_near:
            near[n_near] = p
            near_slot[n_near] = n_needed
            n_near += 1
        if is_within:
            within[n_within] = p
            within_slot[n_within] = n_needed
            n_within += 1
        needed[n_needed] = p
        n_needed += 1
    return (
        near[:n_near],
        near_slot[:n_near],
        within[:n_within],
        within_slot[:n_within],
        needed[:n_needed],
    )


_REDUCED_QP = types.Tuple((_F2, _F1, _F1, _F1, _F2, _F1, types.boolean))(
    _F2, _F1, _F1, _F1, _I1, _F2, _F1, _F, _F
)


@njit(_REDUCED_QP, **_JIT)
def reduced_qp(
    P: np.ndarray,
    c: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    idx: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    penalty_factor: float,
    slack_curvature: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """The QP over the involved velocities ``idx`` and one slack per safety row, as
    ``TeleopIk._solve`` / ``_solve_with_rows`` with ``SelfCollisionSafety.slack_weights``:
    ``(P_z, c_z, lb_z, ub_z, G_z, h_z, finite)`` of ``min 1/2 z^T P_z z + c_z^T z`` s.t.
    ``G_z z <= h_z``, ``lb_z <= z <= ub_z``, with ``z = (x[idx], s)``, rows
    ``-A x - s <= -b``, ``s >= 0`` at cost ``rho s``. ``P_z`` and ``G_z`` are column-major
    (piqp's layout); ``finite`` is False if ``P`` or ``c`` hold a non-finite value."""
    n, m = idx.size, b.size
    P_t = np.zeros((n + m, n + m))  # P_z^T, filled row-major: P_z is its column-major view
    c_z = np.empty(n + m)
    lb_z = np.empty(n + m)
    ub_z = np.empty(n + m)
    total = 0.0
    for i in range(n):
        c_z[i] = c[idx[i]]
        lb_z[i] = lb[idx[i]]
        ub_z[i] = ub[idx[i]]
        total += c_z[i]
        for k in range(n):
            P_t[k, i] = P[idx[i], idx[k]]
            total += P_t[k, i]
    G_t = np.zeros((n + m, m))  # G_z^T
    h_z = np.empty(m)
    if m:
        c_sq, p_sq, x_sq = 0.0, 0.0, 0.0
        for i in range(n):
            c_sq += c_z[i] * c_z[i]
            v = max(abs(lb_z[i]), abs(ub_z[i]))
            x_sq += v * v
            for k in range(n):
                p_sq += P_t[k, i] * P_t[k, i]
        rho = penalty_factor * max(math.sqrt(c_sq) + math.sqrt(p_sq) * math.sqrt(x_sq), 1.0)
        for j in range(m):
            P_t[n + j, n + j] = 2.0 * slack_curvature
            c_z[n + j] = rho
            lb_z[n + j] = 0.0
            ub_z[n + j] = np.inf
            for i in range(n):
                G_t[i, j] = -A[j, idx[i]]
            G_t[n + j, j] = -1.0
            h_z[j] = -b[j]
    return P_t.T, c_z, lb_z, ub_z, G_t.T, h_z, math.isfinite(total)
