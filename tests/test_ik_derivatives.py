"""Finite-difference checks of every analytic derivative of the IK.

Task Jacobians (with selection), signed-distance gradients (separated and in penetration),
and the relaxed barrier's slope and curvature, plus the barrier's QP gradient term.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from astro_teleop.common.robot_model import RobotModel
from astro_teleop.services.ik_server.ik import (
    RelativePoseTask,
    SelfCollisionBarrier,
    TeleopIk,
    relaxed_barrier,
)

EPS = 1e-6


def _random_q(robot: RobotModel, rng: np.random.Generator) -> np.ndarray:
    margin = 0.05
    return rng.uniform(robot.q_lower + margin, robot.q_upper - margin)


def _random_target(rng: np.random.Generator, around: pin.SE3) -> pin.SE3:
    """A world target near ``around`` (errors of a few cm and ~0.5 rad)."""
    R = around.rotation @ pin.exp3(rng.normal(scale=0.3, size=3))
    return pin.SE3(R, around.translation + rng.normal(scale=0.05, size=3))


@pytest.mark.parametrize("robot_name", ["ik_astro", "ik_twin7"])
def test_task_jacobians_match_finite_differences(
    robot_name: str, request: pytest.FixtureRequest
) -> None:
    """``J S = -de/dq`` on the joint set's columns; all other columns exactly zero.

    Every task type of both robots, including ``relative_pose`` (target near the current
    relative pose of its two frames)."""
    robot: RobotModel = request.getfixturevalue(robot_name)
    ik = TeleopIk(robot)
    model, data = robot.model, robot.model.createData()
    rng = np.random.default_rng(1)
    assert any(isinstance(t, RelativePoseTask) for t in ik.tasks.values())
    for _ in range(4):
        q = _random_q(robot, rng)
        pin.computeJointJacobians(model, data, q)
        pin.framesForwardKinematics(model, data, q)
        for task in ik.tasks.values():
            target = None
            if isinstance(task, RelativePoseTask):
                target = _random_target(rng, task.relative_pose(data))
            elif task.needs_target:
                target = _random_target(rng, pin.SE3(data.oMf[task.frame_id]))
            pin.computeJointJacobians(model, data, q)
            _e, J = task.evaluate(q, data, target)
            outside = np.setdiff1d(np.arange(robot.nv), task.dofs)
            assert np.all(J[:, outside] == 0.0), task.name
            J_fd = np.zeros_like(J)
            for k in task.dofs:
                dq = np.zeros(robot.nv)
                dq[k] = EPS
                qp, qm = pin.integrate(model, q, dq), pin.integrate(model, q, -dq)
                pin.computeJointJacobians(model, data, qp)
                ep, _ = task.evaluate(qp, data, target)
                pin.computeJointJacobians(model, data, qm)
                em, _ = task.evaluate(qm, data, target)
                J_fd[:, k] = -(ep - em) / (2 * EPS)
            np.testing.assert_allclose(J, J_fd, atol=1e-6, err_msg=task.name)


def _signed_distance_cases(robot: RobotModel, rng: np.random.Generator) -> list[np.ndarray]:
    """Eight random configurations plus eight random ones with some pair in penetration."""
    ik = TeleopIk(robot)
    cases = [_random_q(robot, rng) for _ in range(8)]
    penetrating = []
    while len(penetrating) < 8:
        q = _random_q(robot, rng)
        if ik.pair_distances(q).min() < 0.0:
            penetrating.append(q)
    return cases + penetrating


@pytest.mark.parametrize("robot_name", ["ik_astro", "ik_twin7"])
def test_signed_distance_gradients_match_finite_differences(
    robot_name: str, request: pytest.FixtureRequest
) -> None:
    """``dh/dq`` from coal's normal and witness points vs central differences of ``h``."""
    robot: RobotModel = request.getfixturevalue(robot_name)
    barrier = SelfCollisionBarrier(robot)
    model, data = robot.model, robot.model.createData()
    rng = np.random.default_rng(2)
    n_penetrating = n_checked = 0
    for q in _signed_distance_cases(robot, rng):
        pin.computeJointJacobians(model, data, q)
        h = barrier.distances(data)
        # Pairs within 20 cm: the interesting ones (far pairs are equally smooth).
        pairs = np.flatnonzero(h < 0.2)
        if pairs.size == 0:
            continue
        G = barrier.gradients(data, pairs)
        G_fd = np.zeros_like(G)
        for k in range(robot.nv):
            dq = np.zeros(robot.nv)
            dq[k] = EPS
            pin.forwardKinematics(model, data, pin.integrate(model, q, dq))
            hp = barrier.distances(data)[pairs]
            pin.forwardKinematics(model, data, pin.integrate(model, q, -dq))
            hm = barrier.distances(data)[pairs]
            G_fd[:, k] = (hp - hm) / (2 * EPS)
        for row, i in enumerate(pairs):
            np.testing.assert_allclose(
                G[row], G_fd[row], atol=2e-5, err_msg=f"{barrier.pair_names[i]} h={h[i]:.4f}"
            )
        n_penetrating += int(np.sum(h[pairs] < 0.0))
        n_checked += pairs.size
    assert n_penetrating >= 8, "the cases must include pairs in penetration"
    assert n_checked >= 30


