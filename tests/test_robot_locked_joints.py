"""Robot TOML as the one description of a robot: locked joints (``joints.locked``, reduced by
``pinocchio.buildReducedModel``), a floating base, extra frames (``frames.<name>``), the
``teleop`` keys, and every service's robot view (bridge, gateway, preview) of one
``RobotModel``."""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from robot_variants import TWIN7_TOML, twin7_variant

from astro_teleop.common.config import ConfigError, from_mapping
from astro_teleop.common.robot_model import (
    RobotModel,
    builtin_robot_config,
    load_robot,
    resolve_robot_config,
)
from astro_teleop.services.mr_preview.robot import PreviewRobot
from astro_teleop.services.robot_bridge.spec import RobotSpec
from astro_teleop.services.tracker_gateway.config import GatewayConfig
from astro_teleop.services.tracker_gateway.robot_neutral import (
    astro_fallback,
    robot_neutral_from_model,
)

ROMEO = Path(__file__).resolve().parent / "robots" / "romeo_upper" / "romeo_upper.toml"
EXTRA_FRAME = """
[frames.l_grip]
parent = "l_palm"
xyz = [0.03, -0.01, -0.08]
rpy = [0.2, -0.1, 0.3]

[frames.l_grip_tip]             # an extra frame on an extra frame
parent = "l_grip"
xyz = [0.0, 0.0, -0.02]
"""


def _has_example_robot_data() -> bool:
    try:
        importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        return False
    return True


@pytest.fixture(scope="module")
def locked(tmp_path_factory: pytest.TempPathFactory) -> RobotModel:
    """twin7 on a floating base, with waist_roll locked at 0.1 rad and two extra frames."""
    folder = tmp_path_factory.mktemp("twin7_locked")
    return load_robot(
        twin7_variant(folder, lock_waist_roll_rad=0.1, floating_base=True, extra_toml=EXTRA_FRAME)
    )


@pytest.mark.skipif(not _has_example_robot_data(), reason="example-robot-data not installed")
def test_romeo_loads_the_installed_urdf_with_legs_and_fingers_locked() -> None:
    robot = load_robot(ROMEO)
    assert "example-robot-data" in str(robot.urdf_path) and robot.urdf_path.name == "romeo.urdf"
    assert robot.nv == len(robot.joint_names) == 19
    assert len(robot.hardware_joint_names) == 55
    assert len(robot.locked_positions) == 36 and set(robot.locked_positions.values()) == {0.0}
    fingers = [j for j in robot.locked_positions if "Finger" in j or "Thumb" in j]
    assert fingers and "LHand" in robot.locked_positions  # zero velocity limits: locked, fine
    assert set(robot.joint_names) | set(robot.locked_positions) == set(robot.hardware_joint_names)
    assert np.all(robot.v_max > 0.0)
    # Pairs are chosen on the reduced model: the SRDF's and the geometry rules give 337.
    assert len(robot.collision_pairs) == 337
    assert len(robot.collision_model.geometryObjects) == 44


@pytest.mark.skipif(not _has_example_robot_data(), reason="example-robot-data not installed")
def test_an_unlocked_zero_velocity_joint_is_refused_and_names_the_lock_key(
    tmp_path: Path,
) -> None:
    text = ROMEO.read_text().replace('"LFinger*", ', "")
    (tmp_path / "romeo.toml").write_text(text)
    with pytest.raises(ConfigError, match=r"LFinger\w+'? has no positive velocity limit.*locked"):
        load_robot(tmp_path / "romeo.toml", choose_pairs=False)


