"""The robot the preview draws: a Pinocchio model with its visual and collision geometry.

The shared loader ``astro_teleop.common.robot_model.load_robot`` is used when present; until it
lands this module reads the robot config's URDF directly (geometry and neutral pose only, which
is all a viewer needs).
"""

from __future__ import annotations

import importlib
import logging
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

log = logging.getLogger("astro_teleop.preview")

_ROBOTS_DIR = Path(__file__).resolve().parents[2] / "common" / "robots"


@dataclass
class PreviewRobot:
    """What the preview needs of a robot.

    Attributes:
        model: kinematic model (actuated joints only).
        visual_model: geometry drawn for the robot.
        collision_model: geometry the IK server checks for self-collision.
        joint_names: actuated joints, in ``q`` order.
        q_neutral: configuration shown before any joint state arrives [rad].
        grasp_types: grasp types the operator may choose.
    """

    model: pin.Model
    visual_model: pin.GeometryModel
    collision_model: pin.GeometryModel
    joint_names: list[str]
    q_neutral: np.ndarray
    grasp_types: list[str] = field(default_factory=lambda: ["power"])


def _shared_loader() -> object | None:
    try:
        return importlib.import_module("astro_teleop.common.robot_model")
    except ModuleNotFoundError as exc:
        if exc.name != "astro_teleop.common.robot_model":
            raise
        return None


def resolve_robot_config(robot_config: str) -> Path:
    """The robot config path: ``robot_config`` or the built-in Astro config when empty."""
    if robot_config:
        return Path(robot_config)
    shared = _shared_loader()
    if shared is not None:
        return Path(shared.builtin_robot_config("astro"))  # type: ignore[attr-defined]
    return _ROBOTS_DIR / "astro" / "astro.toml"


def load_preview_robot(robot_config: str = "") -> PreviewRobot:
    """Load the robot named by a robot config TOML (empty: the built-in Astro)."""
    path = resolve_robot_config(robot_config)
    shared = _shared_loader()
    if shared is not None:
        robot = shared.load_robot(path)  # type: ignore[attr-defined]
        return PreviewRobot(
            model=robot.model,
            visual_model=robot.visual_model,
            collision_model=robot.collision_model,
            joint_names=list(robot.joint_names),
            q_neutral=np.asarray(robot.q_neutral, dtype=float).copy(),
            grasp_types=list(robot.config.grasp_types),
        )
    log.info("common.robot_model not available: loading %s's URDF directly", path)
    return _load_from_urdf(path)


def _load_from_urdf(config_path: Path) -> PreviewRobot:
    with open(config_path, "rb") as f:
        cfg = tomllib.load(f)
    urdf = str((config_path.parent / cfg["urdf"]).resolve())
    dirs = [str(config_path.parent)]
    model = pin.buildModelFromUrdf(urdf)
    visual = pin.buildGeomFromUrdf(model, urdf, pin.VISUAL, package_dirs=dirs)
    collision = pin.buildGeomFromUrdf(model, urdf, pin.COLLISION, package_dirs=dirs)
    names = [model.names[j] for j in range(1, model.njoints) if model.joints[j].nq == 1]
    q = pin.neutral(model)
    for name, value in cfg.get("neutral", {}).items():
        q[model.joints[model.getJointId(name)].idx_q] = float(value)
    return PreviewRobot(
        model=model,
        visual_model=visual,
        collision_model=collision,
        joint_names=names,
        q_neutral=q,
        grasp_types=list(cfg.get("grasp_types", ["power"])),
    )
