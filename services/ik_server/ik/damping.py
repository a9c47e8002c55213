"""Per-joint-set damping of the IK: each task damps only its own joints.

Sugihara (2011) damps a Levenberg-Marquardt step by ``W_N = E I + W_bar`` with the error
energy ``E = 1/2 e^T W_E e``: large errors take short, well-conditioned steps, and the
damping fades (down to ``w_bar``) as the error converges. With several tasks on disjoint
joint sets one shared ``E`` would couple them: a saturated hand error would also slow the neck
and the torso. The damping is therefore per task, on the task's own joint set ``S_i``::

    W = w_bar I + lambda_e sum_i E_i S_i,      E_i = 1/2 |e_i|^2_(W_i)

``e_i`` is the saturated error of active task ``i`` and ``W_i`` its row weights. Joints of
overlapping sets (the hand-offset lock over both arms) sum their tasks' terms. A joint in no
active task keeps ``w_bar``. The first term keeps every joint strictly convex, and a joint
set's own step is exactly what it would be if the other tasks were absent.
"""

from __future__ import annotations

import numpy as np


def task_energies(
    weighted_sq_error: np.ndarray, task_starts: np.ndarray, n_tasks: int
) -> np.ndarray:
    """``E_i = 1/2 sum_rows w e^2`` of each task [cost/s^2 (task units)], from the per-row
    ``w e^2`` of the stacked tasks and each task's first row."""
    if n_tasks == 0 or weighted_sq_error.size == 0:
        return np.zeros(n_tasks)
    return 0.5 * np.add.reduceat(weighted_sq_error, task_starts)


def joint_set_damping(
    energies: np.ndarray, selections: np.ndarray, w_bar: float, lambda_e: float
) -> np.ndarray:
    """Diagonal of ``W = w_bar I + lambda_e sum_i E_i S_i`` (shape ``(nv,)``) [cost s^2].

    ``selections`` is ``(n_tasks, nv)``, row ``i`` the 0/1 joint set of task ``i``; tasks
    without a target this step have ``E_i = 0``.
    """
    return w_bar + lambda_e * (energies @ selections)
