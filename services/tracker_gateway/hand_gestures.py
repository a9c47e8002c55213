"""Tracked hands (no controllers: Quest hand tracking, Vision Pro) -> the inputs of the ``hand``
layout, on a stepped clock.

A source that tracks hands (the WebXR page sends a few joints of each, see
``sources/webxr_protocol.py``) hands them here, in the z-up VR world frame, with the time they
were sensed. Per hand, the recogniser gives what a controller would: a **pose** and a
:class:`~astro_teleop.common.messages.ControllerInput` of layout ``hand``, whose buttons and
axes ``layouts.toml``'s ``[hand]`` table binds to operator actions like any controller's
(deadman, clutch, grasp closure, calibrate, episode), so everything downstream (input
mapping, calibration, the IK) is unchanged.

**Pose**: the palm, ``palm_offset_m`` from the wrist joint in the wrist's frame (z-up body
axes: x towards the fingers, z out of the back of the hand; WebXR's joint frame is -z along
the bone, -y into the palm, re-expressed as in ``webxr_frames``), with the wrist's
orientation. Like a controller's grip, it is where the hand holds things, so turning the hand
about the wrist moves the robot's palm as the operator's palm moves.

**Gestures** (distances between joint positions [m]):

* ``axes.pinch``: grasp closure from the thumb-tip to index-tip distance ``d``,
  ``clip((pinch_open_m - d) / (pinch_open_m - pinch_closed_m), 0, 1)``: 0 with the fingers
  apart, 1 pinched, monotonic in ``d``.
* ``buttons.grip``: ring-finger tip to wrist distance below ``grip.engage_m``: the ring and
  little fingers curled into the palm, as around a controller's grip (thumb, index and middle
  stay free to pinch). The ``hand`` layout's deadman needs **both** hands' grip
  (``combine = "all"``): a deliberate two-hand gesture.
* ``buttons.middle_pinch``: thumb tip to middle-finger tip (the arm's clutch, held).
* ``buttons.ring_pinch`` / ``buttons.ring_pinch_up``: thumb tip to ring-finger tip, with the
  palm down / up (the palm's orientation when the pinch engaged, kept until it releases):
  tapped or held long, the layout's events (toggles, calibrate, grasp type).
* ``buttons.palm_up``: an open hand (no pinch, no grip) with the palm facing up, the palm's
  normal within ``palm_up.engage_deg`` of the vertical (held long: the headset view, and both
  hands: an episode mark).

The palm's normal is the wrist's -z body axis (WebXR's -y: out of the palm).

Each button is a :class:`DwellHysteresis`: it engages once the value (a distance, an angle) has
stayed below its engage threshold for ``engage_dwell_s`` and releases once it has stayed above
its release threshold (the larger) for ``release_dwell_s``; in between it keeps its state, so
tracking noise near a threshold does not chatter. A hand that is not tracked, or a joint that
is missing, releases at once (no dwell): losing a hand drops the deadman on that frame.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from astro_teleop.common.config import ConfigError
from astro_teleop.common.messages import ControllerInput, Pose, Side
from astro_teleop.services.tracker_gateway.sources.webxr_frames import rotate_vector

HAND_LAYOUT = "hand"
"""``ControllerInput.layout`` of a tracked hand (``layouts.toml`` ``[hand]``)."""
WRIST = "wrist"
THUMB_TIP = "thumb-tip"
INDEX_TIP = "index-finger-tip"
MIDDLE_TIP = "middle-finger-tip"
RING_TIP = "ring-finger-tip"
TIP_JOINTS = (THUMB_TIP, INDEX_TIP, MIDDLE_TIP, RING_TIP)
"""The WebXR joints (``XRHandJoint`` names) read besides the wrist."""
SIDES: tuple[Side, Side] = ("left", "right")
DWELL_TOLERANCE_S = 1e-9
"""Round-off allowed on a dwell time (sample times are sums of float periods) [s]."""


@dataclass
class HandJoints:
    """One tracked hand in the z-up VR world frame.

    Attributes:
        wrist: the wrist joint's pose (position [m], orientation ``[x, y, z, w]``).
        tips_m: joint name (:data:`TIP_JOINTS`) -> position [m]; a joint not tracked is absent.
    """

    wrist: Pose
    tips_m: dict[str, list[float]] = field(default_factory=dict)

    def distance_m(self, a: str, b: str) -> float | None:
        """Distance between two joints (``wrist`` or a tip) [m], None if one is missing."""
        pa = self.wrist.position_m if a == WRIST else self.tips_m.get(a)
        pb = self.wrist.position_m if b == WRIST else self.tips_m.get(b)
        if pa is None or pb is None:
            return None
        return math.dist(pa, pb)


def _check_dwell(engage_dwell_s: float, release_dwell_s: float) -> None:
    if not (0.0 <= engage_dwell_s <= 5.0 and 0.0 <= release_dwell_s <= 5.0):
        raise ConfigError("engage_dwell_s", "dwell times must be in [0, 5] s")


@dataclass
class DistanceGesture:
    """A distance gesture with hysteresis and dwell times (see :class:`DwellHysteresis`)."""

    engage_m: float
    """Engages below this distance [m] ..."""
    release_m: float
    """... and releases above this one [m] (> ``engage_m``)."""
    engage_dwell_s: float = 0.1
    """The distance must stay below ``engage_m`` this long to engage [s]."""
    release_dwell_s: float = 0.05
    """... and above ``release_m`` this long to release [s]."""

    def __post_init__(self) -> None:
        if not 0.0 < self.engage_m < self.release_m:
            raise ConfigError(
                "release_m",
                f"need 0 < engage_m < release_m, got {self.engage_m} and {self.release_m}",
            )
        _check_dwell(self.engage_dwell_s, self.release_dwell_s)


@dataclass
class AngleGesture:
    """An angle gesture with hysteresis and dwell times (see :class:`DwellHysteresis`)."""

    engage_deg: float
    """Engages below this angle [deg] ..."""
    release_deg: float
    """... and releases above this one [deg] (> ``engage_deg``)."""
    engage_dwell_s: float = 0.2
    """The angle must stay below ``engage_deg`` this long to engage [s]."""
    release_dwell_s: float = 0.1
    """... and above ``release_deg`` this long to release [s]."""

    def __post_init__(self) -> None:
        if not 0.0 < self.engage_deg < self.release_deg <= 180.0:
            raise ConfigError(
                "release_deg",
                f"need 0 < engage_deg < release_deg <= 180, got {self.engage_deg} and "
                f"{self.release_deg}",
            )
        _check_dwell(self.engage_dwell_s, self.release_dwell_s)


@dataclass
class HandGestureConfig:
    """How tracked hands become the ``hand`` layout's inputs (``[source.options.hands]``)."""

    palm_offset_m: list[float] = field(default_factory=lambda: [0.07, 0.0, -0.02])
    """The palm's position in the wrist frame [m] (x towards the fingers, z out of the back
    of the hand): the tracked point, like a controller's grip."""
    pinch_open_m: float = 0.07
    """Thumb-index distance at closure 0 [m]."""
    pinch_closed_m: float = 0.015
    """... and at closure 1 [m]."""
    grip: DistanceGesture = field(default_factory=lambda: DistanceGesture(0.085, 0.105, 0.3, 0.05))
    """Ring-finger tip to wrist: the deadman's per-hand gesture (engages after 0.3 s)."""
    middle_pinch: DistanceGesture = field(
        default_factory=lambda: DistanceGesture(0.02, 0.035, 0.1, 0.05)
    )
    """Thumb to middle-finger tip: clutch."""
    ring_pinch: DistanceGesture = field(
        default_factory=lambda: DistanceGesture(0.02, 0.035, 0.1, 0.05)
    )
    """Thumb to ring-finger tip: the layout's events (tapped, held long)."""
    palm_up: AngleGesture = field(default_factory=lambda: AngleGesture(40.0, 55.0, 0.2, 0.1))
    """Palm normal to the vertical: which way a ring pinch is, and the open palm up."""
    open_hand_max_closure: float = 0.3
    """``palm_up`` needs the pinch closure below this (an open hand) [1]."""

    def __post_init__(self) -> None:
        if len(self.palm_offset_m) != 3 or not all(math.isfinite(v) for v in self.palm_offset_m):
            raise ConfigError(
                "palm_offset_m", f"expected 3 finite numbers, got {self.palm_offset_m}"
            )
        if not 0.0 < self.open_hand_max_closure <= 1.0:
            raise ConfigError("open_hand_max_closure", "must be in (0, 1]")
        if not 0.0 < self.pinch_closed_m < self.pinch_open_m:
            raise ConfigError(
                "pinch_open_m",
                f"need 0 < pinch_closed_m < pinch_open_m, got {self.pinch_closed_m} and "
                f"{self.pinch_open_m}",
            )


