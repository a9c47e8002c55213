"""The robot's neutral task-frame poses, which the operator's calibration pose maps onto.

For each tracker, the frame of the first robot-config task driven by it (``tasks.<name>.tracker``:
``head`` -> the head frame, ``left`` -> the left hand's frame, ...), placed by forward
kinematics at ``q_neutral`` and expressed in the robot's base frame. A robot config without a
waist task maps the waist tracker to the base frame.

``base_height_m`` (gateway config) is the height of the base frame above the floor the operator
stands on; the head height it gives is what the operator's head height is scaled to.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from astro_teleop.common.config import ConfigError

log = logging.getLogger("astro_teleop.gateway")


@dataclass
class RobotNeutral:
    """Neutral task-frame poses of a robot in its base frame (x forward, y left, z up).

    Attributes:
        robot: robot name.
        positions_m: tracker name -> position [m].
        rotations: tracker name -> rotation matrix (3, 3).
        frames: tracker name -> robot frame name (for logs and reports).
        base_height_m: base frame height above the operator's floor [m].
        grasp_types: the robot's grasp types.
    """

    robot: str
    positions_m: dict[str, np.ndarray]
    rotations: dict[str, np.ndarray]
    frames: dict[str, str] = field(default_factory=dict)
    base_height_m: float = 0.7
    grasp_types: list[str] = field(default_factory=lambda: ["power", "pinch"])

    @property
    def head_height_m(self) -> float:
        """Head frame height above the floor [m]."""
        return float(self.positions_m["head"][2]) + self.base_height_m


def astro_fallback(base_height_m: float = 0.7) -> RobotNeutral:
    """Astro's neutral poses as measured by FK of ``common/robots/astro`` (no Pinocchio needed)."""
    c, s = -0.123, 0.973
    palm_l = np.array([[c, -0.059, -0.991], [-0.196, 0.980, -0.034], [s, 0.190, -0.132]])
    palm_r = np.array([[c, 0.059, -0.991], [0.196, 0.980, 0.034], [s, -0.190, -0.132]])
    u, _, vt = np.linalg.svd(palm_l)
    palm_l = u @ vt
    u, _, vt = np.linalg.svd(palm_r)
    palm_r = u @ vt
    return RobotNeutral(
        robot="astro",
        positions_m={
            "head": np.array([0.0, 0.0, 0.92]),
            "left": np.array([0.398, 0.286, 0.58]),
            "right": np.array([0.398, -0.286, 0.58]),
            "waist": np.array([0.0, 0.0, 0.3]),
        },
        rotations={"head": np.eye(3), "left": palm_l, "right": palm_r, "waist": np.eye(3)},
        frames={"head": "head", "left": "left_palm", "right": "right_palm", "waist": "torso_link"},
        base_height_m=base_height_m,
    )


def load_robot_neutral(robot_config: str | Path | None, base_height_m: float) -> RobotNeutral:
    """Neutral poses from the robot model (``common/robot_model.py``): FK at ``q_neutral``.

    Args:
        robot_config: robot TOML path, or a built-in robot name (``"astro"``), or None (astro).
        base_height_m: base frame height above the floor [m].
    """
    import pinocchio as pin

    from astro_teleop.common.robot_model import builtin_robot_config, load_robot

    path = Path(robot_config) if robot_config else builtin_robot_config("astro")
    if robot_config and not path.suffix:
        path = builtin_robot_config(str(robot_config))
    robot = load_robot(path)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.q_neutral)
    base_inv = robot.base_placement.inverse()
    positions: dict[str, np.ndarray] = {}
    rotations: dict[str, np.ndarray] = {}
    frames: dict[str, str] = {}
    for name, task in robot.config.tasks.items():
        tracker = task.tracker  # a wire tracker name, validated by the robot config
        if not tracker or tracker in frames or not task.frame:
            continue
        T = base_inv * data.oMf[robot.frame_id(task.frame, f"tasks.{name}.frame")]
        positions[tracker] = np.array(T.translation)
        rotations[tracker] = np.array(T.rotation)
        frames[tracker] = task.frame
    for tracker in ("head", "left", "right"):
        if tracker not in frames:
            raise ConfigError(
                "calibration.robot_config",
                f"robot {robot.config.name!r} has no task driven by the {tracker} tracker",
            )
    if "waist" not in frames:
        positions["waist"], rotations["waist"] = np.zeros(3), np.eye(3)
        frames["waist"] = robot.config.base_frame
    return RobotNeutral(
        robot=robot.config.name,
        positions_m=positions,
        rotations=rotations,
        frames=frames,
        base_height_m=base_height_m,
        grasp_types=list(robot.config.grasp_types),
    )
