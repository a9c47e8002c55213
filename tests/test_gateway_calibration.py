"""Calibration (VR world -> robot base frame), motion scaling and the workspace clamp."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from helpers_gateway import TRACKERS, ScaledOperator, random_rotation, sample

from astro_teleop.common.config import ConfigError, from_mapping
from astro_teleop.common.messages import Pose
from astro_teleop.common.robot_model import TeleopConfig
from astro_teleop.common.rotations import (
    matrix_to_quat,
    pose_to_rt,
    rotation_angle,
)
from astro_teleop.services.tracker_gateway.calibration import (
    CalibrationError,
    compute_calibration,
    load_calibration,
    save_calibration,
)
from astro_teleop.services.tracker_gateway.config import ScalingConfig, WorkspaceConfig
from astro_teleop.services.tracker_gateway.motion import PoseMapper
from astro_teleop.services.tracker_gateway.robot_neutral import astro_fallback, load_robot_neutral
from astro_teleop.services.tracker_gateway.sources.scripted import (
    ScriptedMotion,
    ScriptedSourceConfig,
)


@pytest.fixture(scope="module")
def robot():
    return load_robot_neutral("astro", base_height_m=0.7)


def test_fallback_numbers_match_the_robot_model(robot):
    fb = astro_fallback(0.7)
    assert robot.frames == fb.frames
    for n in TRACKERS:
        assert np.linalg.norm(robot.positions_m[n] - fb.positions_m[n]) < 2e-3, n
        assert rotation_angle(robot.rotations[n].T @ fb.rotations[n]) < 2e-3, n


@pytest.mark.parametrize("heading_deg", [0.0, 37.0, -150.0])
def test_operator_20_percent_taller_maps_neutral_to_robot_neutral(robot, heading_deg):
    op = ScaledOperator(robot, 1.2, math.radians(heading_deg), (2.0, -1.3), seed=4)
    cal = compute_calibration(sample(op.neutral()), robot)
    assert math.degrees(cal.heading_rad) == pytest.approx(heading_deg, abs=1e-6)
    assert cal.height_scale == pytest.approx(1 / 1.2, rel=1e-9)
    assert cal.shoulder_width_scale == pytest.approx(1 / 1.2, rel=1e-9)
    assert cal.arm_length_scale == pytest.approx(1 / 1.2, rel=1e-9)
    for n, pose in op.neutral().items():
        p, R = cal.map_pose(n, pose)
        assert np.linalg.norm(p - robot.positions_m[n]) < 0.01, n
        assert rotation_angle(R.T @ robot.rotations[n]) < math.radians(1.0), n


def test_scaled_operator_motion_maps_to_the_same_robot_motion(robot):
    """Not only the neutral: any pose of a uniformly 1.2x operator maps onto the robot's."""
    op = ScaledOperator(robot, 1.2, math.radians(63.0), (-0.5, 0.8), seed=1)
    cal = compute_calibration(sample(op.neutral()), robot)
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(50):
        target = {
            n: (
                robot.positions_m[n] + rng.uniform(-0.25, 0.25, 3),
                random_rotation(rng, 0.8) @ robot.rotations[n],
            )
            for n in TRACKERS
        }
        for n, pose in op.world(target).items():
            p, R = cal.map_pose(n, pose)
            worst = max(worst, float(np.linalg.norm(p - target[n][0])))
            assert rotation_angle(R.T @ target[n][1]) < math.radians(1.0)
    assert worst < 0.01


def test_scripted_operator_calibrates_at_any_height_and_place(robot):
    cfg = ScriptedSourceConfig(
        motion=False, operator_height_m=1.94, heading_deg=-70, origin_m=[3, 1]
    )
    neutral = ScriptedMotion(cfg).sample_at(0.0)
    cal = compute_calibration(neutral, robot)
    assert math.degrees(cal.heading_rad) == pytest.approx(-70.0, abs=1e-6)
    assert cal.height_scale == pytest.approx(robot.head_height_m / (0.932 * 1.94), rel=1e-9)
    # Crouching by 10 cm moves the robot head down by 10 cm * height scale.
    p, R = pose_to_rt(neutral.poses["head"])
    mapped, _ = cal.map("head", p - np.array([0, 0, 0.10]), R)
    assert mapped[2] == pytest.approx(robot.positions_m["head"][2] - 0.10 * cal.height_scale)
    # Stepping forward (along the operator's heading) moves the robot head forward (+x).
    step = np.array([math.cos(math.radians(-70)), math.sin(math.radians(-70)), 0.0]) * 0.2
    mapped, _ = cal.map("head", p + step, R)
    assert mapped[0] == pytest.approx(robot.positions_m["head"][0] + 0.2 * cal.height_scale)
    assert mapped[1] == pytest.approx(robot.positions_m["head"][1], abs=1e-9)


