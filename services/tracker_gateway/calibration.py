"""Calibration: the map from the z-up VR world frame to the robot base frame, from one sample.

**Neutral pose** (what the operator does when pressing *calibrate*): stand upright on the
floor, look straight ahead, upper arms hanging, elbows bent so the forearms point forward and
the controllers are held level in front of the belly (the robot's neutral posture,
``[neutral]`` of the robot config: hands in front of the torso), waist tracker on the belt.

From the neutral sample (headset ``p_h0, R_h0``; tracker ``i``: ``p_i0, R_i0``, all in the VR
world frame W, z up, floor at z = 0) and the robot's neutral task-frame poses
(``r_i, Q_i`` in the base frame B, see ``robot_neutral.py``):

* heading ``psi``: yaw of the headset's forward axis (local +x) projected on the floor; if the
  operator looks nearly straight down, the normal to the left-right controller line is used.
  ``R_psi = Rz(psi)``.
* displacements are read in the operator's heading frame: ``d_i = R_psi^T (p_i - p_i0)``.
* height scale ``s_h = robot head height / operator head height`` (robot head height = head
  frame z + ``base_height_m``; operator head height = ``p_h0.z``): scales head and waist
  displacements.
* shoulder-width scale ``s_w = (r_L - r_R).y / (R_psi^T (p_L0 - p_R0)).y`` (hand spacing) scales
  the hands' lateral (y) displacements.
* arm-length scale ``s_a = (|r_L - r_h| + |r_R - r_h|) / (|p_L0 - p_h0| + |p_R0 - p_h0|)``
  (head-to-hand reach) scales the hands' forward (x) and vertical (z) displacements.
  Each scale falls back to ``s_h`` when its denominator is under 10 cm and is clamped to
  ``[0.2, 5]``.
* orientation offset ``O_i = (R_psi^T R_i0)^T Q_i``: the tracker's mounting on the body.
* waist reference yaw: yaw of the waist tracker's local +x at calibration; headset reference
  forward position: ``(R_psi^T p_h0).x`` (leaning forward shows as the head's forward motion
  from it, which drives the torso pitch task).

The mapped pose of tracker ``i`` with per-joint-set motion scale ``k``::

    p_B = r_i + k S_i d_i          S_i = diag(s_a, s_w, s_a) for hands, s_h I otherwise
    R_B = R_psi^T R_i O_i

so the neutral pose maps exactly onto the robot's neutral poses, a world-frame rotation of a
tracker by ``dR`` rotates its robot frame by ``R_psi^T dR R_psi`` in the base frame, and an
operator uniformly ``f`` times the robot's size gets every scale ``1 / f``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from astro_teleop.common.config import ConfigError, from_mapping, to_mapping
from astro_teleop.common.messages import TRACKER_NAMES, Pose, now_ns
from astro_teleop.common.rotations import (
    matrix_to_quat,
    pose_to_rt,
    quat_to_matrix,
    rot_z,
    yaw_of,
)
from astro_teleop.services.tracker_gateway.robot_neutral import RobotNeutral
from astro_teleop.services.tracker_gateway.sources.base import RawTrackerSample

FORMAT = "astro-teleop-calibration"
VERSION = 1
TRACKERS = TRACKER_NAMES
_SCALE_RANGE = (0.2, 5.0)
_MIN_DENOMINATOR_M = 0.10


class CalibrationError(ValueError):
    """The sample cannot be calibrated from (tracker missing, operator lying down, ...)."""


@dataclass
class TrackerMapping:
    """How one tracker maps into the base frame."""

    anchor_world_m: list[float]
    """Tracker position at calibration, VR world frame [m]."""
    robot_position_m: list[float]
    """Robot task-frame neutral position, base frame [m]."""
    robot_orientation_xyzw: list[float]
    """Robot task-frame neutral orientation, base frame."""
    scale_xyz: list[float]
    """Displacement scale along the heading frame's x, y, z [1]."""
    orientation_offset_xyzw: list[float]
    """``O_i`` (see module docstring)."""


@dataclass
class Calibration:
    """A calibration, as stored in ``calibration-<robot>.json``."""

    robot: str
    heading_rad: float
    """Operator heading at calibration, about the VR world z axis [rad]."""
    height_scale: float
    """Robot head height / operator head height [1]."""
    shoulder_width_scale: float
    """Robot hand spacing / operator hand spacing [1]."""
    arm_length_scale: float
    """Robot head-to-hand reach / operator head-to-hand reach [1]."""
    waist_ref_yaw_rad: float
    """Waist tracker yaw at calibration, VR world frame [rad]."""
    head_ref_forward_m: float
    """Headset forward position at calibration, heading frame [m]."""
    operator_head_height_m: float
    """Headset height above the VR floor at calibration [m]."""
    trackers: dict[str, TrackerMapping]
    calibrated: bool = True
    """False for the default mapping used before any calibration."""
    created_ns: int = 0
    format: str = FORMAT
    version: int = VERSION

    def __post_init__(self) -> None:
        self._R_psi = rot_z(self.heading_rad)
        self._cache = {
            name: (
                np.asarray(m.anchor_world_m),
                np.asarray(m.robot_position_m),
                np.asarray(m.scale_xyz),
                quat_to_matrix(m.orientation_offset_xyzw),
            )
            for name, m in self.trackers.items()
        }

    def map(self, name: str, p: np.ndarray, R: np.ndarray, motion_scale: float = 1.0):
        """World pose of tracker ``name`` -> (position [m], rotation) in the base frame."""
        anchor, r, s, offset = self._cache[name]
        d = self._R_psi.T @ (p - anchor)
        return r + motion_scale * s * d, self._R_psi.T @ R @ offset

    def map_pose(self, name: str, pose: Pose, motion_scale: float = 1.0):
        p, R = pose_to_rt(pose)
        return self.map(name, p, R, motion_scale)


