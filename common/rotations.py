"""Rotations and rigid transforms of wire poses, on Pinocchio: the one such module of every
service.

Quaternions are ``[x, y, z, w]`` (Hamilton, the wire's order); Pinocchio's
``pin.Quaternion(w, x, y, z)`` takes ``w`` first and its ``coeffs()`` are ``[x, y, z, w]``.
Rotation matrices are ``(3, 3)`` numpy arrays, positions ``(3,)`` [m].
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from astro_teleop.common.messages import Pose

MIN_QUATERNION_NORM = 1e-9
"""Below this norm a quaternion has no direction (:func:`quat_to_matrix` refuses it)."""


def quat_to_matrix(q_xyzw: Sequence[float]) -> np.ndarray:
    """Rotation matrix of a quaternion ``[x, y, z, w]``, normalised first.

    Raises:
        ValueError: a zero or non-finite quaternion.
    """
    x, y, z, w = q_xyzw
    quat = pin.Quaternion(float(w), float(x), float(y), float(z))
    norm = quat.norm()
    if not norm >= MIN_QUATERNION_NORM or not math.isfinite(norm):
        raise ValueError(f"quaternion {list(q_xyzw)} has no direction")
    quat.normalize()
    return quat.matrix()


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[x, y, z, w]`` with ``w >= 0`` of a rotation matrix."""
    quat = pin.Quaternion(np.asarray(R, dtype=float))
    quat.normalize()
    q = quat.coeffs()  # a read-only view
    return -q if q[3] < 0.0 else q.copy()


def rot_x(angle_rad: float) -> np.ndarray:
    return pin.utils.rotate("x", float(angle_rad))


def rot_y(angle_rad: float) -> np.ndarray:
    return pin.utils.rotate("y", float(angle_rad))


def rot_z(angle_rad: float) -> np.ndarray:
    return pin.utils.rotate("z", float(angle_rad))


def rpy_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)``."""
    return pin.rpy.rpyToMatrix(float(roll_rad), float(pitch_rad), float(yaw_rad))


def yaw_of(R: np.ndarray, axis: int = 0) -> float | None:
    """Heading [rad] of the local ``axis`` of ``R`` projected on the floor (x-y plane).

    None when that axis is within ~17 degrees of vertical (the projection is too short to trust).
    """
    v = np.asarray(R)[:, axis]
    if math.hypot(v[0], v[1]) < 0.3:
        return None
    return math.atan2(v[1], v[0])


def rotation_angle(R: np.ndarray) -> float:
    """Angle of a rotation matrix [rad], in [0, pi]."""
    return float(np.linalg.norm(pin.log3(np.asarray(R, dtype=float))))


def pose_to_rt(pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """Wire pose -> (position [m] (3,), rotation matrix (3, 3))."""
    return np.asarray(pose.position_m, dtype=float), quat_to_matrix(pose.orientation_xyzw)


def rt_to_pose(p: np.ndarray, R: np.ndarray) -> Pose:
    """(position [m], rotation matrix) -> wire pose."""
    return Pose(position_m=[float(v) for v in p], orientation_xyzw=matrix_to_quat(R).tolist())


def pose_to_se3(pose: Pose) -> pin.SE3:
    """Wire pose -> ``pin.SE3`` (quaternion normalised).

    Raises:
        ValueError: a zero or non-finite quaternion.
    """
    p, R = pose_to_rt(pose)
    return pin.SE3(R, p)


def se3_to_pose(T: pin.SE3) -> Pose:
    """``pin.SE3`` -> wire pose."""
    return rt_to_pose(T.translation, T.rotation)
