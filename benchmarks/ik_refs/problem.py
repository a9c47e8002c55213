"""The benchmark's problem, built from the project's loaded robot (benchmark side).

One :class:`~ik_refs.protocol.Problem` for every solver: the robot's URDF and active joints,
its limits, the tracker tasks that ``scripted_targets`` drives (frames, weights, gains from
the robot config), the collision geometry as the project's loader reads it (URDF cylinders as
capsules) and the checked pairs by geometry name.
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin

from astro_teleop.common.robot_model import RobotModel
from ik_refs.protocol import GeometrySpec, Problem, TaskSpec

POSTURE_COST = 1e-3
"""Posture regularisation in pink's and mink's convention [cost/rad] (as the pink run
of ``bench_ik_vs_pink.py``)."""
COLLISION_MARGIN_M = 0.02
"""Clearance the references keep [m]: placo's ``self_collisions_margin``, mink's
``minimum_distance_from_collisions``."""


def geometry_specs(robot: RobotModel) -> list[GeometrySpec]:
    """Every collision geometry of ``robot`` (capsule, sphere or box), in its link's frame.

    Raises:
        ValueError: a geometry of another shape (meshes, hulls), which the references would
            not see as the scorer does.
    """
    specs = []
    for obj in robot.collision_model.geometryObjects:
        frame = robot.model.frames[obj.parentFrame]
        geom = obj.geometry
        if isinstance(geom, coal.Capsule):
            shape, size = "capsule", [float(geom.radius), 2.0 * float(geom.halfLength)]
        elif isinstance(geom, coal.Sphere):
            shape, size = "sphere", [float(geom.radius)]
        elif isinstance(geom, coal.Box):
            shape, size = "box", [float(v) for v in 2.0 * np.asarray(geom.halfSide)]
        else:
            raise ValueError(
                f"geometry {obj.name!r} is a {type(geom).__name__}; the references take "
                "capsules, spheres and boxes"
            )
        in_link = frame.placement.inverse() * obj.placement
        specs.append(
            GeometrySpec(
                name=obj.name,
                link=frame.name,
                shape=shape,
                size=size,
                placement=[float(v) for v in in_link.homogeneous.reshape(-1)],
            )
        )
    return specs


def build_problem(
    robot: RobotModel, task_names: list[str], dt_s: float, options: dict[str, float] | None = None
) -> Problem:
    """The problem of ``robot`` with the tracker tasks ``task_names`` (their targets' order)."""
    cfg = robot.config
    tasks = []
    for name in task_names:
        task = cfg.tasks[name]
        tasks.append(
            TaskSpec(
                name=name,
                type=task.type,
                frame=task.frame,
                weight=task.weight,
                orientation_weight=task.orientation_weight,
                gain_per_s=task.gain_per_s,
                axis=task.axis,
            )
        )
    col = cfg.collision
    return Problem(
        robot_config=str(robot.config_path),
        urdf_path=str(robot.urdf_path),
        package_dirs=[str(p) for p in robot.package_dirs],
        joint_names=list(robot.joint_names),
        q_lower=robot.q_lower.tolist(),
        q_upper=robot.q_upper.tolist(),
        v_max=robot.v_max.tolist(),
        q0=robot.q_neutral.tolist(),
        dt_s=dt_s,
        tasks=tasks,
        posture_cost=POSTURE_COST,
        geometries=geometry_specs(robot),
        pairs=[(a, b) for a, b in robot.collision_pairs],
        collision_margin_m=COLLISION_MARGIN_M,
        collision_activation_m=col.activation_distance_m,
        options=dict(options or {}),
    )


def world_targets(
    base_placement: pin.SE3, targets: dict[str, pin.SE3], names: list[str]
) -> np.ndarray:
    """``(n_tasks, 4, 4)``: base-frame targets as world-frame matrices, in ``names`` order."""
    return np.stack([(base_placement * targets[n]).homogeneous for n in names])
