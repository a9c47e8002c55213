"""Differential IK for teleoperation: selected task Jacobians, relaxed-barrier self-collision
avoidance, joint limits as bounds, one dense QP per control step (see ``docs/ik.md``).

Modules, one job each:
    * :mod:`.tasks`: task types (pose, orientation, position_axis, yaw, posture,
      relative_pose) + registry.
    * :mod:`.barriers`: relaxed log barrier and the self-collision barrier on signed distances.
    * :mod:`.distances`: signed distances, their gradients and the broad phase.
    * :mod:`.safety`: the hard, braking-aware distance rows beneath the barrier.
    * :mod:`.limits`: joint position, velocity and acceleration limits as velocity bounds.
    * :mod:`.damping`: per-joint-set damping.
    * :mod:`.kernels`: the hot path compiled (numba), each kernel checked against its numpy
      reference.
    * :mod:`.solver`: :class:`TeleopIk`, which assembles the QP, solves it and integrates.
"""

from astro_teleop.services.ik_server.ik.barriers import SelfCollisionBarrier, relaxed_barrier
from astro_teleop.services.ik_server.ik.limits import velocity_bounds
from astro_teleop.services.ik_server.ik.solver import IkStep, TeleopIk, solve_qp
from astro_teleop.services.ik_server.ik.tasks import (
    TASK_TYPES,
    RelativePoseTask,
    Task,
    make_task,
)

__all__ = [
    "TASK_TYPES",
    "IkStep",
    "RelativePoseTask",
    "SelfCollisionBarrier",
    "Task",
    "TeleopIk",
    "make_task",
    "relaxed_barrier",
    "solve_qp",
    "velocity_bounds",
]
