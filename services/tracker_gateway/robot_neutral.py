"""The robot's neutral task-frame poses, which the operator's calibration pose maps onto.

For each tracker, the frame of the first robot-config task driven by it (``tasks.<name>.tracker``:
``head`` -> the head frame, ``left`` -> the left hand's frame, ...), placed by forward
kinematics at ``q_neutral`` and expressed in the robot's base frame. A robot config without a
waist task maps the waist tracker to the base frame.

``base_height_m`` (the robot TOML's ``teleop.base_height_m``) is the height of the base frame
above the floor the operator stands on; the head height it gives is what the operator's head
height is scaled to. The workspace boxes are the robot TOML's ``teleop.workspace``.

:func:`robot_neutral_from_model` is the view of a loaded
:class:`~astro_teleop.common.robot_model.RobotModel`; :func:`astro_fallback` the same numbers
for Astro without Pinocchio (a test checks they match).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from astro_teleop.common.config import ConfigError

if TYPE_CHECKING:
    from astro_teleop.common.robot_model import RobotModel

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
        workspace: hand tracker -> (min, max) corners of the box its targets are clamped
            into, base frame [m]; a hand without a box is not clamped.
    """

    robot: str
    positions_m: dict[str, np.ndarray]
    rotations: dict[str, np.ndarray]
    frames: dict[str, str] = field(default_factory=dict)
    base_height_m: float = 0.7
    grasp_types: list[str] = field(default_factory=lambda: ["power", "pinch"])
    workspace: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    @property
    def head_height_m(self) -> float:
        """Head frame height above the floor [m]."""
        return float(self.positions_m["head"][2]) + self.base_height_m


ASTRO_WORKSPACE_M = {
    "left": (np.array([-0.10, -0.25, 0.05]), np.array([0.70, 0.75, 1.30])),
    "right": (np.array([-0.10, -0.75, 0.05]), np.array([0.70, 0.25, 1.30])),
}
"""Astro's ``teleop.workspace`` boxes (``common/robots/astro/astro.toml``) [m]."""


def astro_fallback(base_height_m: float = 0.7) -> RobotNeutral:
    """Astro's neutral poses as measured by FK of ``common/robots/astro`` (no Pinocchio needed),
    with its ``teleop`` numbers (base height 0.70 m, workspace boxes)."""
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
        workspace={k: (lo.copy(), hi.copy()) for k, (lo, hi) in ASTRO_WORKSPACE_M.items()},
    )


def load_robot_neutral(
    robot_config: str | Path | None,
    base_height_m: float | None = None,
    robot_id: str = "astro",
) -> RobotNeutral:
    """Load the robot model (``common/robot_model.py``) and view it: FK at ``q_neutral``.

    Args:
        robot_config: robot TOML path, a built-in robot name, or "" / None (the built-in robot
            named ``robot_id``, else Astro; see ``resolve_robot_config``).
        base_height_m: instead of the robot TOML's ``teleop.base_height_m`` [m] (tests).
        robot_id: the gateway's ``[network] robot_id``.
    """
    from astro_teleop.common.robot_model import load_robot, resolve_robot_config

    view = robot_neutral_from_model(load_robot(resolve_robot_config(robot_config or "", robot_id)))
    if base_height_m is not None:
        view.base_height_m = base_height_m
    return view


def robot_neutral_from_model(robot: RobotModel) -> RobotNeutral:
    """The gateway's view of a loaded robot model: each tracker's frame
    (``RobotModel.tracker_frames``) placed by FK at ``q_neutral`` in the base frame, and the
    robot TOML's grasp types and ``teleop`` base height and workspace boxes.

    Raises:
        ConfigError: the head, left or right tracker drives no task of the robot.
    """
    import pinocchio as pin

    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.q_neutral)
    base_inv = robot.base_placement.inverse()
    driven = {task.tracker for task in robot.config.tasks.values() if task.frame}
    for tracker in ("head", "left", "right"):
        if tracker not in driven:
            raise ConfigError(
                "robot_config",
                f"robot {robot.config.name!r} has no task driven by the {tracker} tracker",
            )
    positions: dict[str, np.ndarray] = {}
    rotations: dict[str, np.ndarray] = {}
    for tracker, frame in robot.tracker_frames.items():
        T = base_inv * data.oMf[robot.frame_id(frame)]
        positions[tracker] = np.array(T.translation)
        rotations[tracker] = np.array(T.rotation)
    teleop = robot.config.teleop
    return RobotNeutral(
        robot=robot.config.name,
        positions_m=positions,
        rotations=rotations,
        frames=dict(robot.tracker_frames),
        base_height_m=teleop.base_height_m,
        grasp_types=list(robot.config.grasp_types),
        workspace={
            side: (np.array(box.min_m, dtype=float), np.array(box.max_m, dtype=float))
            for side, box in teleop.workspace.items()
        },
    )
