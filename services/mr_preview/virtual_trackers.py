"""Desktop "virtual trackers": four poses and the operator controls, as ``TrackerFrame``s.

The state is plain Python (thread-safe), set by the page's gizmos and GUI controls or directly
by code and tests; :meth:`VirtualTrackers.frame` makes the message the preview publishes on
``.../trackers`` while the virtual trackers are on, so the stack runs without a headset.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from astro_teleop.common.messages import (
    GraspIntent,
    OperatorState,
    SequenceCounter,
    Side,
    TrackerFrame,
    TrackerPose,
    now_ns,
)
from astro_teleop.services.mr_preview.config import TRACKER_NAMES
from astro_teleop.services.mr_preview.scene import wxyz_to_pose

JOINT_SETS = ("left_arm", "right_arm", "head", "torso")
"""The operator joint sets a tracker frame may engage (``OperatorState.engaged_sets``)."""

SOURCE = "preview/virtual"


@dataclass
class _Hand:
    grasp_type: str
    closure: float = 0.0


@dataclass
class VirtualTrackers:
    """Virtual tracker poses (robot base frame) and operator controls.

    Attributes:
        grasp_types: the robot's grasp types (the first is the default).
        on: virtual trackers active: the preview publishes their frames.
        enabled: the virtual deadman (``OperatorState.enabled``).
        engaged: joint sets clutched in.
        hand_lock: ``OperatorState.hand_lock``.
    """

    grasp_types: list[str]
    on: bool = False
    enabled: bool = False
    engaged: set[str] = field(default_factory=set)
    hand_lock: bool = False
    _poses: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, init=False)
    _hands: dict[Side, _Hand] = field(init=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False)
    _seq: SequenceCounter = field(default_factory=lambda: SequenceCounter(SOURCE), init=False)

    def __post_init__(self) -> None:
        if not self.grasp_types:
            raise ValueError("grasp_types must not be empty")
        self._hands = {s: _Hand(self.grasp_types[0]) for s in ("left", "right")}

    def set_pose(self, name: str, position: np.ndarray, wxyz: np.ndarray) -> None:
        """Set a tracker pose: ``position`` [m] and unit quaternion ``wxyz``, robot base frame."""
        if name not in TRACKER_NAMES:
            raise KeyError(f"unknown tracker {name!r}; valid: {', '.join(TRACKER_NAMES)}")
        p = np.asarray(position, dtype=float).reshape(3)
        q = np.asarray(wxyz, dtype=float).reshape(4)
        n = float(np.linalg.norm(q))
        if not (np.all(np.isfinite(p)) and np.isfinite(n) and n > 1e-9):
            raise ValueError(f"invalid pose for {name}: {p}, {q}")
        with self._lock:
            self._poses[name] = (p, q / n)

    def pose(self, name: str) -> tuple[np.ndarray, np.ndarray] | None:
        with self._lock:
            return self._poses.get(name)

    def set_engaged(self, joint_set: str, engaged: bool) -> None:
        if joint_set not in JOINT_SETS:
            raise KeyError(f"unknown joint set {joint_set!r}; valid: {', '.join(JOINT_SETS)}")
        with self._lock:
            if engaged:
                self.engaged.add(joint_set)
            else:
                self.engaged.discard(joint_set)

    def set_grasp(
        self, side: Side, grasp_type: str | None = None, closure: float | None = None
    ) -> None:
        if grasp_type is not None and grasp_type not in self.grasp_types:
            raise ValueError(f"unknown grasp type {grasp_type!r}; valid: {self.grasp_types}")
        with self._lock:
            hand = self._hands[side]
            if grasp_type is not None:
                hand.grasp_type = grasp_type
            if closure is not None:
                hand.closure = float(np.clip(closure, 0.0, 1.0))

    def operator(self) -> OperatorState:
        with self._lock:
            return OperatorState(
                enabled=self.enabled,
                engaged_sets=[s for s in JOINT_SETS if s in self.engaged],
                grasps=[
                    GraspIntent(side=s, grasp_type=h.grasp_type, closure=h.closure)
                    for s, h in self._hands.items()
                ],
                hand_lock=self.hand_lock,
                calibrated=True,
            )

    def frame(self) -> TrackerFrame:
        """The tracker frame to publish now (trackers without a pose yet are left out)."""
        operator = self.operator()
        t = now_ns()
        with self._lock:
            trackers = [
                TrackerPose(
                    name=name, pose=wxyz_to_pose(*self._poses[name]), valid=True, sensed_ns=t
                )  # type: ignore[arg-type]
                for name in TRACKER_NAMES
                if name in self._poses
            ]
            header = self._seq.next(origin_ns=t)
        return TrackerFrame(header=header, trackers=trackers, operator=operator)
