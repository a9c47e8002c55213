"""The optional joint acceleration limit (``[ik] max_acceleration_rad_s2``, off for Astro)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
from hypothesis import given, settings
from hypothesis import strategies as st

from astro_teleop.common.robot_model import builtin_robot_config, load_robot
from astro_teleop.services.ik_server.ik import TeleopIk
from astro_teleop.services.ik_server.ik.limits import (
    acceleration_bounds,
    braking_speed,
    velocity_bounds,
)

vec = st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6).map(np.array)


@settings(max_examples=300, deadline=None)
@given(q=vec, qdot_prev=vec, a_max=st.floats(0.5, 50.0))
def test_bounds_are_consistent_and_limit_acceleration_where_possible(
    q: np.ndarray, qdot_prev: np.ndarray, a_max: float
) -> None:
    lo_q, hi_q, v_max, dt = np.full(6, -1.0), np.full(6, 1.0), np.full(6, 2.0), 0.004
    lb0, ub0 = velocity_bounds(q, lo_q, hi_q, v_max, dt)
    lb, ub = acceleration_bounds(lb0, ub0, q, lo_q, hi_q, qdot_prev, a_max, dt)
    assert np.all(lb <= ub + 1e-12)
    # Position and velocity limits keep priority: never widened.
    assert np.all(lb >= lb0 - 1e-12) and np.all(ub <= ub0 + 1e-12)
    # Inside the limits and slower than the braking envelope, the step respects a_max.
    inside = (q > lo_q) & (q < hi_q)
    slow = np.abs(qdot_prev) + a_max * dt < braking_speed(np.minimum(q - lo_q, hi_q - q), a_max, dt)
    slow &= np.abs(qdot_prev) + a_max * dt < v_max
    ok = inside & slow
    dv = a_max * dt + 1e-12
    assert np.all(lb[ok] >= qdot_prev[ok] - dv) and np.all(ub[ok] <= qdot_prev[ok] + dv)


def test_ik_with_acceleration_limit_ramps_velocity_and_respects_limits() -> None:
    robot = load_robot(builtin_robot_config("astro"))
    a_max = 10.0
    robot.config.ik = dataclasses.replace(robot.config.ik, max_acceleration_rad_s2=a_max)
    ik = TeleopIk(robot)
    q = robot.q_neutral.copy()
    start = ik.task_poses(q)["left_hand"]
    target = pin.SE3(start.rotation, start.translation + np.array([0.15, -0.05, 0.1]))
    qdot_prev = np.zeros(robot.nv)
    for _ in range(600):
        step = ik.step(q, {"left_hand": target})
        assert step.ok
        assert np.max(np.abs(step.qdot - qdot_prev)) <= a_max * ik.dt_s + 1e-9
        assert np.all(step.q_next >= robot.q_lower - 1e-9)
        assert np.all(step.q_next <= robot.q_upper + 1e-9)
        qdot_prev, q = step.qdot, step.q_next
    reached = ik.task_poses(q)["left_hand"].translation
    assert np.linalg.norm(reached - target.translation) < 1e-3
    ik.reset_motion()
    assert np.all(ik.qdot_prev == 0.0)
