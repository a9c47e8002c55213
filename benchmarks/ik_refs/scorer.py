"""One independent checker for every solver's trajectory (benchmark side): pinocchio + coal.

The scorer does not use the IK's own distance code: it runs ``pinocchio.computeDistances``
(coal, signed distances on) over all checked pairs of the project's collision model (URDF
cylinders as capsules) at every configuration of a trajectory, and checks the trajectory
against the robot's limits:

* minimum signed distance over pairs and steps [m] (negative: penetration), the pair and step;
* position-limit excess ``max(q - q_upper, q_lower - q, 0)`` [rad];
* velocity-limit excess ``max(|q_k - q_{k-1}| / dt - v_max, 0)`` [rad/s], the first step from
  ``q0`` included (``v_max``: the URDF's times ``velocity_limit_scale``, what every solver got);
* largest joint acceleration ``|v_k - v_{k-1}| / dt`` [rad/s^2] (from rest);
* mean distance of the palms from their targets [m] (after each step, against that step's
  targets);
* failed solves (the solver's own report).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from astro_teleop.common.robot_model import RobotModel


@dataclass
class Score:
    """The checks of one trajectory (units in the names)."""

    min_distance_m: float
    min_pair: tuple[str, str]
    min_step: int
    """Step after which the minimum distance occurred (-1: at ``q0``)."""
    contact_steps: int
    """Steps that ended with a pair in penetration (signed distance < 0)."""
    max_position_excess_rad: float
    max_velocity_excess_rad_s: float
    max_accel_rad_s2: float
    mean_hand_error_m: float
    failures: int


class Scorer:
    """Checks trajectories of ``robot`` against its pairs and limits."""

    def __init__(self, robot: RobotModel, task_names: list[str], dt_s: float) -> None:
        self.model = robot.model
        self.data = robot.model.createData()
        self.geom_model = robot.collision_model
        self.geom_data = pin.GeometryData(self.geom_model)
        for request in self.geom_data.distanceRequests:
            request.enable_signed_distance = True
        self.pair_names = list(robot.collision_pairs)
        self.q_lower, self.q_upper, self.v_max = robot.q_lower, robot.q_upper, robot.v_max
        self.dt_s = dt_s
        self.base_placement = robot.base_placement
        hand_tasks = {h.task: h.palm_frame for h in robot.config.hands.values() if h.task}
        self.hands = [
            (task_names.index(task), robot.frame_id(frame))
            for task, frame in hand_tasks.items()
            if task in task_names
        ]
        """(index of the hand task in the targets, palm frame id)."""

    def distances(self, q: np.ndarray) -> np.ndarray:
        """Signed distance [m] of every checked pair at ``q``."""
        pin.computeDistances(self.model, self.data, self.geom_model, self.geom_data, q)
        return np.array([r.min_distance for r in self.geom_data.distanceResults])

    def hand_errors(self, q: np.ndarray, targets: np.ndarray) -> list[float]:
        """Distance [m] of each palm from its world-frame target at ``q``."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return [
            float(np.linalg.norm(self.data.oMf[frame].translation - targets[i, :3, 3]))
            for i, frame in self.hands
        ]

    def score(self, q0: np.ndarray, q: np.ndarray, targets: np.ndarray, ok: np.ndarray) -> Score:
        """Check a trajectory: ``q`` ``(n, nv)`` after each step from ``q0``, ``targets``
        ``(n, n_tasks, 4, 4)`` world-frame targets of each step, ``ok`` ``(n,)`` the solver's
        success flags."""
        n = len(q)
        min_d, min_pair, min_step, contact_steps = math.inf, ("", ""), -1, 0
        hand_errors: list[float] = []
        for k in range(-1, n):
            qk = q0 if k < 0 else q[k]
            d = self.distances(qk)
            i = int(np.argmin(d)) if len(d) else -1
            if i >= 0 and d[i] < min_d:
                min_d, min_pair, min_step = float(d[i]), self.pair_names[i], k
            if k >= 0:
                contact_steps += bool(len(d) and d[i] < 0.0)
                hand_errors.extend(self.hand_errors(qk, targets[k]))
        path = np.vstack([q0[None, :], q])
        excess_q = max(float(np.max(path - self.q_upper)), float(np.max(self.q_lower - path)), 0.0)
        v = np.diff(path, axis=0) / self.dt_s
        excess_v = max(float(np.max(np.abs(v) - self.v_max)), 0.0)
        a = np.diff(np.vstack([np.zeros(len(q0)), v]), axis=0) / self.dt_s
        return Score(
            min_distance_m=min_d,
            min_pair=min_pair,
            min_step=min_step,
            contact_steps=contact_steps,
            max_position_excess_rad=excess_q,
            max_velocity_excess_rad_s=excess_v,
            max_accel_rad_s2=float(np.max(np.abs(a))),
            mean_hand_error_m=float(np.mean(hand_errors)) if hand_errors else math.nan,
            failures=int(np.sum(np.asarray(ok) < 0.5)),
        )
