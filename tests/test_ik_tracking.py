"""Tracking and selection: tasks reach their targets, move only their own joints, settle."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from astro_teleop.common.robot_model import RobotModel
from astro_teleop.services.ik_server.ik import IkStep, TeleopIk

POS_TOL_M = 1e-3
ROT_TOL_RAD = np.radians(0.5)


def _run(
    ik: TeleopIk, q: np.ndarray, targets: dict[str, pin.SE3], steps: int
) -> tuple[np.ndarray, list[IkStep]]:
    robot = ik.robot
    out = []
    for _ in range(steps):
        s = ik.step(q, targets)
        q = s.q_next
        assert s.ok
        assert np.all(q >= robot.q_lower - 1e-9) and np.all(q <= robot.q_upper + 1e-9)
        assert np.all(np.abs(s.qdot) <= robot.v_max + 1e-9)
        out.append(s)
    return q, out


def _pose_errors(a: pin.SE3, b: pin.SE3) -> tuple[float, float]:
    """Position error [m] and rotation angle [rad] between two poses."""
    return (
        float(np.linalg.norm(a.translation - b.translation)),
        float(np.linalg.norm(pin.log3(a.rotation @ b.rotation.T))),
    )


@pytest.mark.parametrize("hold_others", [False, True])
def test_left_hand_target_moves_only_the_left_arm(ik_astro: RobotModel, hold_others: bool) -> None:
    """With no collision pair active, joints outside the left arm do not move.

    Other tasks either have no target (exactly zero velocity: their joints are not even in the
    QP) or keep their start pose as target (then their error is FK round-off, ~1e-16, and
    their joints move by round-off only).
    """
    ik = TeleopIk(ik_astro)
    q = ik_astro.q_neutral.copy()
    start = ik.task_poses(q)
    targets = dict(start) if hold_others else {}
    left = pin.SE3(start["left_hand"])
    left.translation = left.translation + np.array([0.10, 0.05, 0.12])
    left.rotation = pin.exp3(np.array([0.3, -0.2, 0.4])) @ left.rotation
    targets["left_hand"] = left
    others = np.setdiff1d(np.arange(ik_astro.nv), ik_astro.joint_set_dofs("left_arm"))
    tol = 1e-12 if hold_others else 0.0
    moved = False
    for _ in range(300):
        s = ik.step(q, targets)
        assert not s.active_pairs
        assert np.abs(s.qdot[others]).max() <= tol
        moved |= bool(np.abs(s.qdot).max() > 1e-3)
        q = s.q_next
    assert moved
    assert np.abs(q[others] - ik_astro.q_neutral[others]).max() <= 300 * tol


def test_hand_target_30cm_away_is_reached(ik_astro: RobotModel) -> None:
    ik = TeleopIk(ik_astro)
    q0 = ik_astro.q_neutral.copy()
    goal = ik_astro.q_from_dict(
        {
            "left_shoulder_pitch": -1.1,
            "left_shoulder_roll": 0.5,
            "left_shoulder_yaw": 0.4,
            "left_elbow": 0.9,
            "left_wrist_roll": 0.5,
            "left_wrist_pitch": -0.4,
        }
    )
    target = ik.task_poses(goal)["left_hand"]
    assert _pose_errors(target, ik.task_poses(q0)["left_hand"])[0] >= 0.30
    q, _ = _run(ik, q0, {"left_hand": target}, 500)
    pos, rot = _pose_errors(target, ik.task_poses(q)["left_hand"])
    assert pos < POS_TOL_M and rot < ROT_TOL_RAD


@pytest.mark.parametrize(
    ("task", "joints"),
    [
        ("head", {"neck_yaw": 0.7, "neck_pitch": 0.4, "neck_roll": -0.25}),
        ("torso_yaw", {"torso_yaw": 0.6}),
        ("torso_pitch", {"torso_pitch": 0.35}),
    ],
)
def test_head_and_torso_tasks_reach_their_targets(
    ik_astro: RobotModel, task: str, joints: dict[str, float]
) -> None:
    ik = TeleopIk(ik_astro)
    target = ik.task_poses(ik_astro.q_from_dict(joints))[task]
    q, steps = _run(ik, ik_astro.q_neutral.copy(), {task: target}, 500)
    pose = ik.task_poses(q)[task]
    _pos, rot = _pose_errors(target, pose)
    if task == "head":
        assert rot < ROT_TOL_RAD
    elif task == "torso_yaw":
        yaw = np.arctan2(pose.rotation[1, 0], pose.rotation[0, 0])
        assert abs(yaw - joints["torso_yaw"]) < ROT_TOL_RAD
    else:
        assert abs(pose.translation[0] - target.translation[0]) < POS_TOL_M
    assert steps[-1].task_errors[task] < 1e-4


def test_unreachable_target_settles_without_oscillation(ik_astro: RobotModel) -> None:
    ik = TeleopIk(ik_astro)
    start = ik.task_poses(ik_astro.q_neutral)
    far = pin.SE3(start["left_hand"])
    far.translation = np.array([1.3, 0.3, 0.9])  # ~1 m beyond reach
    q, steps = _run(ik, ik_astro.q_neutral.copy(), {"left_hand": far}, 1000)
    errors = np.array([s.task_errors["left_hand"] for s in steps])
    qdot = np.array([s.qdot for s in steps])
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(qdot))
    assert np.diff(errors[100:]).max() < 1e-8  # monotone: no overshoot, no oscillation
    assert errors[-250] - errors[-1] < 1e-4  # the error has settled (within 0.1 mm)...
    # ...while the arm creeps on slowly along the stretched pose, where the saturated pull
    # still lowers the error by micrometres (with the per-set damping 1/2 E_i, half the
    # former shared E, this creep is ~0.01 rad/s; it was < 1e-3 rad/s).
    assert np.abs(qdot[-250:]).max() < 0.02


def test_stretched_arm_singularity_has_no_jitter(ik_astro: RobotModel) -> None:
    """Target 5 cm beyond the fully stretched arm: the arm straightens smoothly."""
    ik = TeleopIk(ik_astro)
    stretched = ik_astro.q_from_dict({"left_shoulder_pitch": -1.57, "left_elbow": 0.0})
    target = ik.task_poses(stretched)["left_hand"]
    target.translation = target.translation + np.array([0.05, 0.0, 0.0])
    q, steps = _run(ik, ik_astro.q_neutral.copy(), {"left_hand": target}, 750)
    qdot = np.array([s.qdot for s in steps])[-300:]  # after the acceleration-limited approach
    assert np.all(np.isfinite(qdot))
    assert np.abs(np.diff(qdot, axis=0)).max() < 1e-3  # smooth [rad/s per step]
    sign_changes = np.sum(np.diff(np.sign(np.round(qdot, 6)), axis=0) != 0, axis=0)
    assert sign_changes.max() <= 2
    assert q[ik_astro.joint_names.index("left_elbow")] < 0.1  # stretched out


def test_second_robot_tracks_with_an_offset_base_frame(ik_twin7: RobotModel) -> None:
    """The 19-DoF robot (7-DoF arms, offset base) needs only its config; 2 mm with its
    posture task (a weighted posture biases the 7-DoF arm's pose task slightly)."""
    ik = TeleopIk(ik_twin7)
    goal = ik_twin7.q_from_dict(
        {"l_sh_pitch": -1.0, "l_sh_roll": 0.5, "l_elbow": 1.0, "neck_pan": 0.5, "waist_yaw": 0.4}
    )
    targets = {k: v for k, v in ik.task_poses(goal).items() if k in ("lh", "gaze", "turn")}
    q, _ = _run(ik, ik_twin7.q_neutral.copy(), targets, 600)
    now = ik.task_poses(q)
    pos, rot = _pose_errors(targets["lh"], now["lh"])
    assert pos < 2e-3 and rot < np.radians(1.0)
    assert _pose_errors(targets["gaze"], now["gaze"])[1] < ROT_TOL_RAD
    assert _pose_errors(targets["turn"], now["turn"])[1] < ROT_TOL_RAD


def test_hand_errors_do_not_slow_the_head_or_torso(ik_astro: RobotModel) -> None:
    """Per-joint-set damping: the neck and torso velocities for given head and torso errors
    are the same, to 1 %, with or without saturated hand errors (on main the shared damping
    slowed them to 0.46-0.68x)."""
    ik = TeleopIk(ik_astro)
    start = ik.task_poses(ik_astro.q_neutral)
    head = pin.SE3(pin.exp3(np.array([0.0, 0.2, 0.4])) @ start["head"].rotation, np.zeros(3))
    yaw = pin.SE3(pin.exp3(np.array([0.0, 0.0, 0.3])) @ start["torso_yaw"].rotation, np.zeros(3))
    own = {"head": head, "torso_yaw": yaw}
    hands = {
        name: pin.SE3(
            pin.exp3(np.array([1.5, 0.0, 0.0])) @ start[name].rotation,
            start[name].translation + np.array([0.3, 0.6 * side, 0.0]),
        )
        for name, side in (("left_hand", 1.0), ("right_hand", -1.0))
    }
    joints = np.concatenate([ik_astro.joint_set_dofs(s) for s in ("head", "torso_yaw")])
    runs = []
    for targets in (own, {**own, **hands}):
        ik = TeleopIk(ik_astro)
        q = ik_astro.q_neutral.copy()
        qdot = []
        for _ in range(100):
            s = ik.step(q, targets)
            assert not s.active_pairs and s.safety_rows == 0
            qdot.append(s.qdot[joints])
            q = s.q_next
        runs.append(np.array(qdot))
        errors = s.task_errors
    assert errors["left_hand"] > 0.1, "the hand errors must saturate"
    alone, with_hands = runs
    assert np.abs(alone).max() > 0.3, "the head and torso must move"
    assert np.abs(with_hands - alone).max() <= 0.01 * np.abs(alone).max()