def test_relaxed_barrier_derivatives_and_continuity() -> None:
    mu, d_a, delta = 1.5, 0.05, 0.01
    h = np.concatenate([np.linspace(-0.03, 0.08, 221), [delta, d_a, delta - 1e-9, d_a - 1e-9]])
    value, slope, curv = relaxed_barrier(h, mu, d_a, delta)
    eps = 1e-7
    vp, sp, _ = relaxed_barrier(h + eps, mu, d_a, delta)
    vm, sm, _ = relaxed_barrier(h - eps, mu, d_a, delta)
    np.testing.assert_allclose(slope, (vp - vm) / (2 * eps), rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(curv, (sp - sm) / (2 * eps), rtol=1e-4, atol=1e-2)
    # Zero (value, slope, curvature) beyond the activation distance; C2 across d_a and delta.
    far = h >= d_a
    assert np.all(value[far] == 0.0) and np.all(slope[far] == 0.0) and np.all(curv[far] == 0.0)
    for x in (delta, d_a):
        lo = relaxed_barrier(np.array([x - 1e-9]), mu, d_a, delta)
        hi = relaxed_barrier(np.array([x + 1e-9]), mu, d_a, delta)
        for a, b in zip(lo, hi, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-4)
    # Convex and decreasing where active, finite in penetration, log-like inside.
    near = h < d_a
    assert np.all(slope[near] < 0.0) and np.all(curv[near] > 0.0)
    assert np.all(np.isfinite(value))
    np.testing.assert_allclose(
        relaxed_barrier(np.array([0.02]), mu, d_a, delta)[0],
        mu * (-np.log(0.4) + 2 * (0.4 - 1) - 0.5 * (0.16 - 1)),
    )


def test_barrier_qp_gradient_matches_finite_differences(ik_astro: RobotModel) -> None:
    """``c_add = d/dx sum_j B(h_j(q + tau x) - m)`` at ``x = 0`` (``m`` the safety margin);
    ``P_add`` is the Gauss-Newton Hessian ``tau^2 G^T diag(B'') G`` (symmetric PSD)."""
    robot = ik_astro
    barrier = SelfCollisionBarrier(robot)
    assert barrier.margin_m > 0.0  # the shifted barrier is what is checked
    model, data = robot.model, robot.model.createData()
    q = robot.q_from_dict(
        {"left_shoulder_roll": -0.25, "left_shoulder_yaw": -0.9, "left_elbow": 1.9}
    )
    pin.computeJointJacobians(model, data, q)
    h = barrier.distances(data)
    active, _G, P_add, c_add = barrier.qp_terms(data, h)
    assert active.size > 0

    def cost(x: np.ndarray) -> float:
        pin.forwardKinematics(model, data, pin.integrate(model, q, barrier.horizon_s * x))
        return float(barrier.cost(barrier.distances(data))[0].sum())

    grad_fd = np.zeros(robot.nv)
    for k in range(robot.nv):
        dx = np.zeros(robot.nv)
        dx[k] = 1e-6
        grad_fd[k] = (cost(dx) - cost(-dx)) / 2e-6
    np.testing.assert_allclose(c_add, grad_fd, atol=1e-4 * max(1.0, np.abs(grad_fd).max()))
    np.testing.assert_allclose(P_add, P_add.T)
    assert np.linalg.eigvalsh(P_add).min() > -1e-9
