"""Worker: the floor under any Python step on the required libraries (the project's venv).

Each step is ``TeleopIk.step`` (so the trajectory is ours, step for step), but the time
reported is that of the library calls the step cannot do without, replayed on the same inputs
right after it, with none of the step's own Python around them:

* pinocchio: ``computeJointJacobians``, reading ``data.J`` and, per frame of an active task,
  its joint's placement ``data.oMi[i]`` (a frame's placement and Jacobian, ``log3`` and
  ``Jlog3`` are small enough to compute in a compiled kernel from those, so they are not
  counted);
* coal through pinocchio: ``updateGeometryPlacements``, ``computeDistances`` on the pairs the
  step computed exactly (the mask is set untimed), and reading each one's distance, and for
  the pairs with a gradient its normal and witness point;
* piqp: a ``DenseSolver``'s ``setup`` and ``solve`` of the step's own QP (captured from
  ``solve_qp``), and reading ``x``.

Whatever a Python implementation does between these calls only adds to them. So a floor
above another solver's step time means no Python step over pinocchio, coal and piqp can match
that solver, however its own code is written: only moving the calls themselves into compiled
code can.

Run by the benchmark as ``python -m ik_refs.floor_worker`` (``benchmarks/`` on the path).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pinocchio as pin
import piqp

from astro_teleop.services.ik_server.ik import solver as solver_module
from astro_teleop.services.ik_server.ik.tasks import RelativePoseTask
from ik_refs.ours_worker import OursSolver
from ik_refs.worker import serve


class FloorSolver(OursSolver):
    """``TeleopIk``'s trajectory; its step time is the required library calls only."""

    name = "floor"

    def __init__(self, problem: Any) -> None:
        super().__init__(problem)
        self.notes = [
            "TeleopIk's trajectory; timed: only the pinocchio, coal and piqp calls of each "
            "step, on that step's inputs"
        ]
        self._qp: tuple[Any, ...] | None = None
        self._solve_qp = solver_module.solve_qp

        def capture(*args: Any, **kwargs: Any) -> Any:
            self._qp = args
            return self._solve_qp(*args, **kwargs)

        solver_module.solve_qp = capture  # the step's QP, as TeleopIk hands it to piqp
        self.data = self.robot.model.createData()
        self.geom_data = self.robot.collision_model.createData()
        self._gradient_pairs = np.zeros(0, dtype=int)
        self._instrument()

    def reset(self, q: np.ndarray) -> None:
        super().reset(q)
        self._instrument()

    def _instrument(self) -> None:
        """Note the pairs each step takes a gradient of (barrier and safety rows)."""
        pairs = self.ik.pairs
        gradients = pairs.gradients

        def noted(data: pin.Data, which: np.ndarray) -> np.ndarray:
            self._gradient_pairs = np.asarray(which, dtype=int)
            return gradients(data, which)

        pairs.gradients = noted  # type: ignore[method-assign]

    def step(self, q: np.ndarray, targets: object) -> tuple[np.ndarray, bool]:
        self._qp, self._gradient_pairs = None, np.zeros(0, dtype=int)
        out = self.ik.step(q, targets)  # type: ignore[arg-type]
        self.own_time_s = self._floor(q, list(targets))  # type: ignore[call-overload]
        return out.q_next, bool(out.ok)

    def _floor(self, q: np.ndarray, active: list[str]) -> float:
        ik, model, data = self.ik, self.robot.model, self.data
        joints: list[int] = []
        for name in active:
            task = ik.tasks[name]
            if task.frame_id >= 0:
                joints.append(int(model.frames[task.frame_id].parentJoint))
            if isinstance(task, RelativePoseTask):
                joints.append(int(model.frames[task.frame_b_id].parentJoint))
        pairs = ik.pairs
        exact = np.flatnonzero(pairs.exact)
        exact_list = exact.tolist()
        n_geom = len(self.robot.collision_model.geometryObjects)
        mask = np.zeros((n_geom, n_geom), dtype=bool)
        mask[pairs.first[exact], pairs.second[exact]] = True
        mask[pairs.second[exact], pairs.first[exact]] = True
        gd = self.geom_data
        gd.setActiveCollisionPairs(self.robot.collision_model, mask, True)  # untimed
        results = gd.distanceResults
        needed = self._gradient_pairs.tolist()
        qp = self._qp
        t0 = time.perf_counter()
        pin.computeJointJacobians(model, data, q)
        data.J  # noqa: B018
        placements = data.oMi
        for i in joints:
            placements[i].homogeneous  # noqa: B018
        pin.updateGeometryPlacements(model, data, self.robot.collision_model, gd)
        pin.computeDistances(self.robot.collision_model, gd)
        for k in exact_list:
            results[k].min_distance  # noqa: B018 (the read is the cost)
        for k in needed:
            r = results[k]
            r.normal  # noqa: B018
            r.getNearestPoint1()
        if qp is not None:
            P, c, lb, ub, G, h = (*qp, None, None)[:6]
            s = piqp.DenseSolver()
            s.settings.verbose = False
            s.setup(P, c, None, None, None if G is None else np.asfortranarray(G), None, h, lb, ub)
            s.solve()
            s.result.x  # noqa: B018
        return time.perf_counter() - t0


if __name__ == "__main__":
    serve(FloorSolver)
