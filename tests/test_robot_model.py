"""Robot model loader: the shipped Astro model, the differently shaped test robot, bad configs."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, get_args

import coal
import numpy as np
import pytest

from astro_teleop.common.config import ConfigError
from astro_teleop.common.robot_model import (
    RobotModel,
    TaskType,
    builtin_robot_config,
    load_robot,
)
from astro_teleop.services.ik_server.ik import TASK_TYPES


def test_astro_has_apptroniks_17_dof_layout(ik_astro: RobotModel) -> None:
    sets = ik_astro.config.joint_sets
    assert ik_astro.nv == 17
    assert len(ik_astro.joint_names) == 17
    assert {k: len(v) for k, v in sets.items()} == {
        "torso_pitch": 1,
        "torso_yaw": 1,
        "head": 3,
        "left_arm": 6,
        "right_arm": 6,
        "arms": 12,
    }
    # The operator sets partition the joints; ``arms`` (the hand-offset lock's relative task)
    # is exactly both arms.
    members = [j for k, v in sets.items() if k != "arms" for j in v]
    assert sorted(members) == sorted(ik_astro.joint_names)
    assert sets["arms"] == sets["left_arm"] + sets["right_arm"]
    for hand in ik_astro.config.hands.values():
        assert ik_astro.model.existFrame(hand.palm_frame)
        assert ik_astro.model.existFrame(hand.tool_frame)


def test_astro_limits_are_human_scale(ik_astro: RobotModel) -> None:
    assert np.all(ik_astro.q_lower < ik_astro.q_upper)
    assert np.all(np.abs(ik_astro.q_lower) < np.pi) and np.all(np.abs(ik_astro.q_upper) < np.pi)
    assert np.all(ik_astro.v_max > 1.0) and np.all(ik_astro.v_max < 5.0)
    assert np.all(ik_astro.q_lower <= ik_astro.q_neutral)
    assert np.all(ik_astro.q_neutral <= ik_astro.q_upper)


def test_collision_geometry_is_convex_primitives(ik_astro: RobotModel) -> None:
    kinds = {type(o.geometry) for o in ik_astro.collision_model.geometryObjects}
    assert kinds <= {coal.Capsule, coal.Sphere, coal.Box}
    assert coal.Capsule in kinds


def test_pairs_skip_same_body_adjacent_and_ignored(ik_astro: RobotModel) -> None:
    gm = ik_astro.collision_model
    objects = gm.geometryObjects
    names = {frozenset(p) for p in ik_astro.collision_pairs}
    for pair in gm.collisionPairs:
        assert objects[pair.first].parentJoint != objects[pair.second].parentJoint
    # In contact at neutral across a joint (shoulder housing, elbow), and the config's ignores.
    assert frozenset(("torso_link_1", "left_upper_arm_0")) not in names
    assert frozenset(("left_upper_arm_0", "left_forearm_0")) not in names
    assert frozenset(("left_forearm_0", "left_hand_0")) not in names
    # Checked: hand vs torso, hand vs head, hand vs other hand, hand vs own upper arm.
    for pair in [
        ("torso_link_1", "left_hand_0"),
        ("left_hand_0", "head_link_0"),
        ("left_hand_0", "right_hand_0"),
        ("left_upper_arm_0", "left_hand_0"),
        ("torso_link_0", "left_upper_arm_0"),
        ("base_link_0", "head_link_0"),
    ]:
        assert frozenset(pair) in names
    assert len(ik_astro.collision_pairs) == len(gm.collisionPairs) == 77


def test_builtin_config_and_unknown_name() -> None:
    assert builtin_robot_config().name == "astro.toml"
    with pytest.raises(ConfigError, match=r"valid choices.*astro"):
        builtin_robot_config("atlas")


def test_task_registry_matches_config_schema() -> None:
    assert set(TASK_TYPES) == set(get_args(TaskType))


def test_both_robots_name_a_relative_hand_lock_task(
    ik_astro: RobotModel, ik_twin7: RobotModel
) -> None:
    for robot in (ik_astro, ik_twin7):
        task = robot.config.tasks[robot.config.hand_lock_task]
        hands = robot.config.hands
        assert task.type == "relative_pose" and not task.tracker
        assert (task.frame, task.frame_b) == (hands["left"].palm_frame, hands["right"].palm_frame)


def test_second_robot_of_another_shape_loads(ik_twin7: RobotModel) -> None:
    assert ik_twin7.nv == 19
    assert [len(ik_twin7.config.joint_sets[s]) for s in ("larm", "rarm", "neck")] == [7, 7, 2]
    assert not np.allclose(ik_twin7.base_placement.homogeneous, np.eye(4))
    assert len(ik_twin7.collision_pairs) > 0


def _write_variant(tmp_path: Path, edit: Any) -> Path:
    """Copy astro.toml with ``edit(data)`` applied (URDF path made absolute)."""
    src = builtin_robot_config("astro")
    with open(src, "rb") as f:
        data = tomllib.load(f)
    data["urdf"] = str((src.parent / data["urdf"]).resolve())
    edit(data)
    path = tmp_path / "variant.toml"
    path.write_text(_to_toml(data))
    return path


def _to_toml(data: dict[str, Any], prefix: str = "") -> str:
    def value(v: Any) -> str:
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\") + '"'
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list | tuple):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines = [f"{k} = {value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    out = "\n".join(lines) + "\n"
    for k, v in data.items():
        if isinstance(v, dict):
            name = f"{prefix}{k}"
            out += f"\n[{name}]\n" + _to_toml(v, name + ".")
    return out


def _set(path: str, val: Any) -> Any:
    def edit(data: dict[str, Any]) -> None:
        *head, last = path.split(".")
        node = data
        for k in head:
            node = node[k]
        node[last] = val

    return edit


@pytest.mark.parametrize(
    ("edit", "key", "reason"),
    [
        (
            _set("urdff", "x.urdf"),
            "urdff",
            "unknown key; valid keys: acceleration_limit_rad_s2, base_frame",
        ),
        (_set("tasks.left_hand.type", "posee"), "tasks.left_hand.type", "valid choices: 'pose'"),
        (_set("tasks.left_hand.frame", "left_plam"), "tasks.left_hand.frame", "left_palm"),
        (_set("tasks.left_hand.joint_set", "arm"), "tasks.left_hand.joint_set", "left_arm"),
        (_set("tasks.left_hand.weigth", 1.0), "tasks.left_hand.weigth", "valid keys"),
        (_set("joint_sets.head", ["neck_yaw", "nek"]), "joint_sets.head[1]", "neck_pitch"),
        (_set("neutral.left_elbow", 3.0), "neutral.left_elbow", "outside the limits"),
        (
            _set("collision.ignore", [["base_link", "torso"]]),
            "collision.ignore[0][1]",
            "torso_link",
        ),
        (
            _set("collision.activation_distance_m", 0.005),
            "collision.activation_distance_m",
            "must exceed",
        ),
        (
            _set("collision.safety_margin_m", -0.01),
            "collision.safety_margin_m",
            "must be >= 0",
        ),
        (
            _set("collision.safety_margin_m", 0.045),
            "collision.activation_distance_m",
            "must exceed safety_margin_m + barrier.relaxation_m",
        ),
        (_set("ik.backend", "osqp"), "ik.backend", "valid choices: 'piqp_dense', 'qpsolvers'"),
        (_set("hands.left.task", "lh"), "hands.left.task", "left_hand"),
        (_set("base_frame", "head"), "base_frame", "fixed to the universe"),
        (
            _set("tasks.hand_pair.frame_b", ""),
            "tasks.hand_pair.frame_b",
            "required for task type 'relative_pose'",
        ),
        (_set("tasks.hand_pair.frame_b", "right_plam"), "tasks.hand_pair.frame_b", "right_palm"),
        (_set("tasks.hand_pair.frame_b", "left_palm"), "tasks.hand_pair.frame_b", "must differ"),
        (_set("tasks.hand_pair.tracker", "left"), "tasks.hand_pair.tracker", "must be empty"),
        (_set("tasks.left_hand.frame_b", "right_palm"), "tasks.left_hand.frame_b", "only for"),
        (_set("hand_lock_task", "left_hand"), "hand_lock_task", "valid choices: hand_pair"),
        (_set("hand_lock_task", "lock"), "hand_lock_task", "not a relative_pose task"),
    ],
)
def test_bad_config_names_key_and_choices(tmp_path: Path, edit: Any, key: str, reason: str) -> None:
    path = _write_variant(tmp_path, edit)
    with pytest.raises(ConfigError) as info:
        load_robot(path)
    assert info.value.key == key
    assert reason in info.value.reason


def test_pair_in_contact_at_neutral_is_rejected(tmp_path: Path) -> None:
    def edit(data: dict[str, Any]) -> None:
        data["neutral"]["left_shoulder_roll"] = -0.3
        data["neutral"]["left_shoulder_yaw"] = -1.5
        data["neutral"]["left_elbow"] = 2.0

    with pytest.raises(ConfigError) as info:
        load_robot(_write_variant(tmp_path, edit))
    assert info.value.key == "collision.ignore"
    assert "in contact at the neutral posture" in info.value.reason
