"""The IK's compiled kernels (``ik/kernels.py``) against their numpy references.

Each stage of one step is run by two ``TeleopIk`` instances, one with the kernels and one on
numpy, on identical inputs: the scripted hands-through-the-body motion of the benchmark,
random postures (some in penetration, some beyond the joint limits), random previous
velocities. Every output agrees to 1e-12. A closed-loop run with the kernels then follows the
numpy run's trajectory.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from astro_teleop.common.robot_model import RobotModel, builtin_robot_config, load_robot
from astro_teleop.services.ik_server.ik import TeleopIk

TOL = {"rtol": 1e-12, "atol": 1e-12}
DT = 0.004


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return load_robot(builtin_robot_config("astro"))


def _cases(robot: RobotModel, ik: TeleopIk, n: int, seed: int):
    """``(q, qdot_prev, targets)``: random postures (10 % beyond a limit by up to 0.2 rad)
    with every task's target moved up to 0.3 m / 1 rad from its current pose."""
    rng = np.random.default_rng(seed)
    span = robot.q_upper - robot.q_lower
    for k in range(n):
        q = rng.uniform(robot.q_lower, robot.q_upper)
        if k % 10 == 0:
            j = rng.integers(q.size)
            q[j] = (robot.q_upper if k % 20 else robot.q_lower)[j] + rng.uniform(-0.2, 0.2)
        qdot_prev = rng.uniform(-0.3, 0.3, q.size) * np.minimum(span, robot.v_max)
        targets = {}
        for name, pose in ik.task_poses(q).items():
            if rng.random() < 0.2:
                continue  # some tasks without target: inactive rows
            delta = pin.exp6(np.concatenate([rng.uniform(-0.3, 0.3, 3), rng.uniform(-1, 1, 3)]))
            targets[name] = pose * delta
        yield q, qdot_prev, targets


def _pair(robot: RobotModel) -> tuple[TeleopIk, TeleopIk]:
    return TeleopIk(robot, DT, kernels=True), TeleopIk(robot, DT, kernels=False)


def test_each_stage_matches_numpy(robot: RobotModel) -> None:
    fast, ref = _pair(robot)
    checked = {"rows": 0, "barrier": 0, "skipped_pairs": 0}
    for q, qdot_prev, targets in _cases(robot, ref, 120, seed=11):
        fast.qdot_prev, ref.qdot_prev = qdot_prev.copy(), qdot_prev.copy()
        for ik in (fast, ref):
            pin.computeJointJacobians(ik.model, ik.data, q)
        # Bounds (velocity, position, recovery, acceleration, braking envelopes).
        lb, ub = ref.bounds(q, DT)
        lb_k, ub_k = fast.bounds(q, DT)
        np.testing.assert_allclose(lb_k, lb, **TOL)
        np.testing.assert_allclose(ub_k, ub, **TOL)
        # Tasks, saturation, task braking and per-set damping.
        P, c, involved, sq, active = ref._task_terms(q, targets)
        P_k, c_k, involved_k, sq_k, active_k = fast._task_terms(q, targets)
        np.testing.assert_allclose(P_k, P, **TOL)
        np.testing.assert_allclose(c_k, c, **TOL)
        np.testing.assert_allclose(sq_k, sq, **TOL)
        assert active_k == active and np.array_equal(involved_k, involved)
        # Broad phase, from the same carried references.
        fast.pairs._h_ref[:] = ref.pairs._h_ref
        fast.pairs._q_ref[:] = ref.pairs._q_ref
        act = ref.barrier.activation_m
        reach, bound, need = ref.safety.broad_phase(act, lb, ub, DT, q)
        reach_k, bound_k, need_k = fast.safety.broad_phase(act, lb, ub, DT, q)
        np.testing.assert_allclose(reach_k, reach, **TOL)
        np.testing.assert_allclose(bound_k[np.isfinite(bound)], bound[np.isfinite(bound)], **TOL)
        assert np.array_equal(need_k, need)
        h = ref.pairs.exact_where(ref.data, need, bound, q)
        h_k = fast.pairs.exact_where(fast.data, need_k, bound_k, q)
        np.testing.assert_allclose(h_k, h, **TOL)
        checked["skipped_pairs"] += int((~need).sum())
        for a, b in zip(fast._classify_pairs(h, reach), ref._classify_pairs(h, reach), strict=True):
            assert np.array_equal(a, b)
        # Gradients, barrier terms and safety rows of the pairs that need them.
        contact = ref.pairs.in_contact(h)
        idx = np.union1d(ref.barrier.active(h, contact), ref.safety.within_reach(h, reach, contact))
        if idx.size == 0:
            continue
        G = ref.pairs.gradients(ref.data, idx)
        np.testing.assert_allclose(fast.pairs.gradients(fast.data, idx), G, **TOL)
        _, _, P_bar, c_bar = ref.barrier.qp_terms(
            ref.data, h, G[np.isin(idx, np.flatnonzero(h < act))], contact
        )
        _, _, P_bar_k, c_bar_k = fast.barrier.qp_terms(
            fast.data, h, G[np.isin(idx, np.flatnonzero(h < act))], contact
        )
        np.testing.assert_allclose(P_bar_k, P_bar, **TOL)
        np.testing.assert_allclose(c_bar_k, c_bar, **TOL)
        checked["barrier"] += int(np.abs(P_bar).sum() > 0)
        rows = ref.safety.rows(idx, h[idx], G, lb, ub, DT)
        rows_k = fast.safety.rows(idx, h[idx], G, lb, ub, DT)
        assert np.array_equal(rows_k.pairs, rows.pairs)
        np.testing.assert_allclose(rows_k.A, rows.A, **TOL)
        np.testing.assert_allclose(rows_k.b, rows.b, **TOL)
        checked["rows"] += rows.size
    # The random cases must exercise every stage, or the comparison proves nothing there.
    assert checked["rows"] > 0 and checked["barrier"] > 0 and checked["skipped_pairs"] > 0


def test_closed_loop_follows_the_numpy_path(robot: RobotModel) -> None:
    """Hands swapped across the chest and pushed into the torso and the head every 0.4 s:
    the commands of the two paths stay within 1e-9 rad/s over 1000 steps, through barrier
    terms and safety rows."""
    fast, ref = _pair(robot)
    q_f = q_r = robot.q_neutral.copy()
    start = ref.task_poses(q_r)
    goals = [
        {
            "left_hand": start["right_hand"].translation,
            "right_hand": start["left_hand"].translation,
        },
        {"left_hand": np.array([0.0, 0.0, 0.65]), "right_hand": np.array([0.05, 0.0, 0.95])},
    ]
    worst, rows, near = 0.0, 0, 0
    for k in range(1000):
        targets = {name: pin.SE3(pose) for name, pose in start.items()}
        for name, p in goals[(k // 100) % 2].items():
            targets[name].translation = p
        a, b = fast.step(q_f, targets), ref.step(q_r, targets)
        worst = max(worst, float(np.abs(a.qdot - b.qdot).max()))
        assert a.safety_rows == b.safety_rows
        rows += b.safety_rows
        near += len(b.active_pairs)
        q_f, q_r = a.q_next, b.q_next
    assert worst < 1e-9, f"the kernels' commands left the numpy path by {worst:.2e} rad/s"
    assert rows > 0 and near > 0
