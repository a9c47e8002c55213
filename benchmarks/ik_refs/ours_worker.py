"""Worker: astro-teleop's ``TeleopIk`` (the project's venv), run exactly like the references.

The robot is loaded from ``Problem.robot_config`` with the project's loader, so the IK is the
one the IK server runs (tasks, joint sets, comfort barrier, safety layer, acceleration bounds,
all from the robot TOML). ``Problem.options`` may override ``safety_margin_m`` and
``barrier_weight`` (trade-off studies). World-frame targets are moved into the base frame in
:meth:`OursSolver.prepare`; a step is one ``TeleopIk.step``.

Run by the benchmark as ``python -m ik_refs.ours_worker`` (``benchmarks/`` on the path).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from astro_teleop.common.robot_model import load_robot
from astro_teleop.services.ik_server.ik import TeleopIk
from ik_refs.protocol import Problem
from ik_refs.worker import IkSolver, package_versions, serve


class OursSolver(IkSolver):
    """``TeleopIk`` on the robot config's tasks; a failed QP holds ``q`` (``IkStep.ok``)."""

    name = "ours"

    def __init__(self, problem: Problem) -> None:
        super().__init__(problem)
        self.robot = load_robot(problem.robot_config)
        col = self.robot.config.collision
        if "safety_margin_m" in problem.options:
            col.safety_margin_m = float(problem.options["safety_margin_m"])
        if "barrier_weight" in problem.options:
            col.barrier.weight = float(problem.options["barrier_weight"])
        if list(self.robot.joint_names) != problem.joint_names:
            raise ValueError(
                f"joint order {self.robot.joint_names} differs from the problem's "
                f"{problem.joint_names}"
            )
        self.base_inverse = self.robot.base_placement.inverse()
        self.task_names = [t.name for t in problem.tasks]
        self.ik = TeleopIk(self.robot, dt_s=problem.dt_s)
        self.n_pairs = len(self.ik.pair_names)
        self.notes = [
            f"comfort barrier margin {col.safety_margin_m * 1e3:g} mm (weight "
            f"{col.barrier.weight:g}), hard safety floor {col.safety_floor_m * 1e3:g} mm; "
            f"acceleration {self.ik.a_max.max():g} rad/s^2; tasks on their joint sets"
        ]

    def versions(self) -> dict[str, str]:
        return package_versions(["astro-teleop", "pin", "coal", "piqp", "numba", "numpy"])

    def reset(self, q: np.ndarray) -> None:
        self.ik = TeleopIk(self.robot, dt_s=self.problem.dt_s)

    def prepare(self, targets: np.ndarray) -> dict[str, pin.SE3]:
        return {
            name: self.base_inverse * pin.SE3(t)
            for name, t in zip(self.task_names, targets, strict=True)
        }

    def step(self, q: np.ndarray, targets: object) -> tuple[np.ndarray, bool]:
        out = self.ik.step(q, targets)  # type: ignore[arg-type]
        return out.q_next, bool(out.ok)


if __name__ == "__main__":
    serve(OursSolver)
