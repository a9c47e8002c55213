"""The robot's acceleration limit in the IK (``acceleration_limit_rad_s2``, shared with the
bridge): consistent bounds, commands within the limit, braking before joint limits, gentle
recovery from beyond a limit, and commands the bridge's limiter executes as sent.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from hypothesis import given, settings
from hypothesis import strategies as st

from astro_teleop.common.robot_model import RobotModel
from astro_teleop.services.ik_server.ik import TeleopIk
from astro_teleop.services.ik_server.ik.limits import (
    acceleration_bounds,
    braking_speed,
    velocity_bounds,
)
from astro_teleop.services.robot_bridge.limiter import MotionLimiter
from astro_teleop.services.robot_bridge.spec import RobotSpec

vec = st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6).map(np.array)


@settings(max_examples=300, deadline=None)
@given(q=vec, qdot_prev=vec, a_max=st.floats(0.5, 50.0))
def test_bounds_are_consistent_and_limit_acceleration(
    q: np.ndarray, qdot_prev: np.ndarray, a_max: float
) -> None:
    lo_q, hi_q, v_max, dt = np.full(6, -1.0), np.full(6, 1.0), np.full(6, 2.0), 0.004
    lb0, ub0 = velocity_bounds(q, lo_q, hi_q, v_max, dt, recovery_speed_rad_s=0.5)
    lb, ub = acceleration_bounds(lb0, ub0, q, lo_q, hi_q, qdot_prev, a_max, dt)
    assert np.all(lb <= ub + 1e-12)
    dv = a_max * dt + 1e-12
    inside = (q >= lo_q) & (q <= hi_q)
    # Inside the limits, position and velocity limits keep priority: never widened...
    assert np.all(lb[inside] >= lb0[inside] - 1e-12) and np.all(ub[inside] <= ub0[inside] + 1e-12)
    # ...and a joint slow enough for the braking envelope gets the acceleration limit.
    room = braking_speed(np.minimum(q - lo_q, hi_q - q), a_max, dt)
    slow = inside & (np.abs(qdot_prev) + a_max * dt < np.minimum(room, v_max))
    assert np.all(lb[slow] >= qdot_prev[slow] - dv) and np.all(ub[slow] <= qdot_prev[slow] + dv)
    # Outside, the recovery is ramped: a velocity within a dt of the previous one is allowed.
    out = ~inside & (np.abs(qdot_prev) < 2.0)
    assert np.all(lb[out] <= qdot_prev[out] + dv) and np.all(ub[out] >= qdot_prev[out] - dv)


def _executed(
    ik: TeleopIk, targets: dict[str, pin.SE3], steps: int
) -> tuple[float, float, np.ndarray]:
    """Run ``ik`` from neutral through the bridge's limiter as the IK server feeds it; return
    the largest commanded acceleration [rad/s^2], reference error [rad] and the final ``q``."""
    robot = ik.robot
    limiter = MotionLimiter(RobotSpec.from_robot_model(robot))
    limiter.reset(robot.q_neutral)
    q, qdot = robot.q_neutral.copy(), np.zeros(robot.nv)
    accel = ref_error = 0.0
    for _ in range(steps):
        s = ik.step(q, targets)
        assert s.ok
        assert np.all(s.q_next >= robot.q_lower - 1e-9) and np.all(s.q_next <= robot.q_upper + 1e-9)
        accel = max(accel, float(np.max(np.abs(s.qdot - qdot))) / ik.dt_s)
        ref, _ = limiter.step(ik.dt_s, s.q_next, s.qdot)
        ref_error = max(ref_error, float(np.max(np.abs(ref - s.q_next - s.qdot * ik.dt_s))))
        q, qdot = s.q_next, s.qdot
    return accel, ref_error, q


def test_commands_respect_the_robot_acceleration_limit_and_reach(ik_astro: RobotModel) -> None:
    """A 20 cm hand move: every command within the robot's limit (the IK uses its share),
    the bridge executes it as sent, and the target is reached. On main the IK ignored
    ``acceleration_limit_rad_s2`` (hundreds of rad/s^2 commanded)."""
    ik = TeleopIk(ik_astro)
    start = ik.task_poses(ik_astro.q_neutral)["left_hand"]
    target = pin.SE3(start.rotation, start.translation + np.array([0.15, -0.05, 0.1]))
    accel, ref_error, q = _executed(ik, {"left_hand": target}, 600)
    assert accel <= ik_astro.config.ik.acceleration_share * ik_astro.a_max.max() + 1e-6
    assert ref_error < 5e-4
    reached = ik.task_poses(q)["left_hand"].translation
    assert np.linalg.norm(reached - target.translation) < 1e-3
    ik.reset_motion()
    assert np.all(ik.qdot_prev == 0.0)


def test_braking_before_a_joint_limit_is_executed_as_commanded(ik_astro: RobotModel) -> None:
    """A hand target above the head, beyond reach, drives the wrist pitch into its limit: the
    IK brakes within the acceleration limit and one step early (the limiter's lead), so the
    limiter's reference never has to clip at the limit: it stays on the commanded path."""
    ik = TeleopIk(ik_astro)
    start = ik.task_poses(ik_astro.q_neutral)["left_hand"]
    far = pin.SE3(start.rotation, np.array([0.0, 0.3, 1.6]))
    accel, ref_error, q = _executed(ik, {"left_hand": far}, 500)
    wrist = ik_astro.joint_names.index("left_wrist_pitch")
    assert min(q[wrist] - ik_astro.q_lower[wrist], ik_astro.q_upper[wrist] - q[wrist]) < 1e-6
    assert accel <= ik.a_max.max() + 1e-6
    assert ref_error < 5e-4