def test_locked_joint_is_gone_from_q_and_held_at_its_neutral(locked: RobotModel) -> None:
    twin7 = load_robot(TWIN7_TOML)
    assert "waist_roll" not in locked.joint_names
    assert locked.joint_names == [j for j in twin7.joint_names if j != "waist_roll"]
    assert locked.hardware_joint_names == twin7.joint_names  # the free-flyer is no hardware joint
    assert locked.locked_positions == {"waist_roll": 0.1}
    assert locked.nv == twin7.nv - 1
    # Same kinematics as twin7 with waist_roll at 0.1, for a random posture of the rest.
    rng = np.random.default_rng(3)
    q = rng.uniform(locked.q_lower, locked.q_upper)
    q_full = twin7.q_from_dict({"waist_roll": 0.1, **dict(zip(locked.joint_names, q, strict=True))})
    d_r, d_f = locked.model.createData(), twin7.model.createData()
    pin.framesForwardKinematics(locked.model, d_r, q)
    pin.framesForwardKinematics(twin7.model, d_f, q_full)
    for frame in ("l_palm", "r_palm", "gaze", "chest"):
        T_r = locked.base_placement.inverse() * d_r.oMf[locked.frame_id(frame)]
        T_f = twin7.base_placement.inverse() * d_f.oMf[twin7.frame_id(frame)]
        np.testing.assert_allclose(T_r.homogeneous, T_f.homogeneous, atol=1e-12)
    # The floating root is locked at the identity: the base frame is fixed to the universe.
    assert locked.model.frames[locked.frame_id("mount")].parentJoint == 0
    # The collision model was reduced with the kinematics; pairs chosen on the reduced model
    # never join two geometries of one rigid body.
    objects = locked.collision_model.geometryObjects
    assert len(objects) == len(twin7.collision_model.geometryObjects)
    for pair in locked.collision_model.collisionPairs:
        assert objects[pair.first].parentJoint != objects[pair.second].parentJoint


def test_extra_frames_are_placed_on_their_parent(locked: RobotModel) -> None:
    data = locked.model.createData()
    pin.framesForwardKinematics(locked.model, data, locked.q_neutral)
    local = pin.SE3(pin.rpy.rpyToMatrix(0.2, -0.1, 0.3), np.array([0.03, -0.01, -0.08]))
    palm = data.oMf[locked.frame_id("l_palm")]
    np.testing.assert_allclose(
        data.oMf[locked.frame_id("l_grip")].homogeneous, (palm * local).homogeneous, atol=1e-12
    )
    tip = palm * local * pin.SE3(np.eye(3), np.array([0.0, 0.0, -0.02]))
    np.testing.assert_allclose(
        data.oMf[locked.frame_id("l_grip_tip")].homogeneous, tip.homogeneous, atol=1e-12
    )
    frame = locked.model.frames[locked.frame_id("l_grip")]
    assert frame.type == pin.OP_FRAME and frame.parentFrame == locked.frame_id("l_palm")


@pytest.mark.parametrize(
    ("kwargs", "extra", "key", "reason"),
    [
        ({}, '[joints]\nlocked = ["wrist*"]\n', "joints.locked[0]", "matches no joint"),
        ({"lock_waist_roll_rad": 0.0}, "[joint_sets.roll]\n0 = 1\n", "joint_sets.roll", ""),
        ({}, '[frames.x]\nparent = "nowhere"\n', "frames.x.parent", "unknown frame"),
        ({}, '[frames.l_palm]\nparent = "chest"\n', "frames.l_palm", "exists already"),
        ({}, '[frames.x]\nparent = "chest"\nxyz = [0, 1]\n', "frames.x.xyz", "3 finite"),
        ({}, '[teleop]\nfirst_person_frame = "eye"\n', "teleop.first_person_frame", "unknown"),
        (
            {},
            "[teleop.workspace.waist]\nmin_m = [0, 0, 0]\nmax_m = [1, 1, 1]\n",
            "teleop.workspace.waist",
            "valid choices: left, right",
        ),
        ({"lock_waist_roll_rad": 2.0}, "", "neutral.waist_roll", "locked joint"),
    ],
)
def test_bad_lock_frame_and_teleop_keys_name_the_key(
    tmp_path: Path, kwargs: dict, extra: str, key: str, reason: str
) -> None:
    if key == "joint_sets.roll":  # a joint set naming a locked joint says it is locked
        path = twin7_variant(tmp_path, **kwargs)
        path.write_text(
            path.read_text().replace("[joint_sets]\n", '[joint_sets]\nroll = ["waist_roll"]\n')
        )
        key, reason = "joint_sets.roll[0]", "(it is locked)"
    else:
        path = twin7_variant(tmp_path, **kwargs, extra_toml=extra)
    with pytest.raises(ConfigError) as exc:
        load_robot(path, choose_pairs=False)
    assert exc.value.key == key, exc.value
    assert reason in exc.value.reason


def test_one_robot_key_resolves_paths_builtin_names_and_robot_id() -> None:
    astro = builtin_robot_config("astro")
    assert resolve_robot_config("", "astro") == astro
    assert resolve_robot_config("", "astro-7") == astro  # no built-in robot of that name
    assert resolve_robot_config("astro", "other") == astro
    assert resolve_robot_config(str(TWIN7_TOML)) == TWIN7_TOML
    with pytest.raises(ConfigError, match="unknown built-in robot 'atlas'"):
        resolve_robot_config("atlas")


