"""``foxglove.FrameTransforms`` of the robot's links, by forward kinematics (Pinocchio).

Every body frame (link) of the recorded robot is written as a transform from the robot's base
frame (``base_frame`` of the robot config, e.g. ``base_link``): the measured robot from each
``joint_state`` (``/foxglove/transforms``), the IK's solution from each ``ik/preview`` as a
ghost (``/foxglove/transforms_ik``, frames ``ik/<link>``), so Foxglove's 3D panel shows both
as frame axes without plugins (with the URDF layer pointed at the attached URDF, the meshes).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from astro_teleop.common.robot_model import RobotModel
from astro_teleop.services.recorder.foxglove import TIME_SCHEMA, Derived, stamp

XYZ = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
FRAME_TRANSFORMS_SCHEMA = {
    "title": "foxglove.FrameTransforms",
    "description": "An array of FrameTransform messages (Foxglove's well-known schema, JSON)",
    "type": "object",
    "properties": {
        "transforms": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "timestamp": TIME_SCHEMA,
                    "parent_frame_id": {"type": "string"},
                    "child_frame_id": {"type": "string"},
                    "translation": XYZ,
                    "rotation": QUAT,
                },
                "required": [
                    "timestamp",
                    "parent_frame_id",
                    "child_frame_id",
                    "translation",
                    "rotation",
                ],
            },
        }
    },
    "required": ["transforms"],
}


class LinkTransforms:
    """Forward kinematics of one robot into FrameTransforms (not thread-safe: one per thread).

    Args:
        robot: the loaded robot.
        rate_hz: each stream (measured, IK) is written at most this often [Hz].
    """

    def __init__(self, robot: RobotModel, rate_hz: float) -> None:
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.base = robot.config.base_frame
        self.base_inv = robot.base_placement.inverse()
        self.bodies = [
            (i, f.name)
            for i, f in enumerate(self.model.frames)
            if f.type == pin.FrameType.BODY and f.name != self.base
        ]
        self.joint_names = list(robot.joint_names)
        self._period_ns = int(1e9 / rate_hz)
        self._next_ns: dict[str, int] = {}

    def _q(self, names: list[str], positions: list[float]) -> np.ndarray | None:
        if names == self.joint_names:
            return np.asarray(positions, dtype=float)
        by_name = dict(zip(names, positions, strict=False))
        if not all(n in by_name for n in self.joint_names):
            return None
        return np.asarray([by_name[n] for n in self.joint_names], dtype=float)

    def derive(self, msg_type: str, body: dict[str, Any], t_ns: int) -> list[Derived]:
        """FrameTransforms of a ``joint_state`` or ``ik_preview`` body (rate-limited)."""
        if msg_type == "joint_state":
            topic, prefix = "/foxglove/transforms", ""
        elif msg_type == "ik_preview":
            topic, prefix = "/foxglove/transforms_ik", "ik/"
        else:
            return []
        if t_ns < self._next_ns.get(topic, 0):
            return []
        q = self._q(body["names"], body["position_rad"])
        if q is None or q.shape[0] != self.model.nq:
            return []
        self._next_ns[topic] = t_ns + self._period_ns
        pin.framesForwardKinematics(self.model, self.data, q)
        ts = stamp(body["header"]["stamp_ns"])
        transforms = []
        for i, name in self.bodies:
            T = self.base_inv * self.data.oMf[i]
            x, y, z, w = pin.Quaternion(T.rotation).coeffs()
            px, py, pz = T.translation
            transforms.append(
                {
                    "timestamp": ts,
                    "parent_frame_id": self.base,
                    "child_frame_id": f"{prefix}{name}",
                    "translation": {"x": float(px), "y": float(py), "z": float(pz)},
                    "rotation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)},
                }
            )
        return [
            (topic, "foxglove.FrameTransforms", FRAME_TRANSFORMS_SCHEMA, {"transforms": transforms})
        ]
