"""The robot the preview draws: a view of a loaded robot model (its Pinocchio model, visual
and collision geometry, and the frames the virtual trackers and first-person camera use)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from astro_teleop.common.robot_model import RobotModel, load_robot, resolve_robot_config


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
        tracker_frames: tracker name -> the robot frame its virtual tracker starts at
            (``RobotModel.tracker_frames``).
        first_person_frame: robot frame the first-person camera rides on (x forward, z up).
    """

    model: pin.Model
    visual_model: pin.GeometryModel
    collision_model: pin.GeometryModel
    joint_names: list[str]
    q_neutral: np.ndarray
    grasp_types: list[str] = field(default_factory=lambda: ["power"])
    base_placement: pin.SE3 = field(default_factory=pin.SE3.Identity)
    tracker_frames: dict[str, str] = field(default_factory=dict)
    first_person_frame: str = ""

    @classmethod
    def from_robot_model(cls, robot: RobotModel) -> PreviewRobot:
        """The preview's view of a loaded robot model."""
        return cls(
            model=robot.model,
            visual_model=robot.visual_model,
            collision_model=robot.collision_model,
            joint_names=list(robot.joint_names),
            q_neutral=np.asarray(robot.q_neutral, dtype=float).copy(),
            grasp_types=list(robot.config.grasp_types),
            base_placement=pin.SE3(robot.base_placement),
            tracker_frames=dict(robot.tracker_frames),
            first_person_frame=robot.first_person_frame,
        )


def load_preview_robot(robot_config: str = "", robot_id: str = "astro") -> PreviewRobot:
    """Load the robot of a robot config (a TOML path, a built-in name, or "": the built-in
    robot named ``robot_id``, else Astro)."""
    return PreviewRobot.from_robot_model(load_robot(resolve_robot_config(robot_config, robot_id)))
