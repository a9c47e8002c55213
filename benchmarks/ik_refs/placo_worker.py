"""Worker: placo (Rhoban's C++ whole-body solver), in its own venv (placo pins its own pin).

Set-up from the :class:`~ik_refs.protocol.Problem`:

* ``placo.RobotWrapper(urdf)`` (a floating base, masked: ``solver.mask_fbase(True)``); each
  collision geometry is replaced by the project's shape (the URDF's cylinders become the
  capsules the project reads), its placement checked against the problem's, and the collision
  pairs set to the problem's (by geometry name). Joint and velocity limits are the problem's.
* ``KinematicsSolver``, ``dt`` = the control period, ``enable_joint_limits(True)``,
  ``enable_velocity_limits(True)`` (``|dq| <= v_max dt``).
* Tasks, weights = the robot config's (placo's soft weight multiplies the squared error, like
  ours and like pink's squared cost): ``add_frame_task`` (hands, orientation weight
  ``w * orientation_weight``), ``add_orientation_task`` (head), ``add_position_task`` with the
  mask ``x`` in the world (lean), ``add_orientation_task`` with the mask ``z`` in the world
  (yaw), ``add_joints_task`` towards ``q0`` with weight ``posture_cost ** 2`` (pink's posture
  task), ``add_regularization_task(1e-6)`` (placo's default magnitude).
* ``add_avoid_self_collisions_constraint()``: hard, ``self_collisions_margin`` =
  ``collision_margin_m`` (20 mm), ``self_collisions_trigger`` = ``collision_activation_m``.

placo solves for a position step ``dq`` with the full task errors (no task gain): to give its
tasks the config's gains, each target is first moved from the frame's current pose towards the
tracker target by ``min(1, K_p dt)`` (``placo.interpolate_frames``), inside the timed step.
The collision constraint is the one-step linearisation ``d + n^T (J_b - J_a) dq >= margin``
for every pair closer than the trigger. A step: set ``q``, ``update_kinematics()``, the
targets, ``solve(True)`` (integrates); a ``QPError`` (infeasible) holds ``q``.

Run by the benchmark as ``python -m ik_refs.placo_worker`` (``benchmarks/`` on the path).
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import placo

from ik_refs.protocol import GeometrySpec, Problem
from ik_refs.worker import IkSolver, package_versions, serve

REGULARIZATION = 1e-6
"""``add_regularization_task`` magnitude (placo's default) [cost/rad^2]."""


def _shape(spec: GeometrySpec) -> coal.ShapeBase:
    if spec.shape == "capsule":
        return coal.Capsule(spec.size[0], spec.size[1])
    if spec.shape == "sphere":
        return coal.Sphere(spec.size[0])
    if spec.shape == "box":
        return coal.Box(*spec.size)
    raise ValueError(f"geometry {spec.name!r}: unknown shape {spec.shape!r}")


def set_collision_geometry(robot: placo.RobotWrapper, problem: Problem) -> None:
    """The problem's shapes and pairs on placo's collision model (modified in place).

    Raises:
        ValueError: a geometry or pair name placo's model lacks, or a geometry placed
            differently from the problem's (another URDF).
    """
    cm = robot.collision_model
    index = {obj.name: i for i, obj in enumerate(cm.geometryObjects)}
    for spec in problem.geometries:
        if spec.name not in index:
            raise ValueError(
                f"placo's model has no geometry {spec.name!r}; it has: {', '.join(index)}"
            )
        obj = cm.geometryObjects[index[spec.name]]
        link = robot.model.frames[obj.parentFrame]
        in_link = (link.placement.inverse() * obj.placement).homogeneous
        if link.name != spec.link or not np.allclose(
            in_link, np.reshape(spec.placement, (4, 4)), atol=1e-9
        ):
            raise ValueError(f"geometry {spec.name!r} is placed differently in placo's model")
        obj.geometry = _shape(spec)
    cm.removeAllCollisionPairs()
    for a, b in problem.pairs:
        cm.addCollisionPair(pin.CollisionPair(index[a], index[b]))


class PlacoSolver(IkSolver):
    """placo's ``KinematicsSolver`` on the problem (see the module docstring)."""

    name = "placo"

    def __init__(self, problem: Problem) -> None:
        super().__init__(problem)
        self.robot = robot = placo.RobotWrapper(problem.urdf_path, 0)
        set_collision_geometry(robot, problem)
        self.n_pairs = len(robot.collision_model.collisionPairs)
        for name, lo, hi, v in zip(
            problem.joint_names, problem.q_lower, problem.q_upper, problem.v_max, strict=True
        ):
            robot.set_joint_limits(name, lo, hi)
            robot.set_velocity_limit(name, v)
        self.q_index = np.array([robot.get_joint_offset(n) for n in problem.joint_names])
        self.q_full = np.array(robot.state.q, dtype=float)

        self.solver = solver = placo.KinematicsSolver(robot)
        solver.mask_fbase(True)
        solver.dt = problem.dt_s
        solver.enable_joint_limits(True)
        solver.enable_velocity_limits(True)
        robot.update_kinematics()
        self.tasks: list[tuple[str, object, str, float]] = []
        """(task type, placo task, frame, gain per step) in the order of the targets."""
        for spec in problem.tasks:
            T = robot.get_T_world_frame(spec.frame)
            if spec.type == "pose":
                task = solver.add_frame_task(spec.frame, T)
                task.configure(
                    spec.name, "soft", spec.weight, spec.weight * spec.orientation_weight
                )
            elif spec.type in ("orientation", "yaw"):
                task = solver.add_orientation_task(spec.frame, T[:3, :3])
                if spec.type == "yaw":
                    task.mask.set_axises("z", "task")
                task.configure(spec.name, "soft", spec.weight)
            elif spec.type == "position_axis":
                task = solver.add_position_task(spec.frame, T[:3, 3])
                task.mask.set_axises(spec.axis, "task")
                task.configure(spec.name, "soft", spec.weight)
            else:
                raise ValueError(f"task {spec.name!r}: placo worker has no type {spec.type!r}")
            gain = min(1.0, spec.gain_per_s * problem.dt_s)
            self.tasks.append((spec.type, task, spec.frame, gain))
        posture = solver.add_joints_task()
        for name, value in zip(problem.joint_names, problem.q0, strict=True):
            posture.set_joint(name, value)
        posture.configure("posture", "soft", problem.posture_cost**2)
        solver.add_regularization_task(REGULARIZATION)
        self.collisions = solver.add_avoid_self_collisions_constraint()
        self.collisions.self_collisions_margin = problem.collision_margin_m
        self.collisions.self_collisions_trigger = problem.collision_activation_m
        self.collisions.configure("self_collisions", "hard")
        self.notes = [
            f"position step dq, hard one-step collision inequality d + n^T(J_b - J_a) dq >= "
            f"{problem.collision_margin_m * 1e3:g} mm below "
            f"{problem.collision_activation_m * 1e3:g} mm; no task gains in placo: targets "
            "moved by min(1, K_p dt) from the current pose; yaw and lean masked in the world; "
            "every task moves every joint; no acceleration limit; QP eiquadprog"
        ]

    def versions(self) -> dict[str, str]:
        return package_versions(["placo", "pin", "coal", "numpy"])

    def reset(self, q: np.ndarray) -> None:
        self.robot.state.qd = np.zeros(self.robot.model.nv)

    def prepare(self, targets: np.ndarray) -> list[np.ndarray]:
        return [np.array(t, dtype=float) for t in targets]

    def step(self, q: np.ndarray, targets: object) -> tuple[np.ndarray, bool]:
        robot = self.robot
        self.q_full[self.q_index] = q
        robot.state.q = self.q_full
        robot.update_kinematics()
        for (kind, task, frame, gain), T_target in zip(self.tasks, targets, strict=True):  # type: ignore[call-overload]
            T = placo.interpolate_frames(robot.get_T_world_frame(frame), T_target, gain)
            if kind == "pose":
                task.T_world_frame = T
            elif kind == "position_axis":
                task.target_world = T[:3, 3]
            else:
                task.R_world_frame = T[:3, :3]
        try:
            self.solver.solve(True)
        except RuntimeError:  # placo.QPError: infeasible (hard constraints); hold, counted
            return np.array(q, dtype=float), False
        return np.array(robot.state.q[self.q_index], dtype=float), True


if __name__ == "__main__":
    serve(PlacoSolver)
