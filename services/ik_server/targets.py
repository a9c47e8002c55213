"""From tracker frames and operator intent to IK task targets: deadman, clutch, hand-offset lock.

All motion is **relative**: when a task becomes active (deadman pressed, its joint set clutched
in, its tracker tracked again, trackers fresh again) it anchors the tracker's pose ``T_k0`` and the
task frame's current commanded pose ``T_r0``; from then on its target is the tracker's motion
since the anchor applied to ``T_r0`` in the base frame::

    p_target = p_r0 + (p_k - p_k0)
    R_target = (R_k R_k0^T) R_r0

so engaging never makes the robot jump, and a task that is not active has no target and holds.

Hand-offset lock: on engaging, the two hands' current poses ``T_L0, T_R0`` and the controllers' mean
frame ``M0`` (mean position, rotation halfway along the geodesic between the two) are stored;
while locked, the mean frame's motion (``dp = p_M - p_M0``, ``dR = R_M R_M0^T``) moves the pair
rigidly about its centre ``c0 = (p_L0 + p_R0) / 2``::

    p_X = c0 + dp + dR (p_X0 - c0),   R_X = dR R_X0     (X in {L, R})

which keeps ``T_L^-1 T_R`` exactly constant in the targets; the IK server also hands
:attr:`TargetShaper.locked_relative` to the robot's relative-pose task (``hand_lock_task``), so
the pair stays rigid even when one arm lags or meets a limit. Releasing re-anchors both hands
at their current poses, so it causes no jump either.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from astro_teleop.common.messages import OperatorState, TrackerFrame
from astro_teleop.common.rotations import pose_to_se3


def _mean_frame(A: pin.SE3, B: pin.SE3) -> pin.SE3:
    R = A.rotation @ pin.exp3(0.5 * pin.log3(A.rotation.T @ B.rotation))
    return pin.SE3(R, 0.5 * (A.translation + B.translation))


@dataclass
class _Anchor:
    """A task engaged with its tracker at ``tracker`` and its frame at ``robot``: from then on
    the target is the robot pose moved by the tracker's displacement (rotation about the
    frame, translation in the base frame)."""

    tracker: pin.SE3
    robot: pin.SE3
    rotation_offset: np.ndarray = field(init=False)
    """``R_tracker0^T R_robot0``: target rotation = ``R_tracker R_tracker0^T R_robot0``."""
    translation_offset: np.ndarray = field(init=False)
    """``p_robot0 - p_tracker0`` [m]: target position = ``p_tracker + offset``."""

    def __post_init__(self) -> None:
        self.rotation_offset = self.tracker.rotation.T @ self.robot.rotation
        self.translation_offset = self.robot.translation - self.tracker.translation

    def target(self, tracker: pin.SE3) -> pin.SE3:
        return pin.SE3(
            tracker.rotation @ self.rotation_offset, tracker.translation + self.translation_offset
        )


@dataclass
class _Lock:
    left0: pin.SE3
    right0: pin.SE3
    mean0: pin.SE3


@dataclass
class TaskBinding:
    """Which tracker drives a task, and which operator joint set (clutch group) it belongs to."""

    task: str
    tracker: str
    group: str


class TargetShaper:
    """Stateful: call :meth:`update` once per control step.

    Args:
        bindings: one per IK task.
        hand_tasks: names of the (left, right) hand tasks for the hand-offset lock, or None.
    """

    def __init__(self, bindings: list[TaskBinding], hand_tasks: tuple[str, str] | None) -> None:
        self.bindings = bindings
        self.hand_tasks = hand_tasks
        self._anchors: dict[str, _Anchor] = {}
        self._lock: _Lock | None = None
        self.targets: dict[str, pin.SE3] = {}
        self.locked = False
        self._converted_frame: TrackerFrame | None = None
        self._converted_poses: dict[str, pin.SE3] = {}
        by_task = {b.task: b.tracker for b in bindings}
        self._hand_tracker_names = (
            (by_task[hand_tasks[0]], by_task[hand_tasks[1]]) if hand_tasks is not None else None
        )
        """The trackers of the (left, right) hand tasks, or None."""

    def reset(self) -> None:
        """Forget every anchor (the robot holds until tasks re-engage)."""
        self._anchors.clear()
        self._lock = None
        self.locked = False
        self.targets = {}

    def update(
        self,
        frame: TrackerFrame | None,
        current: Mapping[str, pin.SE3],
        fresh: bool,
    ) -> dict[str, pin.SE3]:
        """Targets for this step.

        Args:
            frame: the latest tracker frame (None: none yet).
            current: each task frame's pose at the configuration being commanded now.
            fresh: the frame is recent enough to act on.
        """
        op = frame.operator if frame is not None else OperatorState()
        live = frame is not None and fresh and op.enabled and op.calibrated
        poses = self._tracker_poses(frame) if live else {}
        engaged = set(op.engaged_sets) if live else set()
        targets: dict[str, pin.SE3] = {}
        for b in self.bindings:
            tracker = poses.get(b.tracker)
            if b.group not in engaged or tracker is None:
                self._anchors.pop(b.task, None)
                continue
            anchor = self._anchors.get(b.task)
            if anchor is None:
                anchor = _Anchor(tracker=tracker, robot=current[b.task])
                self._anchors[b.task] = anchor
            targets[b.task] = anchor.target(tracker)
        self._apply_hand_lock(live and op.hand_lock, targets, poses, current)
        self.targets = targets
        return targets

    def _tracker_poses(self, frame: TrackerFrame | None) -> dict[str, pin.SE3]:
        """The frame's valid tracker poses as SE3, converted once per frame (the control loop
        runs several steps on each tracker frame)."""
        if frame is not self._converted_frame:
            poses: dict[str, pin.SE3] = {}
            for tp in frame.trackers if frame is not None else []:
                if tp.valid:
                    try:
                        poses[tp.name] = pose_to_se3(tp.pose)
                    except ValueError:
                        continue
            self._converted_frame, self._converted_poses = frame, poses
        return self._converted_poses

    @property
    def locked_relative(self) -> pin.SE3 | None:
        """``T_L0^-1 T_R0``: the right hand's pose in the left hand's frame held by the lock."""
        if self._lock is None or not self.locked:
            return None
        return self._lock.left0.inverse() * self._lock.right0

    def _apply_hand_lock(
        self,
        want: bool,
        targets: dict[str, pin.SE3],
        poses: Mapping[str, pin.SE3],
        current: Mapping[str, pin.SE3],
    ) -> None:
        trackers = self._hand_tracker_names
        if trackers is None or self.hand_tasks is None or not (want or self._lock is not None):
            self.locked = False
            return
        lt, rt = self.hand_tasks
        both = lt in targets and rt in targets
        if want and both:
            mean = _mean_frame(poses[trackers[0]], poses[trackers[1]])
            if self._lock is None:
                # Lock the pose the robot's hands have now (what the operator sees), not the
                # targets, which may lead it if an arm lags or is at its reach.
                self._lock = _Lock(left0=current[lt], right0=current[rt], mean0=mean)
            lock = self._lock
            dR = mean.rotation @ lock.mean0.rotation.T
            dp = mean.translation - lock.mean0.translation
            c0 = 0.5 * (lock.left0.translation + lock.right0.translation)
            for task, T0 in ((lt, lock.left0), (rt, lock.right0)):
                targets[task] = pin.SE3(dR @ T0.rotation, c0 + dp + dR @ (T0.translation - c0))
            self.locked = True
            return
        if self._lock is not None:
            # Released (or a hand dropped out): continue relative motion from where the hands
            # are, not from the locked targets: a pair that could not reach its targets (an arm
            # at its reach) must not jump there.
            for task, tracker in ((lt, trackers[0]), (rt, trackers[1])):
                if task in targets and tracker in poses:
                    self._anchors[task] = _Anchor(tracker=poses[tracker], robot=current[task])
                    targets[task] = current[task]
            self._lock = None
        self.locked = False
