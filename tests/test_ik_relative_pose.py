"""The relative-pose task (hand-offset lock): the two hands move as one rigid pair.

Both hand targets move as a rigid pair (translated and yawed about the pair's centre, as the
IK server's lock makes them); one arm lags or reaches the end of its workspace. With the
``relative_pose`` task active (high weight) the palms' relative pose stays within 5 mm and
2 deg of the locked one, while the absolute hand tasks still track as far as the pair can go;
without it, the same motion pulls the hands apart by more than that.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import pytest

from astro_teleop.common.robot_model import RobotModel
from astro_teleop.services.ik_server.ik import TeleopIk

REL_TOL_M = 5e-3
REL_TOL_RAD = np.radians(2.0)


@dataclass
class PairRun:
    rel_error_m: float
    """Maximum relative position error over the run [m]."""
    rel_error_rad: float
    """Maximum relative rotation error over the run [rad]."""
    final_hand_error_m: float
    """Mean palm-to-target distance at the end [m]."""
    centre_moved_m: float
    """How far the palms' centre moved along the commanded displacement [m]."""
    final_qdot: float
    """Largest joint speed at the last step [rad/s]."""
    still_joints_moved: float
    """Largest speed of any joint outside both arms over the run [rad/s]."""


def _hands(robot: RobotModel) -> tuple[str, str]:
    return robot.config.hands["left"].task, robot.config.hands["right"].task


def _run_pair(
    robot: RobotModel,
    lock: bool,
    yaw_deg: float,
    dp_m: tuple[float, float, float],
    move_s: float,
    hold_s: float = 2.0,
    dt_s: float = 0.004,
) -> PairRun:
    """Move both hand targets as a rigid pair from neutral, with or without the lock task."""
    ik = TeleopIk(robot, dt_s=dt_s)
    lt, rt = _hands(robot)
    lock_task = robot.config.hand_lock_task
    q = robot.q_neutral.copy()
    start = ik.task_poses(q)
    rel0 = ik.relative_poses(q)[lock_task]
    L0, R0 = start[lt], start[rt]
    c0 = 0.5 * (L0.translation + R0.translation)
    dp = np.asarray(dp_m)
    arms = robot.joint_set_dofs(robot.config.tasks[lock_task].joint_set)
    others = np.setdiff1d(np.arange(robot.nv), arms)
    n_move = round(move_s / dt_s)
    worst_m = worst_rad = still = 0.0
    targets: dict[str, pin.SE3] = {}
    step = None
    for k in range(n_move + round(hold_s / dt_s)):
        s = min(1.0, k / n_move)
        s = s * s * (3.0 - 2.0 * s)
        dR = pin.rpy.rpyToMatrix(0.0, 0.0, np.radians(yaw_deg) * s)
        targets = {
            name: pin.SE3(dR @ T0.rotation, c0 + dp * s + dR @ (T0.translation - c0))
            for name, T0 in ((lt, L0), (rt, R0))
        }
        if lock:
            targets[lock_task] = rel0
        step = ik.step(q, targets)
        assert step.ok
        q = step.q_next
        assert np.all(q >= robot.q_lower - 1e-9) and np.all(q <= robot.q_upper + 1e-9)
        d = rel0.actInv(ik.relative_poses(q)[lock_task])
        worst_m = max(worst_m, float(np.linalg.norm(d.translation)))
        worst_rad = max(worst_rad, float(np.linalg.norm(pin.log3(d.rotation))))
        if not step.active_pairs:
            still = max(still, float(np.abs(step.qdot[others]).max(initial=0.0)))
    assert step is not None
    poses = ik.task_poses(q)
    centre = 0.5 * (poses[lt].translation + poses[rt].translation)
    return PairRun(
        rel_error_m=worst_m,
        rel_error_rad=worst_rad,
        final_hand_error_m=float(
            np.mean(
                [np.linalg.norm(poses[h].translation - targets[h].translation) for h in (lt, rt)]
            )
        ),
        centre_moved_m=float((centre - c0) @ dp / np.linalg.norm(dp)),
        final_qdot=float(np.abs(step.qdot).max()),
        still_joints_moved=still,
    )


# (robot, yaw [deg], translation [m], duration [s], reachable by the rigid pair)
SCENARIOS = [
    ("ik_astro", 30.0, (0.0, 0.15, 0.05), 0.3, True),
    ("ik_astro", -25.0, (0.0, -0.12, 0.08), 0.3, True),
    ("ik_astro", 25.0, (0.12, 0.0, 0.06), 0.5, False),
    ("ik_twin7", 25.0, (0.0, 0.12, 0.06), 0.3, True),
]


