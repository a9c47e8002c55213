"""The robot the preview draws: a Pinocchio model with its visual and collision geometry."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from astro_teleop.common.robot_model import builtin_robot_config, load_robot


@dataclass
class PreviewRobot:
    """What the preview needs of a robot.

    Attributes:
        model: kinematic model (actuated joints only).
        visual_model: geometry drawn for the robot.
        collision_model: geometry the IK server checks for self-collision (its geometry names
            are the names of ``IkPreview.near_pairs``).
        joint_names: actuated joints, in ``q`` order.
        q_neutral: configuration shown before any joint state arrives [rad].
        grasp_types: grasp types the operator may choose.
        base_placement: pose of the robot base frame in Pinocchio's world (``world_T_base``);
            everything drawn is expressed in the base frame.
    """

    model: pin.Model
    visual_model: pin.GeometryModel
    collision_model: pin.GeometryModel
    joint_names: list[str]
    q_neutral: np.ndarray
    grasp_types: list[str] = field(default_factory=lambda: ["power"])
    base_placement: pin.SE3 = field(default_factory=pin.SE3.Identity)


def load_preview_robot(robot_config: str = "") -> PreviewRobot:
    """Load the robot of a robot config TOML (empty: the built-in Astro)."""
    path = Path(robot_config) if robot_config else builtin_robot_config("astro")
    robot = load_robot(path)
    return PreviewRobot(
        model=robot.model,
        visual_model=robot.visual_model,
        collision_model=robot.collision_model,
        joint_names=list(robot.joint_names),
        q_neutral=np.asarray(robot.q_neutral, dtype=float).copy(),
        grasp_types=list(robot.config.grasp_types),
        base_placement=pin.SE3(robot.base_placement),
    )
