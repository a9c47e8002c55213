"""Builders shared by the gateway tests: controller inputs, samples, scaled operators."""

from __future__ import annotations

import numpy as np

from astro_teleop.common.messages import ControllerInput, Pose
from astro_teleop.common.rotations import rot_z, rt_to_pose
from astro_teleop.services.tracker_gateway.robot_neutral import RobotNeutral, astro_fallback
from astro_teleop.services.tracker_gateway.sources.base import RawTrackerSample

TRACKERS = ("head", "left", "right", "waist")


def pad(side: str, layout: str, buttons: dict | None = None, axes: dict | None = None):
    return ControllerInput(
        side=side, layout=layout, buttons=dict(buttons or {}), axes=dict(axes or {})
    )


def controllers(layout: str, left: dict | None = None, right: dict | None = None) -> dict:
    """``left``/``right``: {"buttons": {...}, "axes": {...}}."""
    left, right = left or {}, right or {}
    return {
        "left": pad("left", layout, left.get("buttons"), left.get("axes")),
        "right": pad("right", layout, right.get("buttons"), right.get("axes")),
    }


def sample(poses: dict[str, Pose], ctrl: dict | None = None, t_s: float = 0.0, seq: int = 0):
    return RawTrackerSample(
        sensed_ns=int(t_s * 1e9), poses=dict(poses), controllers=dict(ctrl or {}), seq=seq
    )


def random_rotation(rng: np.random.Generator, max_angle_rad: float = np.pi) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    a = rng.uniform(-max_angle_rad, max_angle_rad)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


class ScaledOperator:
    """An operator who is the robot scaled by ``factor`` about the floor point under its head,
    standing at ``origin`` in the VR world facing ``heading_rad``, with trackers mounted on the
    body with arbitrary fixed rotations ``M_i`` (the headset only pitched, so it looks ahead).

    ``world(robot_poses)`` gives the world tracker poses of the operator whose body is in the
    robot pose ``robot_poses`` (name -> (p_B, R_B)), scaled.
    """

    def __init__(
        self,
        robot: RobotNeutral,
        factor: float,
        heading_rad: float,
        origin: tuple[float, float],
        seed: int = 0,
    ) -> None:
        rng = np.random.default_rng(seed)
        self.robot = robot
        self.factor = factor
        self.R_psi = rot_z(heading_rad)
        self.origin = np.array([origin[0], origin[1], 0.0])
        self.floor_b = np.array([0.0, 0.0, -robot.base_height_m])
        self.mount = {n: random_rotation(rng) for n in TRACKERS}
        c, s = np.cos(-0.15), np.sin(-0.15)
        self.mount["head"] = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # looks 9 deg down

    def world_rt(self, p_b: np.ndarray, R_b: np.ndarray, name: str):
        p = self.origin + self.R_psi @ (self.factor * (np.asarray(p_b) - self.floor_b))
        return p, self.R_psi @ R_b @ self.mount[name]

    def world(self, robot_poses: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, Pose]:
        return {n: rt_to_pose(*self.world_rt(p, R, n)) for n, (p, R) in robot_poses.items()}

    def neutral(self) -> dict[str, Pose]:
        return self.world(
            {n: (self.robot.positions_m[n], self.robot.rotations[n]) for n in TRACKERS}
        )


def robot() -> RobotNeutral:
    return astro_fallback(0.7)