@pytest.mark.parametrize(
    ("robot_name", "yaw_deg", "dp_m", "move_s", "reachable"),
    SCENARIOS,
    ids=["astro_left_yaw30", "astro_right_yaw25", "astro_forward_out_of_reach", "twin7_yaw25"],
)
def test_locked_pair_stays_rigid_while_one_arm_lags(
    robot_name: str,
    yaw_deg: float,
    dp_m: tuple[float, float, float],
    move_s: float,
    reachable: bool,
    request: pytest.FixtureRequest,
) -> None:
    robot: RobotModel = request.getfixturevalue(robot_name)
    free = _run_pair(robot, False, yaw_deg, dp_m, move_s)
    locked = _run_pair(robot, True, yaw_deg, dp_m, move_s)
    print(f"\n{robot_name} {yaw_deg} deg {dp_m}: free {free}\n  locked {locked}")
    # The motion does pull independent hand tasks apart (one arm lags or stops)...
    assert free.rel_error_m > 2 * REL_TOL_M
    # ...the relative task keeps the pair rigid...
    assert locked.rel_error_m < REL_TOL_M and locked.rel_error_rad < REL_TOL_RAD
    # ...moving only the arms (its joint set; the hand tasks too)...
    assert locked.still_joints_moved == 0.0
    # ...and the absolute hand tasks still track as far as the rigid pair can go: to the
    # target when it is reachable, else the pair settles as far along as the arm allows.
    if reachable:
        assert locked.final_hand_error_m < 2e-3
    else:
        assert locked.final_hand_error_m > 0.02, "scenario must exceed the pair's reach"
        assert locked.centre_moved_m > 0.5 * np.linalg.norm(dp_m)
        assert locked.final_qdot < 1e-2, "settled"


def test_relative_task_alone_reaches_an_offset_and_moves_only_the_arms(
    ik_astro: RobotModel,
) -> None:
    """Only the relative task active: it reaches a new offset (3 cm, 10 deg) with both arms;
    torso and neck stay exactly still."""
    robot = ik_astro
    ik = TeleopIk(robot)
    name = robot.config.hand_lock_task
    q = robot.q_neutral.copy()
    rel = ik.relative_poses(q)[name]
    goal = pin.SE3(
        rel.rotation @ pin.exp3(np.array([0.0, 0.0, np.radians(10.0)])),
        rel.translation + np.array([0.03, 0.01, -0.02]),
    )
    arms = robot.joint_set_dofs("arms")
    others = np.setdiff1d(np.arange(robot.nv), arms)
    for _ in range(400):
        s = ik.step(q, {name: goal})
        assert s.ok and not s.active_pairs
        assert np.all(s.qdot[others] == 0.0)
        q = s.q_next
    d = goal.actInv(ik.relative_poses(q)[name])
    assert np.linalg.norm(d.translation) < 1e-3
    assert np.linalg.norm(pin.log3(d.rotation)) < np.radians(0.5)
    assert s.task_errors[name] < 1e-3
    # Both arms took part (neither hand held still while the other did all the work).
    moved = np.abs(q - robot.q_neutral)
    assert moved[robot.joint_set_dofs("left_arm")].max() > 0.01
    assert moved[robot.joint_set_dofs("right_arm")].max() > 0.01


def test_engaging_and_releasing_the_relative_task_cause_no_jump(ik_astro: RobotModel) -> None:
    """While both hands move, switching the relative task on (target = the current relative
    pose) and off again changes the joint velocity by a small step only."""
    robot = ik_astro
    ik = TeleopIk(robot)
    lt, rt = _hands(robot)
    name = robot.config.hand_lock_task
    q = robot.q_neutral.copy()
    start = ik.task_poses(q)
    qdots = []
    rel = None
    for k in range(300):
        targets = {
            h: pin.SE3(start[h].rotation, start[h].translation + np.array([0.0, 0.0, 2e-4 * k]))
            for h in (lt, rt)
        }
        if k == 100:
            rel = ik.relative_poses(q)[name]
        if 100 <= k < 200:
            targets[name] = rel
        s = ik.step(q, targets)
        assert s.ok
        q = s.q_next
        qdots.append(s.qdot)
    dq = np.abs(np.diff(np.array(qdots), axis=0)).max(axis=1)
    assert dq[95:105].max() < 0.02 and dq[195:205].max() < 0.02  # [rad/s] per 4 ms step
    assert np.abs(qdots[150]).max() > 0.05  # the hands were moving while locked
