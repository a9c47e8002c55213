"""What the preview shows, computed from the latest messages, independent of the renderer.

:class:`SceneBuilder` turns the latest ``JointState`` (the measured robot, drawn solid), the
latest ``IkPreview`` (the IK solution, drawn as a ghost, with its near-contact pairs) and the
latest ``TrackerFrame`` into a :class:`SceneFrame`: world placements of every shape, the
highlighted collision shapes, tracker and target poses, and the first-person eye pose. A viser
page (:mod:`.viser_view`) draws it today; an in-headset preview can draw the same frames.

Frames: everything is in the robot base frame (x forward, y left, z up); quaternions ``wxyz``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from astro_teleop.common.messages import (
    IkPreview,
    JointState,
    MessageError,
    PairDistance,
    Pose,
    TrackerFrame,
)
from astro_teleop.common.runtime import Received
from astro_teleop.services.mr_preview.robot import PreviewRobot
from astro_teleop.services.mr_preview.shapes import LayerPlacement, ShapeLayer, rotations_to_wxyz

PoseWxyz = tuple[np.ndarray, np.ndarray]
"""``(position (3,) [m], orientation wxyz (4,))``."""


def pose_to_wxyz(pose: Pose) -> PoseWxyz:
    """A wire :class:`Pose` (``xyzw``) as ``(position, wxyz)``."""
    x, y, z, w = pose.orientation_xyzw
    q = np.array([w, x, y, z], dtype=float)
    n = np.linalg.norm(q)
    return np.asarray(pose.position_m, dtype=float), (q / n if n > 0 else np.array([1.0, 0, 0, 0]))


def se3_to_wxyz(M: pin.SE3) -> PoseWxyz:
    return np.array(M.translation, dtype=float), rotations_to_wxyz(np.asarray(M.rotation))


def wxyz_to_pose(position: np.ndarray, wxyz: np.ndarray) -> Pose:
    """``(position, wxyz)`` as a wire :class:`Pose` (unit ``xyzw``)."""
    q = np.asarray(wxyz, dtype=float)
    q = q / np.linalg.norm(q)
    return Pose(
        position_m=[float(v) for v in position],
        orientation_xyzw=[float(q[1]), float(q[2]), float(q[3]), float(q[0])],
    )


class RobotPoser:
    """Forward kinematics of one drawn copy of the robot (measured or IK ghost)."""

    def __init__(self, robot: PreviewRobot) -> None:
        self.robot = robot
        self.model = robot.model
        self.data = self.model.createData()
        self.visual_data = pin.GeometryData(robot.visual_model)
        self.collision_data = pin.GeometryData(robot.collision_model)
        self._idx_q = {
            self.model.names[j]: self.model.joints[j].idx_q
            for j in range(1, self.model.njoints)
            if self.model.joints[j].nq == 1
        }
        base = robot.base_placement.homogeneous
        self._base_inv = None if np.array_equal(base, np.eye(4)) else np.linalg.inv(base)
        self.q = np.asarray(robot.q_neutral, dtype=float).copy()
        self.update(self.q)

    def check_names(self, names: list[str]) -> None:
        """Raise :class:`MessageError` if a joint name is not one of the robot's joints."""
        unknown = [n for n in names if n not in self._idx_q]
        if unknown:
            raise MessageError("names", f"unknown joint {unknown[0]!r}")

    def q_from(self, names: list[str], position_rad: list[float]) -> np.ndarray:
        """Configuration with the named joints set; joints not named keep their last value."""
        q = self.q.copy()
        for n, v in zip(names, position_rad, strict=True):
            q[self._idx_q[n]] = v
        return q

    def update(self, q: np.ndarray) -> None:
        self.q = np.asarray(q, dtype=float)
        pin.forwardKinematics(self.model, self.data, self.q)
        pin.updateFramePlacements(self.model, self.data)
        pin.updateGeometryPlacements(
            self.model, self.data, self.robot.visual_model, self.visual_data
        )
        pin.updateGeometryPlacements(
            self.model, self.data, self.robot.collision_model, self.collision_data
        )

    def visual_placements(self) -> np.ndarray:
        """Pose of each visual geometry in the base frame, ``(G, 4, 4)``."""
        return self._in_base(self.visual_data.oMg)

    def collision_placements(self) -> np.ndarray:
        """Pose of each collision geometry in the base frame, ``(G, 4, 4)``."""
        return self._in_base(self.collision_data.oMg)

    def _in_base(self, oMg: pin.StdVec_SE3) -> np.ndarray:
        T = np.array([M.homogeneous for M in oMg]).reshape(-1, 4, 4)
        return T if self._base_inv is None else self._base_inv @ T

    def frame_pose(self, frame: str) -> pin.SE3:
        """Pose of a robot frame in the base frame."""
        if not self.model.existFrame(frame):
            raise KeyError(f"robot has no frame {frame!r}")
        M = pin.SE3(self.data.oMf[self.model.getFrameId(frame)])  # a copy, not a view into data
        return M if self._base_inv is None else self.robot.base_placement.actInv(M)


