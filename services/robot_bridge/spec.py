"""What the bridge needs to know about the robot: joint names, limits and grasp types.

The bridge does no kinematics, so it keeps only this small, immutable view of a loaded robot
model (:func:`astro_teleop.common.robot_model.load_robot`). Tests may also build one by hand
for a small made-up robot.

Active and hardware joints: ``joint_names`` are the active joints (those of ``joint_state``
and ``joint_command``); ``hardware_joint_names`` are the robot's full joint vector, the active
joints and the locked ones (``joints.locked`` of the robot TOML), which the driver holds at
``locked_positions``. :meth:`RobotSpec.to_hardware` and :meth:`RobotSpec.from_hardware` map
between the two.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class RobotSpec:
    """Joint limits of the actuated joints, in q order, and the robot's grasp types.

    Attributes:
        joint_names: actuated joint names, in the order of every array below.
        q_lower / q_upper: position limits [rad].
        v_max: velocity limits (symmetric) [rad/s].
        a_max: acceleration limits (symmetric) [rad/s^2].
        q_neutral: rest configuration, within limits [rad].
        grasp_types: valid ``GraspIntent.grasp_type`` values; the first is the default.
        hardware_joint_names: the robot's full joint vector (active and locked joints, in the
            robot's order); empty: the active joints alone.
        locked_positions: locked joint -> the position the driver holds it at [rad]; every
            hardware joint that is not active must have one.
    """

    joint_names: tuple[str, ...]
    q_lower: np.ndarray
    q_upper: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray
    q_neutral: np.ndarray
    grasp_types: tuple[str, ...] = ("power",)
    hardware_joint_names: tuple[str, ...] = ()
    locked_positions: Mapping[str, float] = field(default_factory=dict)
    robot_model: Any = field(default=None, repr=False, compare=False)
    index: dict[str, int] = field(init=False, repr=False, compare=False)
    hardware_index: np.ndarray = field(init=False, repr=False, compare=False)
    """Position of each active joint in the hardware vector."""
    hardware_locked: np.ndarray = field(init=False, repr=False, compare=False)
    """The hardware vector with every active joint at 0 and every locked one at its position."""

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        if n == 0:
            raise ValueError("a robot needs at least one actuated joint")
        if len(set(self.joint_names)) != n:
            raise ValueError(f"duplicate joint names in {list(self.joint_names)}")
        for name in ("q_lower", "q_upper", "v_max", "a_max", "q_neutral"):
            arr = np.array(getattr(self, name), dtype=float)
            if arr.shape != (n,):
                raise ValueError(f"{name} has shape {arr.shape}, expected ({n},)")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} must be finite, got {arr.tolist()}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if np.any(self.q_lower > self.q_upper):
            bad = [
                j
                for j, lo, hi in zip(self.joint_names, self.q_lower, self.q_upper, strict=True)
                if lo > hi
            ]
            raise ValueError(f"q_lower > q_upper for joints {bad}")
        if np.any(self.v_max <= 0) or np.any(self.a_max <= 0):
            raise ValueError("v_max and a_max must be > 0 for every joint")
        if not self.grasp_types:
            raise ValueError("a robot needs at least one grasp type")
        object.__setattr__(self, "q_neutral", np.clip(self.q_neutral, self.q_lower, self.q_upper))
        object.__setattr__(self, "index", {j: i for i, j in enumerate(self.joint_names)})
        hardware = tuple(self.hardware_joint_names) or tuple(self.joint_names)
        object.__setattr__(self, "hardware_joint_names", hardware)
        missing = [j for j in self.joint_names if j not in hardware]
        if missing or len(set(hardware)) != len(hardware):
            raise ValueError(
                f"hardware_joint_names {list(hardware)} must hold each active "
                f"joint once (missing: {missing})"
            )
        hw_index = {j: i for i, j in enumerate(hardware)}
        unheld = [j for j in hardware if j not in self.index and j not in self.locked_positions]
        if unheld:
            raise ValueError(f"locked joints {unheld} have no locked position")
        locked = np.array(
            [0.0 if j in self.index else float(self.locked_positions[j]) for j in hardware]
        )
        for name, arr in (
            ("hardware_index", np.array([hw_index[j] for j in self.joint_names], dtype=np.intp)),
            ("hardware_locked", locked),
        ):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(
            self,
            "locked_positions",
            {j: float(self.locked_positions[j]) for j in hardware if j not in self.index},
        )

    @property
    def n(self) -> int:
        """Number of actuated joints."""
        return len(self.joint_names)

    @property
    def n_hardware(self) -> int:
        """Number of joints of the robot's full joint vector (active and locked)."""
        return len(self.hardware_joint_names)

    def to_hardware(self, values: np.ndarray, locked_value: float | None = None) -> np.ndarray:
        """Active-joint ``values`` (``q`` [rad], or velocities, limits...) as the hardware vector:
        each locked joint at its locked position, or at ``locked_value`` when given (0 for a
        velocity)."""
        out = self.hardware_locked.copy()
        if locked_value is not None:
            out[:] = locked_value
        out[self.hardware_index] = values
        return out

    def from_hardware(self, values: np.ndarray) -> np.ndarray:
        """The active joints' entries of a hardware vector (``joint_state`` order)."""
        return np.asarray(values, dtype=float)[self.hardware_index]

    @classmethod
    def from_robot_model(cls, robot: Any, accel_limit_rad_s2: float | None = None) -> RobotSpec:
        """Build from a :class:`~astro_teleop.common.robot_model.RobotModel`.

        Args:
            robot: a loaded robot model (``joint_names``, ``q_lower``, ``q_upper``, ``v_max``,
                ``a_max``, ``q_neutral``, ``hardware_joint_names``, ``locked_positions`` and
                ``config.grasp_types``).
            accel_limit_rad_s2: acceleration limit of every joint instead of the robot
                config's ``acceleration_limit_rad_s2`` [rad/s^2] (tests).
        """
        n = len(robot.joint_names)
        a_max = (
            np.asarray(robot.a_max, dtype=float)
            if accel_limit_rad_s2 is None
            else np.full(n, float(accel_limit_rad_s2))
        )
        grasp_types = tuple(getattr(robot.config, "grasp_types", None) or ("power",))
        return cls(
            joint_names=tuple(robot.joint_names),
            q_lower=np.asarray(robot.q_lower, dtype=float),
            q_upper=np.asarray(robot.q_upper, dtype=float),
            v_max=np.asarray(robot.v_max, dtype=float),
            a_max=a_max,
            q_neutral=np.asarray(robot.q_neutral, dtype=float),
            grasp_types=grasp_types,
            hardware_joint_names=tuple(getattr(robot, "hardware_joint_names", ()) or ()),
            locked_positions=dict(getattr(robot, "locked_positions", {}) or {}),
            robot_model=robot,
        )
