"""The WebSocket protocol between the operator's WebXR page and the gateway (version 1).

Every frame is one **JSON text** WebSocket message, an object with ``"v": 1`` and a ``"type"``.
Validation is strict: unknown types or keys, wrong types, non-finite numbers, out-of-range
values and frames over ``max_frame_bytes`` raise :class:`ProtocolError`; the server answers
with an ``error`` frame and counts it, and keeps the connection (see ``webxr.py``).

Page -> gateway:

``hello`` (first frame of a connection; claims the session)::

    {"v": 1, "type": "hello", "client": "astro-teleop-webxr/1", "takeover": false,
     "token": "...", "user_agent": "..."}

``token`` is the gateway's session token, which the page reads from its own URL
(``#token=...``, the URL the gateway prints at start); a hello without the right token is
refused, takeover or not (see ``webxr.py``).

``pose`` (once per XR animation frame, i.e. at the headset's display rate)::

    {"v": 1, "type": "pose", "seq": 42,               # +1 per frame, per connection
     "t_ms": 1712345678901.25,                        # XRFrame time, page clock [ms epoch]
     "sent_ms": 1712345678902.0,                      # when sent, page clock [ms epoch]
     "rtt_ms": 3.1,                                   # last measured round trip or null
     "view_rx": 118,                                  # optional: binary frames received
     "poses": {"head":  {"p": [x, y, z], "q": [x, y, z, w]},   # WebXR local-floor, y up
               "left":  {...}, "right": {...}},       # grip space; an untracked one is absent
     "inputs": {"left": {"profiles": ["meta-quest-touch-plus", ...], "mapping": "xr-standard",
                         "buttons": [[pressed, touched, value], ...],   # Gamepad.buttons
                         "axes": [a0, a1, ...]}},                       # Gamepad.axes
     "hands": {"right": {"wrist": {"p": [x, y, z], "q": [x, y, z, w]},  # optional: tracked
                         "thumb-tip": [x, y, z], "index-finger-tip": [x, y, z],  # hands
                         "middle-finger-tip": [x, y, z], "ring-finger-tip": [x, y, z]}}}

``hands``: an input source with a ``hand`` and no ``xr-standard`` gamepad (hand tracking: a
Quest's or the emulator's hands have a gamepad with a pinch button only; a Vision Pro's none)
sends these joints (``XRFrame.getJointPose``, WebXR local-floor, y up; positions rounded to
0.1 mm) instead of a ``poses`` / ``inputs`` entry for that side: a side is either a controller
or a hand (``invalid`` otherwise). The wrist is required; a joint not tracked this frame is
absent. The gateway turns them into that side's pose and ``hand`` layout inputs
(``hand_gestures.py``). About 350 bytes for two hands.

``view_rx`` (optional) counts the binary frames (below) the page has received on this
connection: its acknowledgement. Once a page sends it, the gateway keeps at most
``MAX_VIEW_IN_FLIGHT`` binary frames unacknowledged, so a page that stalls (or a slow link)
gets the newest state when it catches up, not a backlog queued in the socket buffers.

``ping``: ``{"v": 1, "type": "ping", "id": 7, "t_ms": ...}``, answered at once by ``pong``.

``display`` (once the immersive session runs, and when its frame rate changes)::

    {"v": 1, "type": "display", "rate_hz": 72.0}      # the headset's frame rate [Hz], 1..1000

The gateway sends the robot's pose at that rate (capped by ``[headset_view] max_rate_hz``;
``default_rate_hz``, 72, until the page says).

Gateway -> page: ``welcome`` (session granted), ``refused`` (``code`` one of
:data:`REFUSAL_CODES`: no or a wrong token, another page owns the session, takeover disabled),
``taken_over`` (this page was replaced by an explicit takeover), ``error`` (a frame was
rejected: ``code`` one of :data:`ERROR_CODES`, ``detail``, ``count``), ``pong`` and ``status``
(the gateway's state for the in-headset display, pushed at a few Hz and on change).

Gateway -> page **binary** frames (only when the gateway relays the robot, ``[headset_view]``):
each one msgpack map with ``"v": 1`` and ``"type"``; arrays of numbers are msgpack ``bin``
fields holding little-endian ``float32`` / ``uint32`` / ``uint16`` / ``uint8`` values (the
page views them as typed arrays). Poses are in the robot base frame (x forward, y left, z up),
positions [m], quaternions ``[x, y, z, w]``. Written by ``headset_view.py``:

``robot_geometry`` (once, right after ``welcome`` and the first ``status``)::

    {"v": 1, "type": "robot_geometry", "robot": "astro", "geometry": "visual" | "collision",
     "frame": "robot_base", "base_height_m": 0.7, "eye_frame": "head_camera",
     "names": [geometry names], "links": [their links],
     "units": {"sphere" | "cylinder" | "box": {"vertices": f32[V*3], "faces": u32[F*3]}},
     "kinds": {"sphere" | "cylinder" | "box": {"count": K, "geom": u16[K], "scale": f32[K*3],
                                                "rgb": u8[K*3]}},
     "meshes": [{"geom": g, "vertices": f32[V*3], "faces": u32[F*3], "rgb": [r, g, b]}],
     "style": {"ghost_rgb": [r, g, b], "ghost_opacity": 0.45, "highlight_rgb": [r, g, b]},
     "view": {"initial": "third_person", "views": ["third_person", "first_person"],
              "third_person_distance_m": 1.6, "third_person_scale": 1.0,
              "third_person_yaw_deg": 180.0, "hide_near_eye_m": 0.15},
     "cameras": ["head"], "camera_hfov_deg": 90.0}

The shapes of one copy are the ``K`` instances of each unit mesh (sphere of radius 1,
cylinder of radius 1 and height 1 along z, box of side 1) scaled per axis, in the order
sphere, cylinder, box, then the meshes: ``N`` shapes in all. ``geom`` indexes ``names``.

``robot_pose`` (at the display's rate, only when a copy changed; newest wins)::

    {"v": 1, "type": "robot_pose", "seq": 12, "stamp_ns": <gateway send time>,
     "solid": {"msg_seq": .., "stamp_ns": .., "origin_ns": .., "mode": "following",  # joint_state
               "p": f32[N*3], "q": f32[N*4], "eye_p": [x, y, z], "eye_q": [x, y, z, w]},
     "ghost": {"msg_seq": .., "stamp_ns": .., "origin_ns": ..,             # ik/preview
               "p": f32[N*3], "q": f32[N*4],
               "near": u16[...], "near_pairs": [[a, b, distance_m], ...],
               "targets": [{"task": "right_hand", "p": [..], "q": [..]}]}}

``solid`` / ``ghost`` are absent when their message did not change since the previous frame;
``msg_seq``, ``stamp_ns``, ``origin_ns`` are that message's header's (a page's JavaScript
numbers hold the ns stamps to ~0.25 us);
``near`` lists the geometries (``names`` indices) of pairs within ``near_contact_m``;
``eye_p``/``eye_q`` is the pose of ``eye_frame`` (first person).

``camera_frame`` (the newest image of a camera, at most ``camera_rate_hz`` per camera)::

    {"v": 1, "type": "camera_frame", "name": "head", "width": 640, "height": 480,
     "encoding": "jpeg", "seq": .., "stamp_ns": .., "origin_ns": .., "data": <JPEG bytes>}

Timing: the page's clock may be another machine's (a standalone headset), so the gateway never
compares page timestamps with its own clock. It estimates when a pose was sensed as
``received_ns - (sent_ms - t_ms) - rtt_ms / 2`` (the age of the frame on the page, plus half
the page's last measured round trip), both differences being taken on one clock.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from astro_teleop.common.messages import ControllerInput, Pose, Side
from astro_teleop.services.tracker_gateway.hand_gestures import TIP_JOINTS, HandJoints
from astro_teleop.services.tracker_gateway.sources.webxr_frames import (
    pose_xr_to_zup,
    position_xr_to_zup,
)

PROTOCOL_VERSION = 1
ERROR_CODES = (
    "oversized",
    "malformed",
    "bad_version",
    "unknown_type",
    "invalid",
    "out_of_order",
    "not_owner",
)
REFUSAL_CODES = ("token_missing", "token_wrong", "owned", "takeover_disabled")
"""``code`` of a ``refused`` reply: why the hello did not get the session."""
MAX_TOKEN_CHARS = 256
"""Longer ``hello.token`` strings are invalid frames (a real token is 16..128 characters)."""
WEBXR_TRACKERS = ("head", "left", "right")
SIDES: tuple[Side, Side] = ("left", "right")
MAX_POSITION_M = 100.0
"""Positions farther than this from the reference-space origin are rejected [m]."""
MAX_BUTTONS = 16
MAX_AXES = 8


class ProtocolError(ValueError):
    """A rejected frame: ``code`` (one of :data:`ERROR_CODES`) and a human-readable detail."""

    def __init__(self, code: str, detail: str) -> None:
        self.code = code
        self.detail = detail
        super().__init__(f"{code}: {detail}")


@dataclass
class Hello:
    """A validated ``hello``; ``token`` is ``""`` when the page sent none."""

    client: str
    takeover: bool = False
    token: str = field(default="", repr=False)
    user_agent: str = ""


@dataclass
class Ping:
    id: int
    t_ms: float


@dataclass
class Display:
    """A validated ``display``: the headset's frame rate [Hz]."""

    rate_hz: float