@dataclass
class TrackerMarker:
    """One tracker as drawn: pose in the robot base frame and whether it is tracked."""

    position: np.ndarray
    wxyz: np.ndarray
    valid: bool


@dataclass
class SceneFrame:
    """One update of the scene; ``None`` fields are unchanged since the previous frame.

    Attributes:
        solid: measured robot (visual geometry) placements.
        ghost: IK solution (visual geometry) placements.
        highlight: IK solution collision-shape placements and the mask ``(G,)`` of those near
            contact (``None`` mask: unchanged).
        near_pairs: the pairs highlighted, ``(a, b, distance_m)``.
        trackers: tracker markers by tracker name (absent: not in the latest frame).
        targets: task targets of the IK preview by task name.
        eye: first-person eye pose of the measured robot (x forward, z up).
    """

    solid: LayerPlacement | None = None
    ghost: LayerPlacement | None = None
    highlight: LayerPlacement | None = None
    highlight_mask: np.ndarray | None = None
    near_pairs: list[tuple[str, str, float]] | None = None
    trackers: dict[str, TrackerMarker] | None = None
    targets: dict[str, PoseWxyz] | None = None
    eye: PoseWxyz | None = None

    @property
    def empty(self) -> bool:
        return all(getattr(self, f) is None for f in self.__dataclass_fields__)


@dataclass
class SceneBuilder:
    """Builds :class:`SceneFrame` updates from the latest received messages.

    Each ``build`` compares the received records with those of the previous call (by identity)
    and recomputes only what changed.

    Attributes:
        robot: the robot drawn.
        visual: shape layer of the visual geometry (placements shared by solid and ghost).
        collision: shape layer of the collision geometry (the near-contact highlight).
        near_contact_m: pairs closer than this are highlighted [m].
        eye_frame: robot frame of the first-person eye.
    """

    robot: PreviewRobot
    visual: ShapeLayer
    collision: ShapeLayer
    near_contact_m: float
    eye_frame: str
    solid: RobotPoser = field(init=False)
    ghost: RobotPoser = field(init=False)
    _last: dict[str, object] = field(default_factory=dict, init=False)
    _first: bool = field(default=True, init=False)

    def __post_init__(self) -> None:
        self.solid = RobotPoser(self.robot)
        self.ghost = RobotPoser(self.robot)

    def validate_joint_state(self, msg: JointState) -> None:
        self.solid.check_names(msg.names)

    def validate_ik_preview(self, msg: IkPreview) -> None:
        self.ghost.check_names(msg.names)

    @staticmethod
    def validate_trackers(msg: TrackerFrame) -> None:
        if msg.frame != "robot_base":
            raise MessageError("frame", f"expected 'robot_base', got {msg.frame!r}")

    def _changed(self, key: str, rec: object) -> bool:
        if rec is None or self._last.get(key) is rec:
            return False
        self._last[key] = rec
        return True

    def near(self, pairs: list[PairDistance]) -> list[tuple[str, str, float]]:
        """The pairs closer than the near-contact threshold."""
        return [(p.a, p.b, p.distance_m) for p in pairs if p.distance_m < self.near_contact_m]

    def build(
        self,
        joint_state: Received[JointState] | None,
        ik_preview: Received[IkPreview] | None,
        trackers: Received[TrackerFrame] | None,
    ) -> SceneFrame:
        frame = SceneFrame()
        first, self._first = self._first, False
        if self._changed("joint_state", joint_state) or first:
            if joint_state is not None:
                js = joint_state.msg
                self.solid.update(self.solid.q_from(js.names, js.position_rad))
            frame.solid = self.visual.place(self.solid.visual_placements())
            frame.eye = se3_to_wxyz(self.solid.frame_pose(self.eye_frame))
        if self._changed("ik_preview", ik_preview) and ik_preview is not None:
            ik = ik_preview.msg
            self.ghost.update(self.ghost.q_from(ik.names, ik.position_rad))
            frame.ghost = self.visual.place(self.ghost.visual_placements())
            frame.highlight = self.collision.place(self.ghost.collision_placements())
            near = self.near(ik.near_pairs)
            frame.near_pairs = near
            frame.highlight_mask = self.collision.select({n for a, b, _ in near for n in (a, b)})
            frame.targets = {t.task: pose_to_wxyz(t.pose) for t in ik.targets}
        if self._changed("trackers", trackers) and trackers is not None:
            frame.trackers = {
                t.name: TrackerMarker(*pose_to_wxyz(t.pose), valid=t.valid)
                for t in trackers.msg.trackers
            }
        return frame
