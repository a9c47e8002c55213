"""IK tasks on extra frames of the robot TOML (``frames.<name> = {parent, xyz, rpy}``) on a
robot with a locked joint and a floating base, and the start-up ramp of the commands."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from robot_variants import twin7_variant

from astro_teleop.common.robot_model import RobotModel, load_robot
from astro_teleop.services.ik_server.ik import TeleopIk

GRIP_TASK = """
[frames.l_grip]                 # 8 cm beyond the palm, turned
parent = "l_palm"
xyz = [0.02, 0.0, -0.08]
rpy = [0.3, 0.0, -0.4]

[tasks.grip]
type = "pose"
frame = "l_grip"
joint_set = "larm"
orientation_weight = 0.3
"""


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory) -> RobotModel:
    folder: Path = tmp_path_factory.mktemp("twin7_grip")
    path = twin7_variant(folder, lock_waist_roll_rad=0.05, floating_base=True, extra_toml=GRIP_TASK)
    # The wrist's own pair starts within the barrier's reach and would hold the hand ~2 mm off
    # its target (an equilibrium with the comfort barrier, not a tracking error): ignore it.
    text = path.read_text().replace("ignore = [", 'ignore = [["l_ulna", "l_paw"], ', 1)
    path.write_text(text)
    return load_robot(path)


def test_a_task_on_an_extra_frame_converges_to_its_target(robot: RobotModel) -> None:
    dt = 0.004
    ik = TeleopIk(robot, dt_s=dt)
    q = robot.q_neutral.copy()
    start = ik.task_poses(q)["grip"]
    twist = pin.SE3(pin.rpy.rpyToMatrix(0.2, -0.15, 0.25), np.array([0.06, 0.05, 0.04]))
    target = pin.SE3(start.rotation @ twist.rotation, start.translation + twist.translation)
    for _ in range(int(2.5 / dt)):
        step = ik.step(q, {"grip": target})
        assert step.ok
        q = step.q_next
    reached = ik.task_poses(q)["grip"]
    err = pin.log6(target.inverse() * reached).vector
    assert np.linalg.norm(reached.translation - target.translation) < 1e-3, err
    assert np.linalg.norm(err[3:]) < 5e-3, err
    # Only the task's joint set moved (the locked waist_roll is not even a coordinate).
    others = [
        i for i, j in enumerate(robot.joint_names) if j not in robot.config.joint_sets["larm"]
    ]
    np.testing.assert_allclose(q[others], robot.q_neutral[others], atol=1e-6)


@pytest.mark.parametrize("which", ["astro", "twin7_locked"])
def test_commands_at_start_stay_under_the_velocity_limit_times_a_ramp(
    which: str, robot: RobotModel, ik_astro: RobotModel
) -> None:
    """From rest, step k (k = 1, 2, ...) commands at most ``min(1, k a dt / v_max) v_max``:
    the velocity limit scaled by a ramp of ``v_max / a`` seconds (``a`` the IK's share of the
    acceleration limit), however far the targets are. (The IK's acceleration bound, started
    from the measured velocity by ``reset_motion``, is this ramp: nothing else is needed.)"""
    robot = ik_astro if which == "astro" else robot
    dt = 0.004
    ik = TeleopIk(robot, dt_s=dt)
    q = robot.q_neutral.copy()
    far = {
        name: pin.SE3(
            pin.rpy.rpyToMatrix(1.0, -0.8, 1.2), T.translation + np.array([0.4, -0.3, 0.5])
        )
        for name, T in ik.task_poses(q).items()
    }
    ik.reset_motion()  # a (re)start from a measurement at rest, as the IK server does
    reached_limit = np.zeros(robot.nv, dtype=bool)
    for k in range(1, int(1.0 / dt)):
        step = ik.step(q, far)
        ramp = np.minimum(1.0, k * ik.a_max * dt / robot.v_max)
        assert np.all(np.abs(step.qdot) <= ramp * robot.v_max + 1e-9), k
        reached_limit |= np.abs(step.qdot) > 0.5 * robot.v_max
        q = step.q_next
    assert reached_limit.any()  # the targets are far enough for the limit to matter