@pytest.mark.parametrize(
    ("table", "key", "new"),
    [
        ({"calibration": {"robot_config": "astro"}}, "calibration.robot_config", "top-level"),
        ({"calibration": {"base_height_m": 0.7}}, "calibration.base_height_m", "[teleop]"),
        (
            {"workspace": {"left": {"min_m": [0, 0, 0], "max_m": [1, 1, 1]}}},
            "workspace.left",
            "[teleop.workspace]",
        ),
    ],
)
def test_gateway_keys_that_moved_to_the_robot_toml_name_the_new_key(
    table: dict, key: str, new: str
) -> None:
    with pytest.raises(ConfigError) as exc:
        from_mapping(GatewayConfig, table)
    assert exc.value.key == key
    assert new in exc.value.reason


def _views_match(robot: RobotModel) -> None:
    """Every service's view of ``robot`` says what its TOML says."""
    cfg = robot.config
    spec = RobotSpec.from_robot_model(robot)
    assert list(spec.joint_names) == robot.joint_names
    assert list(spec.hardware_joint_names) == robot.hardware_joint_names
    assert spec.locked_positions == robot.locked_positions
    assert list(spec.grasp_types) == cfg.grasp_types
    preview = PreviewRobot.from_robot_model(robot)
    assert preview.joint_names == robot.joint_names
    assert preview.grasp_types == cfg.grasp_types
    assert preview.first_person_frame == (
        cfg.teleop.first_person_frame or preview.tracker_frames["head"]
    )
    neutral = robot_neutral_from_model(robot)
    assert neutral.frames == preview.tracker_frames == robot.tracker_frames
    for tracker in ("head", "left", "right"):
        first = next(t for t in cfg.tasks.values() if t.tracker == tracker)
        assert robot.tracker_frames[tracker] == first.frame
    assert neutral.base_height_m == cfg.teleop.base_height_m
    assert neutral.grasp_types == cfg.grasp_types
    assert set(neutral.workspace) == set(cfg.teleop.workspace)
    for side, (lo, hi) in neutral.workspace.items():
        assert lo.tolist() == cfg.teleop.workspace[side].min_m
        assert hi.tolist() == cfg.teleop.workspace[side].max_m


def test_service_views_match_the_robot_toml(
    ik_astro: RobotModel, ik_twin7: RobotModel, locked: RobotModel
) -> None:
    for robot in (ik_astro, ik_twin7, locked):
        _views_match(robot)
    # Astro behaves as before: the preview's former defaults, the gateway's former numbers.
    astro = PreviewRobot.from_robot_model(ik_astro)
    assert astro.tracker_frames == {
        "head": "head",
        "left": "left_palm",
        "right": "right_palm",
        "waist": "torso_link",
    }
    assert astro.first_person_frame == "head_camera"
    fallback, view = astro_fallback(), robot_neutral_from_model(ik_astro)
    assert view.base_height_m == fallback.base_height_m == 0.70
    for side in ("left", "right"):
        np.testing.assert_array_equal(view.workspace[side][0], fallback.workspace[side][0])
        np.testing.assert_array_equal(view.workspace[side][1], fallback.workspace[side][1])
    np.testing.assert_array_equal(view.workspace["left"][1], [0.70, 0.75, 1.30])
    # twin7 has no [teleop] table: defaults, no workspace box (not clamped).
    assert robot_neutral_from_model(ik_twin7).workspace == {}
    assert PreviewRobot.from_robot_model(ik_twin7).first_person_frame == "gaze"


def test_bridge_spec_maps_active_joints_onto_the_hardware_vector(locked: RobotModel) -> None:
    spec = RobotSpec.from_robot_model(locked)
    q = np.arange(spec.n, dtype=float)
    hw = spec.to_hardware(q)
    assert hw.shape == (spec.n_hardware,) == (spec.n + 1,)
    assert hw[spec.hardware_joint_names.index("waist_roll")] == 0.1
    assert spec.to_hardware(q, locked_value=0.0)[2] == 0.0
    np.testing.assert_array_equal(spec.from_hardware(hw), q)
    with pytest.raises(ValueError, match="no locked position"):
        RobotSpec(
            joint_names=("a",),
            q_lower=[-1],
            q_upper=[1],
            v_max=[1],
            a_max=[1],
            q_neutral=[0],
            hardware_joint_names=("a", "b"),
        )
