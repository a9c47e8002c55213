"""What the OpenXR source reads each frame, and its pure conversion to a RawTrackerSample.

The runtime side (``openxr.py``) fills an :class:`OpenXRSnapshot` per frame: the poses it
located in the y-up stage (or local) space, the current interaction profile of each hand and
the state of every action below. :func:`sample_from_snapshot` converts that to the z-up
:class:`RawTrackerSample` (``webxr_frames.pose_xr_to_zup``: OpenXR uses WebXR's axes, y up,
-z forward) with buttons and axes named for the gateway's layouts (``layouts.toml``).

Actions (one set; suggested bindings per interaction profile in :data:`BINDINGS`):

=================  =======  =================================================================
action             type     meaning
=================  =======  =================================================================
trigger_value      float    /input/trigger/value, 0..1
trigger_click      bool     /input/trigger/click (Index, Vive wand)
squeeze_value      float    /input/squeeze/value, 0..1 (Touch, Index)
squeeze_click      bool     /input/squeeze/click (Vive wand)
thumbstick         vec2     /input/thumbstick, +x right, +y forward
thumbstick_click   bool     /input/thumbstick/click
trackpad           vec2     /input/trackpad (Index, Vive wand)
trackpad_click     bool     /input/trackpad/click (Vive wand)
trackpad_force     float    /input/trackpad/force (Index: its trackpad has no click)
a_click, b_click   bool     /input/a|b/click (Touch right, Index both)
x_click, y_click   bool     /input/x|y/click (Touch left)
menu_click         bool     /input/menu/click (Vive wand)
thumbrest_touch    bool     /input/thumbrest/touch (Touch)
=================  =======  =================================================================

Analog inputs become buttons with hysteresis: pressed at ``>= press``, released at ``<= release``
(so a deadman held near the threshold does not chatter).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from astro_teleop.common.messages import ControllerInput, Pose, Side
from astro_teleop.services.tracker_gateway.sources.base import RawTrackerSample
from astro_teleop.services.tracker_gateway.sources.webxr_frames import pose_xr_to_zup

TOUCH = "/interaction_profiles/oculus/touch_controller"
INDEX = "/interaction_profiles/valve/index_controller"
VIVE_WAND = "/interaction_profiles/htc/vive_controller"
VIVE_TRACKER = "/interaction_profiles/htc/vive_tracker_htcx"

BOOL_ACTIONS = (
    "trigger_click",
    "squeeze_click",
    "thumbstick_click",
    "trackpad_click",
    "a_click",
    "b_click",
    "x_click",
    "y_click",
    "menu_click",
    "thumbrest_touch",
)
FLOAT_ACTIONS = ("trigger_value", "squeeze_value", "trackpad_force")
VEC2_ACTIONS = ("thumbstick", "trackpad")
POSE_ACTIONS = ("grip_pose",)

BINDINGS: dict[str, dict[str, list[str]]] = {
    TOUCH: {
        "trigger_value": ["trigger/value"],
        "squeeze_value": ["squeeze/value"],
        "thumbstick": ["thumbstick"],
        "thumbstick_click": ["thumbstick/click"],
        "a_click": ["right:a/click"],
        "b_click": ["right:b/click"],
        "x_click": ["left:x/click"],
        "y_click": ["left:y/click"],
        "thumbrest_touch": ["thumbrest/touch"],
        "grip_pose": ["grip/pose"],
    },
    INDEX: {
        "trigger_value": ["trigger/value"],
        "trigger_click": ["trigger/click"],
        "squeeze_value": ["squeeze/value"],
        "thumbstick": ["thumbstick"],
        "thumbstick_click": ["thumbstick/click"],
        "trackpad": ["trackpad"],
        "trackpad_force": ["trackpad/force"],
        "a_click": ["a/click"],
        "b_click": ["b/click"],
        "grip_pose": ["grip/pose"],
    },
    VIVE_WAND: {
        "trigger_value": ["trigger/value"],
        "trigger_click": ["trigger/click"],
        "squeeze_click": ["squeeze/click"],
        "trackpad": ["trackpad"],
        "trackpad_click": ["trackpad/click"],
        "menu_click": ["menu/click"],
        "grip_pose": ["grip/pose"],
    },
}
"""Interaction profile -> action -> input paths under ``/user/hand/<side>/input/``
(``right:`` / ``left:`` restricts a binding to one hand)."""

DEFAULT_PROFILE_LAYOUTS = {TOUCH: "quest_touch", INDEX: "index", VIVE_WAND: "vive_wand"}

LAYOUT_BUTTONS: dict[str, dict[Side, dict[str, str]]] = {
    # layout -> side -> button name -> action (bool, or float/"force" through hysteresis)
    "quest_touch": {
        "left": {
            "trigger": "trigger_value",
            "grip": "squeeze_value",
            "thumbstick": "thumbstick_click",
            "x": "x_click",
            "y": "y_click",
            "thumbrest": "thumbrest_touch",
        },
        "right": {
            "trigger": "trigger_value",
            "grip": "squeeze_value",
            "thumbstick": "thumbstick_click",
            "a": "a_click",
            "b": "b_click",
            "thumbrest": "thumbrest_touch",
        },
    },
    "index": {
        side: {
            "trigger": "trigger_click",
            "grip": "squeeze_value",
            "thumbstick": "thumbstick_click",
            "touchpad": "trackpad_force",
            "a": "a_click",
            "b": "b_click",
        }
        for side in ("left", "right")
    },
    "vive_wand": {
        side: {
            "trigger": "trigger_click",
            "grip": "squeeze_click",
            "touchpad": "trackpad_click",
            "menu": "menu_click",
        }
        for side in ("left", "right")
    },
}
LAYOUT_AXES: dict[str, dict[str, tuple[str, int | None]]] = {
    # layout -> axis name -> (action, component of a vec2 or None for a float)
    "quest_touch": {
        "trigger": ("trigger_value", None),
        "grip": ("squeeze_value", None),
        "thumbstick_x": ("thumbstick", 0),
        "thumbstick_y": ("thumbstick", 1),
    },
    "index": {
        "trigger": ("trigger_value", None),
        "grip": ("squeeze_value", None),
        "thumbstick_x": ("thumbstick", 0),
        "thumbstick_y": ("thumbstick", 1),
        "touchpad_x": ("trackpad", 0),
        "touchpad_y": ("trackpad", 1),
    },
    "vive_wand": {
        "trigger": ("trigger_value", None),
        "touchpad_x": ("trackpad", 0),
        "touchpad_y": ("trackpad", 1),
    },
}


@dataclass
class HandState:
    """One hand's action states this frame (inactive actions absent)."""

    profile: str = ""
    bools: dict[str, bool] = field(default_factory=dict)
    floats: dict[str, float] = field(default_factory=dict)
    vec2: dict[str, tuple[float, float]] = field(default_factory=dict)