class DwellHysteresis:
    """A value (distance [m], angle [deg]) over time [s] -> engaged, with hysteresis and dwell
    (module doc): it engages once below ``engage`` for ``engage_dwell_s``, releases once above
    ``release`` for ``release_dwell_s``.

    ``update(None, t_s)`` (not tracked) releases at once and forgets any pending change.
    """

    def __init__(self, spec: DistanceGesture | AngleGesture) -> None:
        if isinstance(spec, DistanceGesture):
            self.engage, self.release = spec.engage_m, spec.release_m
        else:
            self.engage, self.release = spec.engage_deg, spec.release_deg
        self.engage_dwell_s = spec.engage_dwell_s
        self.release_dwell_s = spec.release_dwell_s
        self.engaged = False
        self.transitions = 0
        """Changes of :attr:`engaged` so far [count]."""
        self._since_s: float | None = None

    def reset(self) -> None:
        if self.engaged:
            self.transitions += 1
        self.engaged = False
        self._since_s = None

    def update(self, value: float | None, t_s: float) -> bool:
        if value is None or not math.isfinite(value):
            self.reset()
            return False
        toward = value > self.release if self.engaged else value < self.engage
        if not toward:
            self._since_s = None
            return self.engaged
        if self._since_s is None:
            self._since_s = t_s
        dwell = self.release_dwell_s if self.engaged else self.engage_dwell_s
        if t_s - self._since_s >= dwell - DWELL_TOLERANCE_S:
            self.engaged = not self.engaged
            self.transitions += 1
            self._since_s = None
        return self.engaged