MAX_DISPLAY_RATE_HZ = 1000.0


@dataclass
class GamepadState:
    """One controller's ``Gamepad`` as the page saw it (raw, WebXR conventions)."""

    profiles: list[str]
    mapping: str
    buttons: list[tuple[bool, bool, float]]
    axes: list[float]


@dataclass
class HandXR:
    """One tracked hand as the page saw it (WebXR y-up): the wrist pose and fingertips [m]."""

    wrist: tuple[list[float], list[float]]
    tips: dict[str, list[float]] = field(default_factory=dict)


@dataclass
class PoseFrame:
    """A validated ``pose`` frame, poses still in the WebXR (y-up) frame."""

    seq: int
    t_ms: float
    sent_ms: float
    rtt_ms: float | None
    poses_xr: dict[str, tuple[list[float], list[float]]]
    inputs: dict[Side, GamepadState] = field(default_factory=dict)
    view_rx: int | None = None
    """Binary frames the page has received on this connection (None: it does not say)."""
    hands_xr: dict[Side, HandXR] = field(default_factory=dict)

    def age_ns(self) -> int:
        """How long before it was received this frame's poses were sensed, estimated [ns]."""
        age_ms = max(0.0, self.sent_ms - self.t_ms) + 0.5 * (self.rtt_ms or 0.0)
        return int(min(age_ms, 1000.0) * 1e6)