def _clamp_scale(value: float) -> float:
    return min(_SCALE_RANGE[1], max(_SCALE_RANGE[0], value))


def _ratio(num: float, den: float, fallback: float) -> float:
    if abs(den) < _MIN_DENOMINATOR_M or num / den <= 0.0:
        return fallback
    return _clamp_scale(num / den)


def heading_from(poses: dict[str, tuple[np.ndarray, np.ndarray]]) -> float:
    """Operator heading [rad]: headset forward on the floor, else normal to the hand line."""
    psi = yaw_of(poses["head"][1], axis=0)
    if psi is not None:
        return psi
    lateral = poses["left"][0] - poses["right"][0]
    if math.hypot(lateral[0], lateral[1]) < 0.1:
        raise CalibrationError("cannot find the operator's heading: look ahead, hands apart")
    return math.atan2(lateral[1], lateral[0]) - math.pi / 2.0


def compute_calibration(
    sample: RawTrackerSample, robot: RobotNeutral, calibrated: bool = True
) -> Calibration:
    """A calibration from one neutral-pose sample (see the module docstring for the math).

    The headset and both controllers are required; without a waist tracker the waist maps as if
    it were at the headset's position (its displacements follow the head's).
    """
    missing = [n for n in ("head", "left", "right") if n not in sample.poses]
    if missing:
        raise CalibrationError(f"cannot calibrate without the {', '.join(missing)} tracker(s)")
    poses = {n: pose_to_rt(p) for n, p in sample.poses.items() if n in TRACKERS}
    p_h0 = poses["head"][0]
    if p_h0[2] < 0.5:
        raise CalibrationError(
            f"headset {p_h0[2]:.2f} m above the floor: stand upright to calibrate"
        )
    if "waist" not in poses:
        poses["waist"] = (p_h0.copy(), poses["head"][1])
    psi = heading_from(poses)
    R_psi = rot_z(psi)
    s_h = _clamp_scale(robot.head_height_m / p_h0[2])
    rp = robot.positions_m
    lat_op = (R_psi.T @ (poses["left"][0] - poses["right"][0]))[1]
    s_w = _ratio(float(rp["left"][1] - rp["right"][1]), float(lat_op), s_h)
    reach_robot = np.linalg.norm(rp["left"] - rp["head"]) + np.linalg.norm(rp["right"] - rp["head"])
    reach_op = np.linalg.norm(poses["left"][0] - p_h0) + np.linalg.norm(poses["right"][0] - p_h0)
    s_a = _ratio(float(reach_robot), float(reach_op), s_h)
    scales = {
        "head": [s_h] * 3,
        "waist": [s_h] * 3,
        "left": [s_a, s_w, s_a],
        "right": [s_a, s_w, s_a],
    }
    trackers = {}
    for name in TRACKERS:
        p0, R0 = poses[name]
        Q = robot.rotations[name]
        trackers[name] = TrackerMapping(
            anchor_world_m=p0.tolist(),
            robot_position_m=np.asarray(rp[name], dtype=float).tolist(),
            robot_orientation_xyzw=matrix_to_quat(Q).tolist(),
            scale_xyz=[float(v) for v in scales[name]],
            orientation_offset_xyzw=matrix_to_quat((R_psi.T @ R0).T @ Q).tolist(),
        )
    waist_yaw = yaw_of(poses["waist"][1], axis=0)
    return Calibration(
        robot=robot.robot,
        heading_rad=float(psi),
        height_scale=float(s_h),
        shoulder_width_scale=float(s_w),
        arm_length_scale=float(s_a),
        waist_ref_yaw_rad=float(psi if waist_yaw is None else waist_yaw),
        head_ref_forward_m=float((R_psi.T @ p_h0)[0]),
        operator_head_height_m=float(p_h0[2]),
        trackers=trackers,
        calibrated=calibrated,
        created_ns=now_ns(),
    )


def default_calibration_path(robot: str) -> Path:
    """``~/.astro-teleop/calibration-<robot>.json``, ``robot`` the robot config's ``name``
    (not ``[network] robot_id``): where the gateway stores its calibration and the recorder
    looks for it (``recorder.record.calibration_file``)."""
    return Path.home() / ".astro-teleop" / f"calibration-{robot}.json"


def save_calibration(cal: Calibration, path: str | Path) -> Path:
    """Write ``cal`` as JSON (atomically: a temporary file renamed over the target)."""
    path = Path(path).expanduser()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(to_mapping(cal), indent=2) + "\n")
    tmp.replace(path)
    return path


def load_calibration(path: str | Path, robot: str | None = None) -> Calibration:
    """Read a calibration file; raises ConfigError (key named) if invalid or for another robot."""
    path = Path(path).expanduser()
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ConfigError("<file>", f"invalid JSON: {exc}", str(path)) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ConfigError("format", f"not an {FORMAT} file", str(path))
    if data.get("version") != VERSION:
        raise ConfigError("version", f"{data.get('version')!r}, expected {VERSION}", str(path))
    cal = from_mapping(Calibration, data)
    if robot is not None and cal.robot != robot:
        raise ConfigError("robot", f"calibration is for {cal.robot!r}, not {robot!r}", str(path))
    missing = [n for n in TRACKERS if n not in cal.trackers]
    if missing:
        raise ConfigError("trackers", f"missing {', '.join(missing)}", str(path))
    return cal