@dataclass
class OpenXRSnapshot:
    """Everything read from the runtime for one frame (poses y-up, OpenXR conventions).

    Attributes:
        time_ns: predicted display time of the frame, converted to the epoch clock [ns].
        poses: ``head``/``left``/``right``/``waist`` -> (position [m], orientation xyzw) for
            the trackers whose position and orientation are both valid this frame.
        hands: ``left``/``right`` -> action states.
    """

    time_ns: int
    poses: dict[str, tuple[list[float], list[float]]]
    hands: dict[Side, HandState] = field(default_factory=dict)


@dataclass
class AnalogPress:
    """Analog -> pressed with hysteresis: ``press`` and ``release`` thresholds [0..1]."""

    press: float = 0.6
    release: float = 0.4

    def __call__(self, value: float, was_pressed: bool) -> bool:
        return value > self.release if was_pressed else value >= self.press


def controller_input(
    side: Side,
    layout: str,
    hand: HandState,
    previous: Mapping[str, bool],
    analog: AnalogPress,
) -> ControllerInput:
    """Name one hand's action states with ``layout`` (``LAYOUT_BUTTONS``/``LAYOUT_AXES``).

    Buttons whose action is inactive this frame (not bound on this controller) are absent;
    float actions used as buttons go through ``analog`` with ``previous`` pressed states.
    """
    buttons: dict[str, bool] = {}
    for name, action in LAYOUT_BUTTONS[layout][side].items():
        if action in hand.bools:
            buttons[name] = hand.bools[action]
        elif action in hand.floats:
            buttons[name] = analog(hand.floats[action], previous.get(name, False))
    axes: dict[str, float] = {}
    for name, (action, comp) in LAYOUT_AXES[layout].items():
        if comp is None and action in hand.floats:
            axes[name] = hand.floats[action]
        elif comp is not None and action in hand.vec2:
            axes[name] = hand.vec2[action][comp]
    return ControllerInput(side=side, layout=layout, buttons=buttons, axes=axes)


def sample_from_snapshot(
    snap: OpenXRSnapshot,
    seq: int,
    profile_layouts: Mapping[str, str],
    default_layout: str,
    previous: Mapping[str, ControllerInput],
    analog: AnalogPress,
) -> RawTrackerSample:
    """The z-up sample of one snapshot (poses via ``pose_xr_to_zup``, inputs by layout)."""
    poses: dict[str, Pose] = {n: pose_xr_to_zup(p, q) for n, (p, q) in snap.poses.items()}
    controllers: dict[str, ControllerInput] = {}
    for side, hand in snap.hands.items():
        if not hand.profile:
            continue  # no controller in that hand
        layout = profile_layouts.get(hand.profile, default_layout)
        prev = previous.get(side)
        controllers[side] = controller_input(
            side, layout, hand, prev.buttons if prev else {}, analog
        )
    return RawTrackerSample(
        sensed_ns=snap.time_ns,
        poses=poses,  # type: ignore[arg-type]
        controllers=controllers,
        seq=seq,
    )