Frame = Hello | Ping | PoseFrame | Display


# --------------------------------------------------------------------------- parsing


def _reject_constant(name: str) -> Any:
    raise ProtocolError("malformed", f"non-finite number {name} is not valid JSON here")


def parse_frame(data: str | bytes, max_frame_bytes: int) -> Frame:
    """Validate one WebSocket message from the page; raise :class:`ProtocolError` if invalid."""
    if isinstance(data, bytes | bytearray | memoryview):
        raise ProtocolError("malformed", "binary frames are not accepted; send JSON text")
    size = len(data.encode("utf-8"))
    if size > max_frame_bytes:
        raise ProtocolError("oversized", f"frame of {size} bytes exceeds {max_frame_bytes}")
    try:
        obj = json.loads(data, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise ProtocolError("malformed", f"not JSON: {exc}") from None
    except RecursionError:
        raise ProtocolError("malformed", "JSON nested too deeply") from None
    if not isinstance(obj, dict):
        raise ProtocolError("malformed", f"expected a JSON object, got {type(obj).__name__}")
    if obj.get("v") != PROTOCOL_VERSION:
        raise ProtocolError("bad_version", f"v={obj.get('v')!r}; this gateway speaks v=1")
    kind = obj.get("type")
    parser = _PARSERS.get(kind) if isinstance(kind, str) else None
    if parser is None:
        raise ProtocolError("unknown_type", f"type {kind!r}; known: {sorted(_PARSERS)}")
    return parser(obj)


def _keys(obj: Mapping[str, Any], required: set[str], optional: set[str], where: str) -> None:
    missing = required - obj.keys()
    if missing:
        raise ProtocolError("invalid", f"{where}: missing {sorted(missing)}")
    unknown = obj.keys() - required - optional
    if unknown:
        raise ProtocolError("invalid", f"{where}: unknown {sorted(unknown)}")


def _num(v: Any, where: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ProtocolError("invalid", f"{where}: expected a finite number, got {v!r}")
    if not lo <= v <= hi:
        raise ProtocolError("invalid", f"{where}: {v} outside [{lo}, {hi}]")
    return float(v)


def _int(v: Any, where: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 2**53:
        raise ProtocolError("invalid", f"{where}: expected a non-negative integer, got {v!r}")
    return v


def _str(v: Any, where: str, max_len: int) -> str:
    if not isinstance(v, str) or len(v) > max_len:
        raise ProtocolError("invalid", f"{where}: expected a string of <= {max_len} characters")
    return v


def _vec(v: Any, n: int, where: str, bound: float) -> list[float]:
    if not isinstance(v, list) or len(v) != n:
        raise ProtocolError("invalid", f"{where}: expected {n} numbers")
    return [_num(c, f"{where}[{i}]", -bound, bound) for i, c in enumerate(v)]


def _parse_hello(obj: dict[str, Any]) -> Hello:
    _keys(obj, {"v", "type", "client"}, {"takeover", "token", "user_agent"}, "hello")
    takeover = obj.get("takeover", False)
    if not isinstance(takeover, bool):
        raise ProtocolError("invalid", "hello.takeover: expected true or false")
    return Hello(
        client=_str(obj["client"], "hello.client", 64),
        takeover=takeover,
        token=_str(obj.get("token", ""), "hello.token", MAX_TOKEN_CHARS),
        user_agent=_str(obj.get("user_agent", ""), "hello.user_agent", 512),
    )


def _parse_ping(obj: dict[str, Any]) -> Ping:
    _keys(obj, {"v", "type", "id", "t_ms"}, set(), "ping")
    return Ping(id=_int(obj["id"], "ping.id"), t_ms=_num(obj["t_ms"], "ping.t_ms"))


def _parse_display(obj: dict[str, Any]) -> Display:
    _keys(obj, {"v", "type", "rate_hz"}, set(), "display")
    return Display(rate_hz=_num(obj["rate_hz"], "display.rate_hz", 1.0, MAX_DISPLAY_RATE_HZ))


def _parse_pose_entry(v: Any, where: str) -> tuple[list[float], list[float]]:
    if not isinstance(v, dict):
        raise ProtocolError("invalid", f"{where}: expected an object")
    _keys(v, {"p", "q"}, set(), where)
    p = _vec(v["p"], 3, f"{where}.p", MAX_POSITION_M)
    q = _vec(v["q"], 4, f"{where}.q", 1.5)
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > 0.01:
        raise ProtocolError("invalid", f"{where}.q: norm {norm:.4f} is not 1")
    return p, [c / norm for c in q]


def _parse_gamepad(v: Any, where: str) -> GamepadState:
    if not isinstance(v, dict):
        raise ProtocolError("invalid", f"{where}: expected an object")
    _keys(v, {"profiles", "mapping", "buttons", "axes"}, set(), where)
    profiles = v["profiles"]
    if not isinstance(profiles, list) or len(profiles) > 8:
        raise ProtocolError("invalid", f"{where}.profiles: expected <= 8 strings")
    buttons = v["buttons"]
    if not isinstance(buttons, list) or len(buttons) > MAX_BUTTONS:
        raise ProtocolError("invalid", f"{where}.buttons: expected <= {MAX_BUTTONS} buttons")
    parsed_buttons: list[tuple[bool, bool, float]] = []
    for i, b in enumerate(buttons):
        w = f"{where}.buttons[{i}]"
        if not (isinstance(b, list) and len(b) == 3 and all(isinstance(x, bool) for x in b[:2])):
            raise ProtocolError("invalid", f"{w}: expected [pressed, touched, value]")
        parsed_buttons.append((b[0], b[1], _num(b[2], f"{w}[2]", 0.0, 1.0)))
    axes = v["axes"]
    if not isinstance(axes, list) or len(axes) > MAX_AXES:
        raise ProtocolError("invalid", f"{where}.axes: expected <= {MAX_AXES} numbers")
    return GamepadState(
        profiles=[_str(p, f"{where}.profiles[{i}]", 64) for i, p in enumerate(profiles)],
        mapping=_str(v["mapping"], f"{where}.mapping", 32),
        buttons=parsed_buttons,
        axes=[_num(a, f"{where}.axes[{i}]", -1.0, 1.0) for i, a in enumerate(axes)],
    )


def _parse_hand(v: Any, where: str) -> HandXR:
    if not isinstance(v, dict):
        raise ProtocolError("invalid", f"{where}: expected an object")
    _keys(v, {"wrist"}, set(TIP_JOINTS), where)
    return HandXR(
        wrist=_parse_pose_entry(v["wrist"], f"{where}.wrist"),
        tips={k: _vec(p, 3, f"{where}.{k}", MAX_POSITION_M) for k, p in v.items() if k != "wrist"},
    )


def _parse_pose(obj: dict[str, Any]) -> PoseFrame:
    _keys(
        obj,
        {"v", "type", "seq", "t_ms", "sent_ms", "poses"},
        {"rtt_ms", "inputs", "hands", "view_rx"},
        "pose",
    )
    poses = obj["poses"]
    if not isinstance(poses, dict):
        raise ProtocolError("invalid", "pose.poses: expected an object")
    _keys(poses, set(), set(WEBXR_TRACKERS), "pose.poses")
    inputs = obj.get("inputs", {})
    if not isinstance(inputs, dict):
        raise ProtocolError("invalid", "pose.inputs: expected an object")
    _keys(inputs, set(), set(SIDES), "pose.inputs")
    hands = obj.get("hands", {})
    if not isinstance(hands, dict):
        raise ProtocolError("invalid", "pose.hands: expected an object")
    _keys(hands, set(), set(SIDES), "pose.hands")
    both = sorted(hands.keys() & (poses.keys() | inputs.keys()))
    if both:
        raise ProtocolError(
            "invalid", f"pose.hands.{both[0]}: that side is also a controller (poses/inputs)"
        )
    rtt = obj.get("rtt_ms")
    return PoseFrame(
        seq=_int(obj["seq"], "pose.seq"),
        t_ms=_num(obj["t_ms"], "pose.t_ms"),
        sent_ms=_num(obj["sent_ms"], "pose.sent_ms"),
        rtt_ms=None if rtt is None else _num(rtt, "pose.rtt_ms", 0.0, 60_000.0),
        poses_xr={k: _parse_pose_entry(v, f"pose.poses.{k}") for k, v in poses.items()},
        inputs={k: _parse_gamepad(v, f"pose.inputs.{k}") for k, v in inputs.items()},  # type: ignore[misc]
        hands_xr={k: _parse_hand(v, f"pose.hands.{k}") for k, v in hands.items()},  # type: ignore[misc]
        view_rx=_int(obj["view_rx"], "pose.view_rx") if "view_rx" in obj else None,
    )


_PARSERS = {
    "hello": _parse_hello,
    "ping": _parse_ping,
    "pose": _parse_pose,
    "display": _parse_display,
}


# --------------------------------------------------------------------------- replies


def reply(kind: str, **body: Any) -> str:
    """A gateway -> page frame as JSON text."""
    return json.dumps({"v": PROTOCOL_VERSION, "type": kind, **body}, allow_nan=False)


# --------------------------------------------------------------------------- input mapping


@dataclass(frozen=True)
class GamepadLayout:
    """Names of the xr-standard Gamepad slots of one controller family, per side.

    ``None`` marks a slot the controller does not have (the Touch controllers' touchpad).
    Axis names ending in ``_y`` are negated so that forward/up is +1 (OpenXR's convention).
    """

    buttons: Mapping[str, Sequence[str | None]]
    axes: Sequence[str | None]


XR_STANDARD_AXES = ("touchpad_x", "touchpad_y", "thumbstick_x", "thumbstick_y")
GAMEPAD_LAYOUTS: dict[str, GamepadLayout] = {
    # Meta Quest Touch / Touch Plus / Touch Pro, Pico 4 (xr-standard: trigger, squeeze,
    # (no touchpad), thumbstick, then A/B or X/Y, then the thumbrest).
    "quest_touch": GamepadLayout(
        buttons={
            "left": ("trigger", "grip", None, "thumbstick", "x", "y", "thumbrest"),
            "right": ("trigger", "grip", None, "thumbstick", "a", "b", "thumbrest"),
        },
        axes=(None, None, "thumbstick_x", "thumbstick_y"),
    ),
    # Any other xr-standard controller: the standard slots only.
    "webxr_generic": GamepadLayout(
        buttons={
            "left": ("trigger", "grip", "touchpad", "thumbstick"),
            "right": ("trigger", "grip", "touchpad", "thumbstick"),
        },
        axes=XR_STANDARD_AXES,
    ),
}
"""Gamepad layouts this source can name, by ``ControllerInput.layout`` name."""

ANALOG_BUTTONS = {"trigger": "trigger", "grip": "grip"}
"""Buttons whose ``value`` is also reported as an axis (button name -> axis name)."""


def layout_for_profiles(
    profiles: Sequence[str], profile_layouts: Mapping[str, str], default_layout: str
) -> str:
    """The layout of the first of the input source's ``profiles`` (most specific first) that
    ``profile_layouts`` names, else ``default_layout``."""
    for p in profiles:
        if p in profile_layouts:
            return profile_layouts[p]
    return default_layout


def controller_input_from_gamepad(side: Side, pad: GamepadState, layout: str) -> ControllerInput:
    """Name a WebXR Gamepad's buttons and axes with ``layout`` (see :data:`GAMEPAD_LAYOUTS`).

    Buttons give ``pressed``; ``trigger`` and ``grip`` also give their analog value as axes
    [0..1]; thumbstick/touchpad ``_y`` axes are negated (+1 = pushed forward). Slots beyond
    what the gamepad reports are absent; slots beyond the layout's names are ignored.
    """
    spec = GAMEPAD_LAYOUTS[layout]
    buttons: dict[str, bool] = {}
    axes: dict[str, float] = {}
    for name, b in zip(spec.buttons[side], pad.buttons, strict=False):
        if name is None:
            continue
        pressed, _touched, value = b
        buttons[name] = pressed
        if name in ANALOG_BUTTONS:
            axes[ANALOG_BUTTONS[name]] = value
    for name, a in zip(spec.axes, pad.axes, strict=False):
        if name is None:
            continue
        axes[name] = 0.0 - a if name.endswith("_y") else a
    return ControllerInput(side=side, layout=layout, buttons=buttons, axes=axes)


def poses_to_zup(frame: PoseFrame) -> dict[str, Pose]:
    """The frame's poses converted to the z-up VR world frame (see ``webxr_frames``)."""
    return {name: pose_xr_to_zup(p, q) for name, (p, q) in frame.poses_xr.items()}


def hands_to_zup(frame: PoseFrame) -> dict[Side, HandJoints]:
    """The frame's tracked hands in the z-up VR world frame (both sides of the wrist pose
    re-expressed, the fingertips' positions converted, see ``webxr_frames``)."""
    return {
        side: HandJoints(
            wrist=pose_xr_to_zup(*hand.wrist),
            tips_m={k: position_xr_to_zup(p) for k, p in hand.tips.items()},
        )
        for side, hand in frame.hands_xr.items()
    }
