"""Per-frame mapping: calibration, motion scaling per joint set, workspace clamp of the hands."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from astro_teleop.common.messages import Pose, TrackerPose
from astro_teleop.common.rotations import pose_to_rt, rt_to_pose
from astro_teleop.services.tracker_gateway.calibration import Calibration
from astro_teleop.services.tracker_gateway.config import ScalingConfig, WorkspaceConfig
from astro_teleop.services.tracker_gateway.sources.base import RawTrackerSample

TRACKER_JOINT_SET = {"head": "head", "left": "left_arm", "right": "right_arm", "waist": "torso"}
"""Which operator joint set each tracker commands (its motion scale)."""


class PoseMapper:
    """Raw VR-world tracker poses -> base-frame task-frame targets.

    ``clamped`` counts the hand targets moved into their workspace box, ``invalid`` the
    non-finite poses dropped.

    Args:
        scaling: motion scale per joint set.
        workspace: the gateway's ``[workspace]`` (``enabled``).
        boxes: tracker -> (min, max) corners [m] of its box in the base frame: the robot
            TOML's ``teleop.workspace`` (``RobotNeutral.workspace``).
    """

    def __init__(
        self,
        scaling: ScalingConfig,
        workspace: WorkspaceConfig,
        boxes: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
    ) -> None:
        self.scale = {t: float(getattr(scaling, s)) for t, s in TRACKER_JOINT_SET.items()}
        self.boxes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        if workspace.enabled:
            for side, (lo, hi) in (boxes or {}).items():
                self.boxes[side] = (np.asarray(lo, float), np.asarray(hi, float))
        self.clamped = 0
        self.invalid = 0

    def map_pose(self, cal: Calibration, name: str, pose: Pose) -> Pose:
        p, R = pose_to_rt(pose)
        p_b, R_b = cal.map(name, p, R, self.scale[name])
        box = self.boxes.get(name)
        if box is not None:
            clipped = np.clip(p_b, box[0], box[1])
            if not np.array_equal(clipped, p_b):
                self.clamped += 1
            p_b = clipped
        return rt_to_pose(p_b, R_b)

    def map_sample(self, cal: Calibration, sample: RawTrackerSample) -> list[TrackerPose]:
        """Mapped poses of the trackers present; non-finite or degenerate poses are left out
        (and counted in ``invalid``), as if the tracker were not tracked."""
        out = []
        for name in ("head", "left", "right", "waist"):
            pose = sample.poses.get(name)
            if pose is None:
                continue
            q = pose.orientation_xyzw
            if not all(map(math.isfinite, (*pose.position_m, *q))) or math.hypot(*q) < 1e-6:
                self.invalid += 1
                continue
            out.append(
                TrackerPose(
                    name=name,  # type: ignore[arg-type]
                    pose=self.map_pose(cal, name, pose),
                    valid=True,
                    sensed_ns=sample.sensed_ns,
                )
            )
        return out