def pinch_closure(distance_m: float | None, config: HandGestureConfig) -> float:
    """Grasp closure 0..1 of a thumb-index distance [m] (0 when not tracked)."""
    if distance_m is None or not math.isfinite(distance_m):
        return 0.0
    span = config.pinch_open_m - config.pinch_closed_m
    return min(1.0, max(0.0, (config.pinch_open_m - distance_m) / span))


def palm_pose(wrist: Pose, offset_m: Sequence[float]) -> Pose:
    """The wrist pose moved by ``offset_m`` along its own axes [m]."""
    d = rotate_vector(wrist.orientation_xyzw, offset_m)
    return Pose(
        position_m=[p + o for p, o in zip(wrist.position_m, d, strict=True)],
        orientation_xyzw=list(wrist.orientation_xyzw),
    )


@dataclass
class HandOutput:
    """What a tracked hand drives, as a controller would."""

    pose: Pose
    controller: ControllerInput


def palm_up_angle_deg(wrist: Pose) -> float:
    """Angle between the palm's normal (the wrist's -z body axis) and the vertical [deg]."""
    n = rotate_vector(wrist.orientation_xyzw, (0.0, 0.0, -1.0))
    return math.degrees(math.acos(min(1.0, max(-1.0, n[2] / max(1e-12, math.hypot(*n))))))


class _Hand:
    def __init__(self, config: HandGestureConfig) -> None:
        self.grip = DwellHysteresis(config.grip)
        self.middle_pinch = DwellHysteresis(config.middle_pinch)
        self.ring_pinch = DwellHysteresis(config.ring_pinch)
        self.palm_facing_up = DwellHysteresis(config.palm_up)
        self.ring_pinch_up = False
        """Whether the engaged ring pinch began with the palm up."""

    def reset(self) -> None:
        for g in (self.grip, self.middle_pinch, self.ring_pinch, self.palm_facing_up):
            g.reset()
        self.ring_pinch_up = False

    def buttons(
        self, joints: HandJoints, closure: float, t_s: float, cfg: HandGestureConfig
    ) -> dict[str, bool]:
        grip = self.grip.update(joints.distance_m(RING_TIP, WRIST), t_s)
        middle = self.middle_pinch.update(joints.distance_m(THUMB_TIP, MIDDLE_TIP), t_s)
        was_ring = self.ring_pinch.engaged
        ring = self.ring_pinch.update(joints.distance_m(THUMB_TIP, RING_TIP), t_s)
        angle_deg = palm_up_angle_deg(joints.wrist)
        up = self.palm_facing_up.update(angle_deg, t_s)
        if ring and not was_ring:
            # Latched at the pinch (no dwell: the hand may turn and pinch at once); turning
            # the hand mid-pinch changes nothing.
            self.ring_pinch_up = up or angle_deg < cfg.palm_up.engage_deg
        open_hand = not (grip or middle or ring) and closure < cfg.open_hand_max_closure
        return {
            "grip": grip,
            "middle_pinch": middle,
            "ring_pinch": ring and not self.ring_pinch_up,
            "ring_pinch_up": ring and self.ring_pinch_up,
            "palm_up": up and open_hand,
        }


class HandGestureRecogniser:
    """Stateful: call :meth:`update` once per sample with each tracked hand and its time."""

    def __init__(self, config: HandGestureConfig | None = None) -> None:
        self.config = config or HandGestureConfig()
        self.hands = {side: _Hand(self.config) for side in SIDES}

    def reset(self) -> None:
        """Release every gesture (a new session, a lost connection)."""
        for h in self.hands.values():
            h.reset()

    def update(self, hands: Mapping[Side, HandJoints | None], t_s: float) -> dict[Side, HandOutput]:
        """Pose and inputs of each tracked hand at ``t_s`` [s]; an untracked one is absent
        (its gestures released)."""
        cfg = self.config
        out: dict[Side, HandOutput] = {}
        for side in SIDES:
            state, joints = self.hands[side], hands.get(side)
            if joints is None:
                state.reset()
                continue
            closure = pinch_closure(joints.distance_m(THUMB_TIP, INDEX_TIP), cfg)
            buttons = state.buttons(joints, closure, t_s, cfg)
            axes = {"pinch": closure}
            out[side] = HandOutput(
                pose=palm_pose(joints.wrist, cfg.palm_offset_m),
                controller=ControllerInput(
                    side=side, layout=HAND_LAYOUT, buttons=buttons, axes=axes
                ),
            )
        return out
