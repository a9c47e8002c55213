"""Worker: pink (pin-pink, the project's ``bench`` extra) on the project's loaded robot.

Configured as the in-process pink run of ``bench_ik_vs_pink.py`` (:func:`make_pink`):
FrameTasks for the hands, an orientation-only FrameTask for the head, a FrameTask on the head
frame with position cost on its x axis only (lean) and one on the torso with orientation cost
on its z axis only (yaw), PostureTask (cost 1e-3), ConfigurationLimit, VelocityLimit and a
SelfCollisionBarrier over all checked pairs with ``d_min = 0`` (no margin), solver piqp.
A step: ``configuration.update(q)``, the targets, ``solve_ik``, ``pin.integrate``.

Run by the benchmark as ``python -m ik_refs.pink_worker`` (``benchmarks/`` on the path).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from bench_ik_vs_pink import make_pink, pink_step

from astro_teleop.common.robot_model import load_robot
from ik_refs.protocol import Problem
from ik_refs.worker import IkSolver, package_versions, serve


class PinkSolver(IkSolver):
    """pink 4 on the robot config's tracker tasks; ``NoSolutionFound`` holds ``q``."""

    name = "pink"

    def __init__(self, problem: Problem) -> None:
        super().__init__(problem)
        self.robot = load_robot(problem.robot_config)
        if list(self.robot.joint_names) != problem.joint_names:
            raise ValueError(
                f"joint order {self.robot.joint_names} differs from the problem's "
                f"{problem.joint_names}"
            )
        self.task_names = [t.name for t in problem.tasks]
        self.setup = make_pink(self.robot, problem.dt_s)
        self.n_pairs = len(self.robot.collision_model.collisionPairs)
        self.notes = [
            "SelfCollisionBarrier d_min 0 (no margin), CBF gain 1; costs on the frames' own "
            "axes; every task moves every joint; no acceleration limit"
        ]

    def versions(self) -> dict[str, str]:
        return package_versions(["pin-pink", "pin", "coal", "piqp", "qpsolvers", "numpy"])

    def reset(self, q: np.ndarray) -> None:
        self.setup = make_pink(self.robot, self.problem.dt_s)

    def prepare(self, targets: np.ndarray) -> dict[str, pin.SE3]:
        return {name: pin.SE3(t) for name, t in zip(self.task_names, targets, strict=True)}

    def step(self, q: np.ndarray, targets: object) -> tuple[np.ndarray, bool]:
        s = self.setup
        s.configuration.update(q)  # type: ignore[attr-defined]
        velocity = pink_step(
            s.configuration,
            s.tasks,
            s.posture,
            s.limits,
            s.barrier,
            pin.SE3.Identity(),  # the targets are in the world frame already
            targets,
            self.problem.dt_s,
        )
        if velocity is None:
            return np.array(q, dtype=float), False
        return pin.integrate(self.robot.model, q, velocity * self.problem.dt_s), True


if __name__ == "__main__":
    serve(PinkSolver)