def test_heading_falls_back_to_the_hands_when_looking_down(robot):
    op = ScaledOperator(robot, 1.0, math.radians(20.0), (0, 0))
    poses = op.neutral()
    p, _ = pose_to_rt(poses["head"])
    c, s = math.cos(math.radians(20)), math.sin(math.radians(20))
    forward, left = np.array([0.0, 0.0, -1.0]), np.array([-s, c, 0.0])  # looking at the floor
    down = np.column_stack([forward, left, np.cross(forward, left)])
    poses["head"] = Pose(list(p), matrix_to_quat(down).tolist())
    cal = compute_calibration(sample(poses), robot)
    assert math.degrees(cal.heading_rad) == pytest.approx(20.0, abs=1e-6)


def test_calibration_refuses_bad_samples(robot):
    op = ScaledOperator(robot, 1.0, 0.0, (0, 0))
    poses = op.neutral()
    del poses["left"]
    with pytest.raises(CalibrationError, match="left"):
        compute_calibration(sample(poses), robot)
    poses = op.neutral()
    p, _ = pose_to_rt(poses["head"])
    poses["head"] = Pose([p[0], p[1], 0.3], list(poses["head"].orientation_xyzw))
    with pytest.raises(CalibrationError, match="upright"):
        compute_calibration(sample(poses), robot)


def test_calibration_is_stored_reloaded_and_repeatable(robot, tmp_path):
    path = tmp_path / "cal" / "calibration-astro.json"
    first = compute_calibration(sample(ScaledOperator(robot, 1.2, 0.3, (1, 1)).neutral()), robot)
    save_calibration(first, path)
    loaded = load_calibration(path, "astro")
    assert loaded == first
    op2 = ScaledOperator(robot, 0.9, -1.0, (0, 2))
    second = compute_calibration(sample(op2.neutral()), robot)
    save_calibration(second, path)
    again = load_calibration(path, "astro")
    assert again.height_scale == pytest.approx(1 / 0.9)
    assert again.heading_rad == pytest.approx(-1.0)
    with pytest.raises(ConfigError, match="not 'other'"):
        load_calibration(path, "other")
    data = json.loads(path.read_text())
    data["heading_radd"] = data.pop("heading_rad")
    path.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match="heading_radd: unknown key"):
        load_calibration(path)


def test_motion_scaling_per_joint_set_scales_displacement(robot):
    op = ScaledOperator(robot, 1.0, 0.0, (0, 0))
    cal = compute_calibration(sample(op.neutral()), robot)
    mapper = PoseMapper(
        ScalingConfig(left_arm=0.5, right_arm=2.0, head=1.0, torso=1.0),
        WorkspaceConfig(enabled=False),
    )
    moved = {
        n: (robot.positions_m[n] + np.array([0.1, 0.05, -0.04]), robot.rotations[n])
        for n in TRACKERS
    }
    world = op.world(moved)
    for name, k in (("left", 0.5), ("right", 2.0), ("head", 1.0)):
        p = np.array(mapper.map_pose(cal, name, world[name]).position_m)
        np.testing.assert_allclose(
            p - robot.positions_m[name], k * np.array([0.1, 0.05, -0.04]), atol=1e-9
        )


def test_workspace_box_clamps_hand_targets(robot):
    op = ScaledOperator(robot, 1.0, 0.0, (0, 0))
    cal = compute_calibration(sample(op.neutral()), robot)
    teleop = from_mapping(
        TeleopConfig,
        {"workspace": {"left": {"min_m": [0.2, 0.0, 0.4], "max_m": [0.5, 0.4, 0.8]}}},
        "teleop",
    )
    box = teleop.workspace["left"]
    mapper = PoseMapper(ScalingConfig(), WorkspaceConfig(), {"left": (box.min_m, box.max_m)})
    far = {
        n: (robot.positions_m[n] + np.array([1.0, -1.0, 2.0]), robot.rotations[n]) for n in TRACKERS
    }
    world = op.world(far)
    left = mapper.map_pose(cal, "left", world["left"])
    np.testing.assert_allclose(left.position_m, [0.5, 0.0, 0.8])
    inside = mapper.map_pose(cal, "left", op.neutral()["left"])
    np.testing.assert_allclose(inside.position_m, robot.positions_m["left"], atol=1e-9)
    head = mapper.map_pose(cal, "head", world["head"])  # heads are not clamped
    np.testing.assert_allclose(head.position_m, far["head"][0], atol=1e-9)
    assert mapper.clamped == 1


def test_workspace_box_rejects_inverted_bounds():
    with pytest.raises(ConfigError, match=r"teleop\.workspace\.right\.max_m\[2\]"):
        from_mapping(
            TeleopConfig,
            {"workspace": {"right": {"min_m": [0, 0, 1.0], "max_m": [1, 1, 0.5]}}},
            "teleop",
        )
