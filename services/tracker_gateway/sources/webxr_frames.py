"""Frame conversion from the y-up VR runtimes (WebXR, OpenXR) to the z-up VR world frame.

Both WebXR and OpenXR express poses in a right-handed, **y-up** frame: x right, y up, -z
forward (the direction the user faced when the reference space was created). astro-teleop's
sources deliver a right-handed **z-up** frame: x forward, y left, z up. The change of basis is
the proper rotation (det = +1)::

    C = [[ 0,  0, -1],      x_zup = -z_xr
         [-1,  0,  0],      y_zup = -x_xr
         [ 0,  1,  0]]      z_zup =  y_xr

A pose ``T_xr = (R_xr, p_xr)`` of a tracked body (headset, grip space) is re-expressed on
**both sides**, world and body axes alike::

    p_zup = C p_xr,        R_zup = C R_xr C^T

so a controller held level and pointing forward (identity in WebXR: its -z axis points
forward, its y axis up) is the identity in z-up too (its x axis points forward, its z axis up),
and a rotation by angle θ about the WebXR axis ``a`` becomes a rotation by θ about ``C a``.
For unit quaternions ``[x, y, z, w]`` this is exactly::

    q_zup = [-z_xr, -x_xr, y_xr, w_xr]

(the vector part is rotated by C, the scalar part is unchanged). The WebXR ``local-floor``
reference space puts the origin on the floor, so ``z_zup`` is the height above the floor [m].

Thumbstick axes: the WebXR Gamepad reports ``thumbstick_y = -1`` when pushed forward (up), the
OpenXR action ``/input/thumbstick/y`` reports ``+1``; sources deliver OpenXR's convention
(+1 forward), see :func:`webxr_protocol.controller_input_from_gamepad`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from astro_teleop.common.messages import Pose

C_ZUP_FROM_XR: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.0, -1.0),
    (-1.0, 0.0, 0.0),
    (0.0, 1.0, 0.0),
)
"""The change of basis C above: ``v_zup = C v_xr``."""


def position_xr_to_zup(p: Sequence[float]) -> list[float]:
    """``C p``: a y-up position [m] to z-up [m]."""
    x, y, z = p
    return [0.0 - z, 0.0 - x, y]  # 0.0 - v: no negative zeros


def quaternion_xr_to_zup(q: Sequence[float]) -> list[float]:
    """``C R C^T`` as a quaternion ``[x, y, z, w]``; the input is normalised first.

    Raises:
        ValueError: zero or non-finite quaternion.
    """
    x, y, z, w = normalize_quaternion(q)
    return [0.0 - z, 0.0 - x, y, w]


def pose_xr_to_zup(position: Sequence[float], orientation_xyzw: Sequence[float]) -> Pose:
    """A y-up runtime pose to a z-up :class:`Pose` (both frames re-expressed, see module doc)."""
    return Pose(
        position_m=position_xr_to_zup(position),
        orientation_xyzw=quaternion_xr_to_zup(orientation_xyzw),
    )


def normalize_quaternion(q: Sequence[float]) -> list[float]:
    """``q / |q|``; raises ValueError on a zero or non-finite quaternion."""
    n = math.sqrt(sum(c * c for c in q))
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"quaternion {list(q)} has no direction")
    return [c / n for c in q]


def rotate_vector(q: Sequence[float], v: Sequence[float]) -> list[float]:
    """Rotate ``v`` by the unit quaternion ``q = [x, y, z, w]``.

    ``v' = v + 2 u x (u x v + w v)`` with ``u`` the vector part.
    """
    ux, uy, uz, w = q
    vx, vy, vz = v
    tx = uy * vz - uz * vy + w * vx
    ty = uz * vx - ux * vz + w * vy
    tz = ux * vy - uy * vx + w * vz
    return [
        vx + 2.0 * (uy * tz - uz * ty),
        vy + 2.0 * (uz * tx - ux * tz),
        vz + 2.0 * (ux * ty - uy * tx),
    ]


def yaw_of(q_zup: Sequence[float]) -> float | None:
    """Heading [rad] of a z-up orientation: the angle of its forward (x) axis about z.

    None when the forward axis is within ~6 deg of vertical (yaw is undefined there).
    """
    fx, fy, _ = rotate_vector(q_zup, (1.0, 0.0, 0.0))
    if math.hypot(fx, fy) < 0.1:
        return None
    return math.atan2(fy, fx)


def yaw_quaternion(yaw_rad: float) -> list[float]:
    """The rotation by ``yaw_rad`` [rad] about z, ``[x, y, z, w]``."""
    return [0.0, 0.0, math.sin(0.5 * yaw_rad), math.cos(0.5 * yaw_rad)]


def wrap_angle(a_rad: float) -> float:
    """``a`` wrapped to ``[-pi, pi)`` [rad]."""
    return (a_rad + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class HeadYawFilter:
    """Synthesises a waist pose from the headset when there is no waist tracker (WebXR).

    Torso yaw follows the headset's heading through a first-order low-pass filter with time
    constant ``time_constant_s`` [s] (on the wrapped angle, so it turns the short way), so
    glancing sideways barely turns the torso while turning the whole body does. The waist sits
    ``below_head_m`` [m] under the (unfiltered) headset position and is kept upright (yaw only).

    ``update(head_pose, t_s)`` returns the waist pose, or None before the first usable heading.
    """

    time_constant_s: float = 1.0
    below_head_m: float = 0.6
    _yaw_rad: float | None = None
    _t_s: float | None = None

    def reset(self) -> None:
        self._yaw_rad = None
        self._t_s = None

    def update(self, head: Pose, t_s: float) -> Pose | None:
        yaw = yaw_of(head.orientation_xyzw)
        if yaw is not None:
            if self._yaw_rad is None or self._t_s is None:
                self._yaw_rad = yaw
            else:
                dt_s = max(0.0, t_s - self._t_s)
                alpha = (
                    1.0 - math.exp(-dt_s / self.time_constant_s) if self.time_constant_s else 1.0
                )
                self._yaw_rad = wrap_angle(self._yaw_rad + alpha * wrap_angle(yaw - self._yaw_rad))
        self._t_s = t_s
        if self._yaw_rad is None:
            return None
        x, y, z = head.position_m
        return Pose(
            position_m=[x, y, z - self.below_head_m], orientation_xyzw=yaw_quaternion(self._yaw_rad)
        )
