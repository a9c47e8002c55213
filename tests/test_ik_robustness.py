"""Robustness of the control-loop step: limits violated at start, failed solves, backends."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import astro_teleop.services.ik_server.ik.solver as solver_module
from astro_teleop.common.robot_model import RobotModel
from astro_teleop.services.ik_server.ik import TeleopIk, velocity_bounds


def test_bounds_stay_consistent_outside_the_limits() -> None:
    """Outside a limit the joint must come back at the recovery speed, not pinned at
    ``lb = ub = v_max`` (as main did 200 mrad outside): it may go faster if asked."""
    q_lo, q_hi, v_max = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0]), np.full(3, 2.0)
    q = np.array([-1.2, 0.0, 1.2])  # 200 mrad below, inside, 200 mrad above
    lb, ub = velocity_bounds(q, q_lo, q_hi, v_max, 0.004, recovery_speed_rad_s=0.5)
    assert np.all(lb < ub)
    assert lb[0] == pytest.approx(0.5) and ub[0] == pytest.approx(2.0)
    assert ub[2] == pytest.approx(-0.5) and lb[2] == pytest.approx(-2.0)
    np.testing.assert_allclose([lb[1], ub[1]], [-2.0, 2.0])


def test_joint_started_outside_its_limit_is_brought_back(ik_astro: RobotModel) -> None:
    ik = TeleopIk(ik_astro)
    elbow = ik_astro.joint_names.index("left_elbow")
    pitch = ik_astro.joint_names.index("torso_pitch")
    q = ik_astro.q_neutral.copy()
    q[elbow] = ik_astro.q_lower[elbow] - 0.2
    q[pitch] = ik_astro.q_upper[pitch] + 0.1
    targets = ik.task_poses(ik_astro.q_neutral)
    qdot = np.zeros(ik_astro.nv)
    for _ in range(150):  # 200 mrad at >= 0.5 rad/s, ramped within the acceleration limit
        s = ik.step(q, targets)
        assert s.ok
        assert np.all(np.abs(s.qdot - qdot) <= ik.a_max * ik.dt_s + 1e-9)  # gently
        q, qdot = s.q_next, s.qdot
    assert ik_astro.q_lower[elbow] <= q[elbow] and q[pitch] <= ik_astro.q_upper[pitch]
    for _ in range(100):
        q = ik.step(q, targets).q_next
        assert np.all(q >= ik_astro.q_lower - 1e-9) and np.all(q <= ik_astro.q_upper + 1e-9)


def test_failed_solve_brakes_and_counts(
    ik_astro: RobotModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    ik = TeleopIk(ik_astro)
    q = ik_astro.q_neutral.copy()
    target = ik.task_poses(q)["left_hand"]
    target.translation = target.translation + np.array([0.1, 0.0, 0.0])
    monkeypatch.setattr(solver_module, "solve_qp", lambda *args, **kwargs: None)
    s = ik.step(q, {"left_hand": target})
    assert not s.ok and ik.failures == 1
    assert np.all(s.qdot == 0.0) and np.array_equal(s.q_next, q)  # at rest: holds
    # Moving, a failure brakes within the acceleration limit instead of an impossible stop.
    ik.reset_motion(np.full(ik_astro.nv, 0.5))
    s = ik.step(q, {"left_hand": target})
    assert not s.ok and ik.failures == 2
    np.testing.assert_allclose(s.qdot, 0.5 - ik.a_max * ik.dt_s)


def test_non_finite_target_does_not_raise(ik_astro: RobotModel) -> None:
    ik = TeleopIk(ik_astro)
    q = ik_astro.q_neutral.copy()
    bad = pin.SE3(np.eye(3), np.array([np.nan, 0.0, 0.5]))
    s = ik.step(q, {"left_hand": bad})
    assert not s.ok and ik.failures == 1 and np.all(s.qdot == 0.0)
    assert ik.step(q, {}).ok  # and the next step is fine


def test_unknown_task_name_lists_the_valid_tasks(ik_astro: RobotModel) -> None:
    ik = TeleopIk(ik_astro)
    with pytest.raises(KeyError, match="left_hand"):
        ik.step(ik_astro.q_neutral, {"left_hnd": pin.SE3.Identity()})


def test_qpsolvers_backend_gives_the_same_step(ik_astro: RobotModel) -> None:
    """piqp called directly and piqp through qpsolvers solve the same QP."""
    dense = TeleopIk(ik_astro)
    wrapped = TeleopIk(ik_astro)
    wrapped.backend = "qpsolvers"
    q = ik_astro.q_from_dict({"left_shoulder_roll": -0.25, "left_elbow": 1.9})
    targets = dense.task_poses(ik_astro.q_neutral)
    targets["left_hand"].translation = targets["left_hand"].translation + np.array(
        [-0.3, -0.2, 0.0]
    )
    a, b = dense.step(q, targets), wrapped.step(q, targets)
    assert a.ok and b.ok and a.active_pairs
    np.testing.assert_allclose(a.qdot, b.qdot, atol=1e-6)


def test_dt_is_configurable_per_step(ik_astro: RobotModel) -> None:
    ik = TeleopIk(ik_astro, dt_s=0.004)
    q = ik_astro.q_neutral.copy()
    target = ik.task_poses(q)["left_hand"]
    target.translation = target.translation + np.array([0.05, 0.0, 0.0])
    s1 = ik.step(q, {"left_hand": target}, dt_s=0.001)
    np.testing.assert_allclose(pin.difference(ik_astro.model, q, s1.q_next), s1.qdot * 0.001)
    with pytest.raises(ValueError, match="dt_s"):
        TeleopIk(ik_astro, dt_s=0.0)
