"""TargetShaper: relative targets, deadman, clutch re-anchoring and the hand-offset lock."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from astro_teleop.common.messages import (
    Header,
    OperatorState,
    TrackerFrame,
    TrackerPose,
)
from astro_teleop.common.rotations import pose_to_se3, se3_to_pose
from astro_teleop.services.ik_server.targets import TargetShaper, TaskBinding

BINDINGS = [
    TaskBinding("left_hand", "left", "left_arm"),
    TaskBinding("right_hand", "right", "right_arm"),
    TaskBinding("head", "head", "head"),
]
ALL_SETS = ["left_arm", "right_arm", "head"]


def _frame(poses: dict[str, pin.SE3], engaged=ALL_SETS, enabled=True, lock=False) -> TrackerFrame:
    return TrackerFrame(
        header=Header(),
        trackers=[TrackerPose(name=n, pose=se3_to_pose(T)) for n, T in poses.items()],  # type: ignore[arg-type]
        operator=OperatorState(
            enabled=enabled, engaged_sets=list(engaged), hand_lock=lock, calibrated=True
        ),
    )


def _err(A: pin.SE3, B: pin.SE3) -> tuple[float, float]:
    d = A.inverse() * B
    return float(np.linalg.norm(d.translation)), float(np.linalg.norm(pin.log3(d.rotation)))


def _same(A: pin.SE3, B: pin.SE3, tol_m: float = 1e-12, tol_rad: float = 1e-9) -> bool:
    dist_m, angle_rad = _err(A, B)
    return dist_m < tol_m and angle_rad < tol_rad


@pytest.fixture
def robot_poses() -> dict[str, pin.SE3]:
    return {
        "left_hand": pin.SE3(pin.rpy.rpyToMatrix(0.1, 0.2, 0.3), np.array([0.4, 0.25, 0.9])),
        "right_hand": pin.SE3(pin.rpy.rpyToMatrix(-0.1, 0.2, -0.3), np.array([0.4, -0.25, 0.9])),
        "head": pin.SE3(np.eye(3), np.array([0.0, 0.0, 1.4])),
    }


def test_engaging_anchors_at_the_current_robot_pose_then_follows_relative_motion(
    robot_poses: dict[str, pin.SE3],
) -> None:
    shaper = TargetShaper(BINDINGS, ("left_hand", "right_hand"))
    trackers = {n: pin.SE3.Random() for n in ("left", "right", "head")}
    targets = shaper.update(_frame(trackers), robot_poses, fresh=True)
    for task, T in targets.items():
        assert _same(T, robot_poses[task]), "engaging must not jump"
    # Move the left controller by a translation and a rotation in the base frame.
    dR = pin.rpy.rpyToMatrix(0.0, 0.0, 0.4)
    dp = np.array([0.05, -0.02, 0.1])
    moved = dict(trackers)
    L = trackers["left"]
    moved["left"] = pin.SE3(dR @ L.rotation, L.translation + dp)
    targets = shaper.update(_frame(moved), robot_poses, fresh=True)
    T0 = robot_poses["left_hand"]
    np.testing.assert_allclose(targets["left_hand"].translation, T0.translation + dp, atol=1e-12)
    np.testing.assert_allclose(targets["left_hand"].rotation, dR @ T0.rotation, atol=1e-12)
    assert _err(targets["right_hand"], robot_poses["right_hand"])[0] < 1e-12


def test_deadman_released_or_stale_or_uncalibrated_means_no_target(
    robot_poses: dict[str, pin.SE3],
) -> None:
    shaper = TargetShaper(BINDINGS, None)
    trackers = {n: pin.SE3.Random() for n in ("left", "right", "head")}
    assert shaper.update(_frame(trackers, enabled=False), robot_poses, fresh=True) == {}
    assert shaper.update(_frame(trackers), robot_poses, fresh=False) == {}
    frame = _frame(trackers)
    frame.operator.calibrated = False
    assert shaper.update(frame, robot_poses, fresh=True) == {}
    assert shaper.update(None, robot_poses, fresh=True) == {}


def test_unclutched_set_holds_and_reclutch_reanchors_without_jump(
    robot_poses: dict[str, pin.SE3],
) -> None:
    shaper = TargetShaper(BINDINGS, None)
    trackers = {n: pin.SE3.Random() for n in ("left", "right", "head")}
    shaper.update(_frame(trackers), robot_poses, fresh=True)
    # Unclutch the left arm and move its controller far away: no left target.
    far = dict(trackers)
    far["left"] = pin.SE3(trackers["left"].rotation, trackers["left"].translation + 0.5)
    targets = shaper.update(_frame(far, engaged=["right_arm", "head"]), robot_poses, fresh=True)
    assert "left_hand" not in targets and "right_hand" in targets
    # The robot's left hand is where it was left; re-clutch: target = that pose, no jump.
    moved_robot = dict(robot_poses)
    moved_robot["left_hand"] = pin.SE3(np.eye(3), np.array([0.3, 0.3, 1.0]))
    targets = shaper.update(_frame(far), moved_robot, fresh=True)
    assert _same(targets["left_hand"], moved_robot["left_hand"])


def test_hand_lock_keeps_relative_pose_while_the_pair_moves_and_release_is_smooth(
    robot_poses: dict[str, pin.SE3],
) -> None:
    shaper = TargetShaper(BINDINGS, ("left_hand", "right_hand"))
    rng = np.random.default_rng(4)
    trackers = {n: pin.SE3.Random() for n in ("left", "right", "head")}
    shaper.update(_frame(trackers), robot_poses, fresh=True)
    locked = shaper.update(_frame(trackers, lock=True), robot_poses, fresh=True)
    rel0 = locked["left_hand"].inverse() * locked["right_hand"]
    # The lock holds the relative pose the robot's hands have, which the IK's relative task gets.
    rel_robot = robot_poses["left_hand"].inverse() * robot_poses["right_hand"]
    assert _same(rel0, rel_robot, 1e-9, 1e-9) and _same(shaper.locked_relative, rel_robot)
    last = locked
    for _ in range(50):
        # Controllers move independently (noisy); the pair must stay rigid.
        trackers = {n: T * pin.exp6(rng.normal(0, 0.02, 6)) for n, T in trackers.items()}
        last = shaper.update(_frame(trackers, lock=True), robot_poses, fresh=True)
        rel = last["left_hand"].inverse() * last["right_hand"]
        assert _same(rel, rel0, 1e-9, 1e-9)
    assert shaper.locked
    # Release where the robot's hands are (they may not have reached the locked targets).
    lagging = {k: T * pin.exp6(np.full(6, 0.01)) for k, T in last.items()} | {
        "head": robot_poses["head"]
    }
    released = shaper.update(_frame(trackers), lagging, fresh=True)
    for task in ("left_hand", "right_hand"):
        assert _same(released[task], lagging[task]), "release must not jump"
    assert not shaper.locked and shaper.locked_relative is None


def test_pose_conversion_round_trips_and_normalises() -> None:
    T = pin.SE3.Random()
    back = pose_to_se3(se3_to_pose(T))
    assert _same(T, back)
    p = se3_to_pose(T)
    p.orientation_xyzw = [2 * v for v in p.orientation_xyzw]
    assert _same(T, pose_to_se3(p))
    p.orientation_xyzw = [0.0, 0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="no direction"):
        pose_to_se3(p)
