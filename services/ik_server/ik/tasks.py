"""IK tasks: error ``e`` and selected Jacobian ``J S`` of each task type, and the type registry.

Conventions shared by every task:
    * Kinematics is up to date: ``pin.computeJointJacobians(model, data, q)`` was called (it
      also runs forward kinematics); each task updates its own frame placement.
    * Targets arrive in Pinocchio's world frame (the solver maps them from the base frame with
      ``world_T_base``); task *values* are read in the same frame, so ``e = target - value``.
      Relative tasks (``target_in_base = False``) take a frame-free relative pose as is.
    * The returned Jacobian is ``J = -de/dq`` (exact, including the log map), so to first order
      ``e(q + qdot dt) = e(q) - J qdot dt`` and the task asks for ``J qdot = K_p e``.
    * Columns of joints outside the task's joint set are exactly zero (``J S``, ``S`` the
      diagonal 0/1 selection of the joint set), so a task never moves other joints.
    * Rows carry their own weight (``row_weights``) and saturation group: position rows [m]
      are saturated to ``max_position_error_m``, rotation rows [rad] to
      ``max_orientation_error_rad`` (norm of each group), before the gain.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np
import pinocchio as pin

from astro_teleop.common.config import ConfigError
from astro_teleop.common.robot_model import RobotModel, TaskConfig

_AXES = {"x": 0, "y": 1, "z": 2}


class Task(ABC):
    """Base class: a task of dimension ``dim`` restricted to the joints of one joint set.

    Attributes:
        name: task name (key in the robot config's ``tasks``).
        config: the task's config.
        dofs: velocity indices of the joint set.
        selection: ``S`` as a 0/1 vector over all velocities (shape ``(nv,)``).
        row_weights: weight of each error row [cost / (task unit/s)^2], shape ``(dim,)``.
        gain_per_s: ``K_p`` [1/s].
        saturation_groups: ``(rows, max_norm)`` pairs: each group of error rows is scaled down
            to at most ``max_norm`` (task units) before the gain; groups cover all rows in order.
    """

    dim: int
    needs_target: ClassVar[bool] = True
    """False for tasks that are active every step without a target (posture)."""
    target_in_base: ClassVar[bool] = True
    """True if the target is a pose in the base frame (mapped to the world by the solver);
    False for frame-free targets (relative_pose: the pose of one frame in another)."""

    def __init__(self, name: str, config: TaskConfig, robot: RobotModel) -> None:
        self.name = name
        self.config = config
        self.model = robot.model
        self.dofs = robot.joint_set_dofs(config.joint_set)
        self.selection = np.zeros(robot.nv)
        self.selection[self.dofs] = 1.0
        self.gain_per_s = config.gain_per_s
        self.frame_id = robot.frame_id(config.frame, f"tasks.{name}.frame") if config.frame else -1
        self.R_world_base = np.array(robot.base_placement.rotation)
        self.row_weights = np.full(self.dim, config.weight)
        self.saturation_groups: list[tuple[slice, float]] = []

    @abstractmethod
    def evaluate_into(
        self,
        q: np.ndarray,
        data: pin.Data,
        target: np.ndarray | None,
        e: np.ndarray,
        J: np.ndarray,
    ) -> None:
        """Write the error ``target - value`` into ``e`` (shape ``(dim,)``) and ``-de/dq``
        *before* selection into ``J`` (shape ``(dim, nv)``).

        ``target`` is the 4x4 homogeneous world pose of the target (None for posture); callers
        (:meth:`evaluate`, the solver) never pass None to a task that ``needs_target``.
        """

    def evaluate(
        self, q: np.ndarray, data: pin.Data, target: pin.SE3 | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(e, J S)`` for a world-frame ``target`` (convenience for tests, previews)."""
        if self.needs_target and target is None:
            raise ValueError(f"task {self.name!r} ({self.config.type}) needs a target")
        e = np.zeros(self.dim)
        J = np.zeros((self.dim, self.model.nv))
        M = None if target is None else np.array(target.homogeneous)
        self.evaluate_into(q, data, M, e, J)
        return e, J * self.selection

    def saturate(self, e: np.ndarray) -> np.ndarray:
        """Error with each saturation group scaled down to its maximum norm."""
        out = e.copy()
        for rows, limit in self.saturation_groups:
            norm = float(np.linalg.norm(e[rows]))
            if norm > limit:
                out[rows] *= limit / norm
        return out


class PoseTask(Task):
    """6-D pose of a frame. Rows 0-2 position [m], rows 3-5 orientation [rad], world-aligned.

    ``e = [p_t - p, log3(R_t R^T)]`` and, with ``J_v, J_w`` the LOCAL_WORLD_ALIGNED frame
    Jacobian (frame-origin velocity, world angular velocity),
    ``J = [J_v; Jlog3(R_t R^T) J_w] S``: since ``d/dt (R_t R^T) = (R_t R^T) [-w]_x``,
    ``de_rot/dt = -Jlog3(R_t R^T) w``. Orientation rows weigh ``weight * orientation_weight``.
    """

    dim = 6

    def __init__(self, name: str, config: TaskConfig, robot: RobotModel) -> None:
        super().__init__(name, config, robot)
        self.row_weights[3:] *= config.orientation_weight
        self.saturation_groups = [
            (slice(0, 3), config.max_position_error_m),
            (slice(3, 6), config.max_orientation_error_rad),
        ]

    def evaluate_into(
        self,
        q: np.ndarray,
        data: pin.Data,
        target: np.ndarray | None,
        e: np.ndarray,
        J: np.ndarray,
    ) -> None:
        M = pin.updateFramePlacement(self.model, data, self.frame_id).homogeneous
        E = target[:3, :3] @ M[:3, :3].T
        e[:3] = target[:3, 3] - M[:3, 3]
        e[3:] = pin.log3(E)
        J6 = pin.getFrameJacobian(self.model, data, self.frame_id, pin.LOCAL_WORLD_ALIGNED)
        J[:3] = J6[:3]
        np.matmul(pin.Jlog3(E), J6[3:], out=J[3:])


class OrientationTask(Task):
    """3-D orientation of a frame [rad]: ``e = log3(R_t R^T)``, ``J = Jlog3(R_t R^T) J_w S``."""

    dim = 3

    def __init__(self, name: str, config: TaskConfig, robot: RobotModel) -> None:
        super().__init__(name, config, robot)
        self.saturation_groups = [(slice(0, 3), config.max_orientation_error_rad)]

    def evaluate_into(
        self,
        q: np.ndarray,
        data: pin.Data,
        target: np.ndarray | None,
        e: np.ndarray,
        J: np.ndarray,
    ) -> None:
        M = pin.updateFramePlacement(self.model, data, self.frame_id).homogeneous
        E = target[:3, :3] @ M[:3, :3].T
        e[:] = pin.log3(E)
        J6 = pin.getFrameJacobian(self.model, data, self.frame_id, pin.LOCAL_WORLD_ALIGNED)
        np.matmul(pin.Jlog3(E), J6[3:], out=J)


class PositionAxisTask(Task):
    """1-D position of a frame along a base-frame axis ``a`` [m].

    With ``a_w = R_world_base a``: ``e = a_w . (p_t - p)``, ``J = a_w^T J_v S``.
    """

    dim = 1

    def __init__(self, name: str, config: TaskConfig, robot: RobotModel) -> None:
        super().__init__(name, config, robot)
        self.axis_world = self.R_world_base[:, _AXES[config.axis]].copy()
        self.saturation_groups = [(slice(0, 1), config.max_position_error_m)]

    def evaluate_into(
        self,
        q: np.ndarray,
        data: pin.Data,
        target: np.ndarray | None,
        e: np.ndarray,
        J: np.ndarray,
    ) -> None:
        p = pin.updateFramePlacement(self.model, data, self.frame_id).translation
        e[0] = self.axis_world @ (target[:3, 3] - p)
        J6 = pin.getFrameJacobian(self.model, data, self.frame_id, pin.LOCAL_WORLD_ALIGNED)
        np.matmul(self.axis_world, J6[:3], out=J[0])


class YawTask(Task):
    """1-D rotation of a frame about the base z axis [rad].

    The yaw of a rotation ``R`` (in the base frame) is the heading of its x axis
    ``x = R[:, 0]``: ``psi = atan2(x_y, x_x)``. ``e = wrap(psi_t - psi)`` in ``[-pi, pi)``.
    With ``w_b`` the base-frame angular velocity, ``dx/dt = w_b x x`` gives
    ``dpsi/dt = [-x_x x_z, -x_y x_z, x_x^2 + x_y^2] . w_b / (x_x^2 + x_y^2)``, so
    ``J = that row R_base_world J_w S``. Undefined when the frame's x axis is vertical
    (the error and Jacobian are then zero).
    """

    dim = 1

    def __init__(self, name: str, config: TaskConfig, robot: RobotModel) -> None:
        super().__init__(name, config, robot)
        self.R_base_world = self.R_world_base.T.copy()
        self.saturation_groups = [(slice(0, 1), config.max_orientation_error_rad)]

    @staticmethod
    def heading(R_base: np.ndarray) -> float:
        """Yaw [rad] of a base-frame rotation: heading of its x axis about base z."""
        return math.atan2(R_base[1, 0], R_base[0, 0])

    def evaluate_into(
        self,
        q: np.ndarray,
        data: pin.Data,
        target: np.ndarray | None,
        e: np.ndarray,
        J: np.ndarray,
    ) -> None:
        R = pin.updateFramePlacement(self.model, data, self.frame_id).rotation
        x = self.R_base_world @ R[:, 0]
        rho2 = x[0] * x[0] + x[1] * x[1]
        if rho2 < 1e-12:
            e[0] = 0.0
            J[0] = 0.0
            return
        xt = self.R_base_world @ target[:3, 0]
        err = math.atan2(xt[1], xt[0]) - math.atan2(x[1], x[0])
        e[0] = (err + math.pi) % (2.0 * math.pi) - math.pi
        row = np.array([-x[0] * x[2], -x[1] * x[2], rho2]) * (1.0 / rho2)
        J6 = pin.getFrameJacobian(self.model, data, self.frame_id, pin.LOCAL_WORLD_ALIGNED)
        np.matmul(row @ self.R_base_world, J6[3:], out=J[0])


class PostureTask(Task):
    """Joint positions of the joint set towards the neutral posture [rad]; needs no target.

    ``e = S (q_neutral - q)`` (``pin.difference``), ``J = S`` (rows of the identity). Each
    row saturates on its own at ``max_orientation_error_rad``.
    """

    needs_target = False

    def __init__(self, name: str, config: TaskConfig, robot: RobotModel) -> None:
        self.dim = len(robot.joint_set_dofs(config.joint_set))
        super().__init__(name, config, robot)
        self.q_neutral = robot.q_neutral.copy()
        self._J = np.zeros((self.dim, robot.nv))
        self._J[np.arange(self.dim), self.dofs] = 1.0
        limit = config.max_orientation_error_rad
        self.saturation_groups = [(slice(k, k + 1), limit) for k in range(self.dim)]

    def evaluate_into(
        self,
        q: np.ndarray,
        data: pin.Data,
        target: np.ndarray | None,
        e: np.ndarray,
        J: np.ndarray,
    ) -> None:
        e[:] = pin.difference(self.model, q, self.q_neutral)[self.dofs]
        J[:] = self._J


class RelativePoseTask(Task):
    """6-D pose of ``frame_b`` in ``frame``: ``T_rel = T_a^-1 T_b`` (both arms, for the lock).

    ``R_rel = R_a^T R_b``, ``p_rel = R_a^T d`` with ``d = p_b - p_a`` (world). The target
    ``(R_t, p_t)`` is a relative pose too (independent of the base frame), and
    ``e = [p_t - p_rel, log3(R_t R_rel^T)]``: rows 0-2 [m] in frame ``a``'s axes, rows 3-5
    [rad]. With ``J_v, J_w`` the LOCAL_WORLD_ALIGNED Jacobians of each frame,
    ``d/dt R_a^T = -R_a^T [w_a]_x`` gives ``dp_rel/dt = R_a^T (v_b - v_a + [d]_x w_a)`` and
    ``d/dt R_rel = [w_rel]_x R_rel`` with ``w_rel = R_a^T (w_b - w_a)``, so, as for ``pose``::

        J = [R_a^T (J_v,b - J_v,a + [d]_x J_w,a);  Jlog3(R_t R_rel^T) R_a^T (J_w,b - J_w,a)] S

    Joints that move both frames rigidly (a common torso) get zero columns by construction.
    Orientation rows weigh ``weight * orientation_weight``.
    """

    dim = 6
    target_in_base = False

    def __init__(self, name: str, config: TaskConfig, robot: RobotModel) -> None:
        super().__init__(name, config, robot)
        self.frame_b_id = robot.frame_id(config.frame_b, f"tasks.{name}.frame_b")
        self.row_weights[3:] *= config.orientation_weight
        self.saturation_groups = [
            (slice(0, 3), config.max_position_error_m),
            (slice(3, 6), config.max_orientation_error_rad),
        ]

    def relative_pose(self, data: pin.Data) -> pin.SE3:
        """``T_a^-1 T_b`` from the joint placements in ``data`` (updates both frames)."""
        Ma = pin.updateFramePlacement(self.model, data, self.frame_id)
        Mb = pin.updateFramePlacement(self.model, data, self.frame_b_id)
        return Ma.actInv(Mb)

    def evaluate_into(
        self,
        q: np.ndarray,
        data: pin.Data,
        target: np.ndarray | None,
        e: np.ndarray,
        J: np.ndarray,
    ) -> None:
        Ma = pin.updateFramePlacement(self.model, data, self.frame_id).homogeneous
        Mb = pin.updateFramePlacement(self.model, data, self.frame_b_id).homogeneous
        Ra_T = Ma[:3, :3].T
        d = Mb[:3, 3] - Ma[:3, 3]
        R_rel = Ra_T @ Mb[:3, :3]
        E = target[:3, :3] @ R_rel.T
        e[:3] = target[:3, 3] - Ra_T @ d
        e[3:] = pin.log3(E)
        Ja = pin.getFrameJacobian(self.model, data, self.frame_id, pin.LOCAL_WORLD_ALIGNED)
        Jb = pin.getFrameJacobian(self.model, data, self.frame_b_id, pin.LOCAL_WORLD_ALIGNED)
        Jw = Jb[3:] - Ja[3:]
        Jv = Jb[:3] - Ja[:3] + pin.skew(d) @ Ja[3:]
        np.matmul(Ra_T, Jv, out=J[:3])
        np.matmul(pin.Jlog3(E) @ Ra_T, Jw, out=J[3:])


TASK_TYPES: dict[str, type[Task]] = {
    "pose": PoseTask,
    "orientation": OrientationTask,
    "position_axis": PositionAxisTask,
    "yaw": YawTask,
    "posture": PostureTask,
    "relative_pose": RelativePoseTask,
}
"""Registry: config ``type`` -> task class (keys match ``robot_model.TaskType``)."""


def make_task(name: str, config: TaskConfig, robot: RobotModel) -> Task:
    """Build the task of type ``config.type`` from the registry."""
    cls = TASK_TYPES.get(config.type)
    if cls is None:
        valid = ", ".join(sorted(TASK_TYPES))
        raise ConfigError(f"tasks.{name}.type", f"unknown task type; valid choices: {valid}")
    return cls(name, config, robot)
