"""Every message astro-teleop puts on the wire, and the one msgpack codec for them.

Wire format (language-neutral, see README "Messages"): each message is one msgpack **map**
with string keys. Two keys are always present:

- ``"type"``: the message type tag (``"trackers"``, ``"joint_state"``, ...), see ``MESSAGE_TYPES``.
- ``"schema"``: the schema version, :data:`SCHEMA_VERSION`. A decoder rejects other versions.

and the remaining keys are the dataclass fields below, with nested dataclasses as nested maps,
lists as msgpack arrays, ``bytes`` as msgpack ``bin``, and floats as msgpack floats (ints are
accepted where a float is expected). Every message starts with a :class:`Header`: a
per-publisher sequence number and three timestamps that let each stage's latency be measured
end to end.

Decoding is strict: unknown type, wrong schema, missing or unknown fields, wrong types,
non-finite numbers or inconsistent array lengths raise :class:`MessageError`. Services drop and
count such messages (:class:`DropCounter`), they never crash on them.

Conventions: SI units (m, rad, s, rad/s); timestamps are integer nanoseconds of the UNIX
epoch (``time.time_ns()``) on the clock of the machine that wrote them (keep machines in NTP/PTP
sync to compare across them); quaternions are ``[x, y, z, w]`` (Hamilton, unit norm);
poses are expressed in the frame named by the message (``robot_base``: x forward, y left, z up).
"""

from __future__ import annotations

import dataclasses
import math
import secrets
import threading
import time
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, get_args, get_origin, get_type_hints

import msgpack

SCHEMA_VERSION = 2
"""Bumped on any incompatible change of a message below. 2: ``JointCommand.state_seq``."""

MAX_MESSAGE_BYTES = 1 << 20
"""Larger payloads are rejected before decoding [bytes]."""

QUATERNION_NORM_TOLERANCE = 1e-3
"""Quaternions with ``abs(norm - 1)`` above this are rejected, never normalised [1]."""

TrackerName = Literal["head", "left", "right", "waist"]
TRACKER_NAMES: tuple[TrackerName, ...] = get_args(TrackerName)
"""The trackers, in the order services list them."""
Side = Literal["left", "right"]
JointSetName = Literal["left_arm", "right_arm", "head", "torso"]
"""The joint sets an operator engages (clutches in); which joints each holds is the robot's."""
BridgeMode = Literal["following", "holding", "disconnected", "fault"]
FrameName = Literal["robot_base"]
ImageEncoding = Literal["jpeg"]
MAX_IMAGE_SIDE_PX = 8192
"""Images wider or taller than this are rejected (``image_size_invalid``) [px]."""
JPEG_MAGIC = b"\xff\xd8\xff"
"""Every JPEG starts with the SOI marker and the next marker's 0xFF."""


class MessageError(ValueError):
    """A payload that is not a valid astro-teleop message.

    Attributes:
        field: the offending path (``trackers[0].pose.orientation_xyzw``).
        reason: what is wrong, for logs.
        code: the rejection reason as a counter name (``missing_field``, ``quaternion_not_unit``,
            ...): receivers count every rejection under it.
    """

    def __init__(self, field_path: str, reason: str, code: str = "invalid") -> None:
        self.field = field_path
        self.reason = reason
        self.code = code
        super().__init__(f"{field_path}: {reason}" if field_path else reason)


def now_ns() -> int:
    """Wall-clock time [ns since the UNIX epoch], the clock of every timestamp on the wire."""
    return time.time_ns()


@dataclass
class Header:
    """Common to every message.

    Attributes:
        seq: per-publisher sequence number, +1 per message, starting at 0 [count].
        stamp_ns: when this message was sent [ns].
        origin_ns: when the oldest measurement this message derives from was sensed [ns]
            (a tracker frame's headset pose sample for a joint command), so
            ``receive time - origin_ns`` is the end-to-end latency up to this stage.
        source: publisher id, ``"<service>/<instance>"`` (e.g. ``"ik/astro-1"``).
        run_id: random id of this publisher's run: a restarted publisher starts again at
            ``seq`` 0 with a new ``run_id``, so receivers order messages per
            ``(source, run_id)`` and never take a restart for a replay, or the reverse.
    """

    seq: int = 0
    stamp_ns: int = 0
    origin_ns: int = 0
    source: str = ""
    run_id: int = 0


@dataclass
class Pose:
    """A rigid transform: ``position_m`` [m] and unit quaternion ``orientation_xyzw``."""

    position_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    orientation_xyzw: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 1.0])

    _lengths: ClassVar[dict[str, int]] = {"position_m": 3, "orientation_xyzw": 4}

    def _check_wire(self, path: str) -> None:
        """A decoded pose's quaternion is unit within :data:`QUATERNION_NORM_TOLERANCE`."""
        x, y, z, w = self.orientation_xyzw
        norm = math.sqrt(x * x + y * y + z * z + w * w)
        where = f"{path}.orientation_xyzw".lstrip(".")
        if norm < 0.5:
            raise MessageError(where, "zero quaternion", "quaternion_zero")
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            raise MessageError(where, f"norm {norm:.6g} is not 1", "quaternion_not_unit")


@dataclass
class TrackerPose:
    """One 6-DoF tracker sample in the robot base frame (after the gateway's calibration).

    Attributes:
        name: which tracker: ``head`` (headset), ``left``/``right`` (controllers), ``waist``.
        pose: tracker pose in the frame of the enclosing message.
        valid: false while the tracker is not tracked (occluded, off); receivers hold then.
        sensed_ns: when the VR runtime sampled it [ns].
    """

    name: TrackerName
    pose: Pose
    valid: bool = True
    sensed_ns: int = 0


@dataclass
class ControllerInput:
    """Raw controller input, for recording and for clients that map input themselves.

    Attributes:
        side: ``left`` or ``right``.
        layout: controller layout name (``quest_touch``, ``index``, ``vive_wand``, ``scripted``).
        buttons: pressed state, keyed by the layout button names (``trigger``, ``grip``, ``a``).
        axes: analog values, keyed by name (``trigger`` 0..1, ``thumbstick_x`` -1..1, ...) [1].
    """

    side: Side
    layout: str = "scripted"
    buttons: dict[str, bool] = field(default_factory=dict)
    axes: dict[str, float] = field(default_factory=dict)


@dataclass
class GraspIntent:
    """What the operator asks one hand to do.

    Attributes:
        side: ``left`` or ``right``.
        grasp_type: one of the robot config's grasp types (``power``, ``pinch``, ...).
        closure: 0 = open, 1 = closed [1].
    """

    side: Side
    grasp_type: str = "power"
    closure: float = 0.0


@dataclass
class OperatorState:
    """The operator's intent, as mapped by the gateway from buttons and axes.

    Attributes:
        enabled: deadman held; false holds the whole robot.
        engaged_sets: joint sets the trackers currently command (clutched in): any of
            ``left_arm``, ``right_arm``, ``head``, ``torso``; the others hold.
        grasps: one intent per hand.
        hand_lock: hold the current relative pose between the hands (two-handed pick-up).
        calibrated: the tracker poses are calibrated into the robot frame.
        episode: number of the learning episode the operator marked as in progress, 0 while
            none is (the ``episode`` action toggles it; the gateway numbers episodes 1, 2, ...
            per run). A change of value is an episode boundary: ``N -> 0`` ends episode N,
            ``0 -> N`` starts it, ``N -> M`` ends N and starts M (a frame in between lost).
            Non-negative (``episode_negative``).
    """

    enabled: bool = False
    engaged_sets: list[JointSetName] = field(default_factory=list)
    grasps: list[GraspIntent] = field(default_factory=list)
    hand_lock: bool = False
    calibrated: bool = False
    episode: int = 0

    def _check_wire(self, path: str) -> None:
        """A decoded operator state's episode number is not negative."""
        if self.episode < 0:
            where = f"{path}.episode".lstrip(".")
            raise MessageError(where, f"{self.episode} is negative", "episode_negative")


@dataclass
class TrackerFrame:
    """Gateway -> IK server, at the tracker rate (default 90 Hz). Key ``.../trackers``.

    Attributes:
        frame: frame of every tracker pose (``robot_base``).
        trackers: the four tracker samples (a missing tracker is simply absent).
        controllers: raw input of each controller.
        operator: the mapped operator intent.
    """

    TYPE: ClassVar[str] = "trackers"
    header: Header
    trackers: list[TrackerPose]
    controllers: list[ControllerInput] = field(default_factory=list)
    operator: OperatorState = field(default_factory=OperatorState)
    frame: FrameName = "robot_base"


@dataclass
class GraspState:
    """Measured state of one hand: ``grasp_type`` and ``closure`` 0..1 [1]."""

    side: Side
    grasp_type: str = "power"
    closure: float = 0.0


@dataclass
class JointState:
    """Robot bridge -> everyone, at the robot rate (default 500 Hz). Key ``.../joint_state``.

    Attributes:
        names: actuated joint names, in the order of every array below.
        position_rad: measured joint positions [rad].
        velocity_rad_s: measured joint velocities [rad/s].
        mode: ``following`` commands, ``holding`` (watchdog or no command yet),
            ``disconnected`` or ``fault``.
        grasps: measured state of each hand.
        last_command_seq: ``header.seq`` of the last joint command applied (-1: none).
        command_latency_ms: age of the last applied command at application,
            ``apply time - command header.stamp_ns`` [ms] (-1: none).
        end_to_end_latency_ms: ``apply time - command header.origin_ns``: from tracker sensing to
            the robot applying it [ms] (-1: none).
    """

    TYPE: ClassVar[str] = "joint_state"
    header: Header
    names: list[str]
    position_rad: list[float]
    velocity_rad_s: list[float]
    mode: BridgeMode = "holding"
    grasps: list[GraspState] = field(default_factory=list)
    last_command_seq: int = -1
    command_latency_ms: float = -1.0
    end_to_end_latency_ms: float = -1.0

    _same_length: ClassVar[tuple[str, ...]] = ("names", "position_rad", "velocity_rad_s")


@dataclass
class JointCommand:
    """IK server -> robot bridge, at the control rate (default 250 Hz). Key ``.../joint_command``.

    Attributes:
        names: joint names, in the order of the arrays below.
        position_rad: commanded joint positions [rad] (within limits by construction).
        velocity_rad_s: commanded joint velocities (feed-forward) [rad/s].
        source_seq: ``header.seq`` of the tracker frame this command was computed from (-1: none).
        state_seq: ``header.seq`` of the joint state the IK's step started from, the latest
            it had accepted (-1: none), so a recording says which one it was (``rerun``).
    """

    TYPE: ClassVar[str] = "joint_command"
    header: Header
    names: list[str]
    position_rad: list[float]
    velocity_rad_s: list[float]
    source_seq: int = -1
    state_seq: int = -1

    _same_length: ClassVar[tuple[str, ...]] = ("names", "position_rad", "velocity_rad_s")


@dataclass
class GraspCommand:
    """IK server -> robot bridge, whenever the operator's grasp intent changes and at 10 Hz.

    Key ``.../grasp_command``.
    """

    TYPE: ClassVar[str] = "grasp_command"
    header: Header
    grasps: list[GraspIntent]


@dataclass
class PairDistance:
    """Signed distance between two collision shapes [m] (negative in penetration)."""

    a: str
    b: str
    distance_m: float


@dataclass
class TaskTarget:
    """The target a task is servoing to, in the robot base frame (for previews and logs)."""

    task: str
    pose: Pose
    error: float = 0.0


@dataclass
class IkPreview:
    """IK server -> preview, at up to 60 Hz: the solution being commanded. Key ``.../ik/preview``.

    Attributes:
        names / position_rad: the IK solution [rad].
        targets: the active task targets.
        near_pairs: collision pairs within the barrier's activation distance.
        operator: the operator state the solution was computed with.
    """

    TYPE: ClassVar[str] = "ik_preview"
    header: Header
    names: list[str]
    position_rad: list[float]
    targets: list[TaskTarget] = field(default_factory=list)
    near_pairs: list[PairDistance] = field(default_factory=list)
    operator: OperatorState = field(default_factory=OperatorState)

    _same_length: ClassVar[tuple[str, ...]] = ("names", "position_rad")


@dataclass
class StageLatency:
    """Latency statistics of one stage over the last diagnostics window [ms]."""

    stage: str
    p50_ms: float
    p99_ms: float
    max_ms: float
    count: int


@dataclass
class Diagnostics:
    """Any service -> monitoring, at 2 Hz. Key ``.../<service>/diagnostics``.

    Attributes:
        service: ``gateway``, ``ik``, ``bridge`` or ``preview``.
        rate_hz: achieved main-loop rate over the window [Hz].
        latencies: per-stage latency (e.g. ``trackers->ik``, ``ik_solve``, ``command->apply``,
            ``end_to_end``).
        counters: monotonic counters (``dropped_malformed``, ``ik_failures``, ...).
        values: current scalar readings (``min_distance_m``, ``active_pairs``...).
        status: short human-readable state.
        leases: who holds each leased key this service consumes (``trackers`` at the IK,
            ``joint_command`` at the bridge...): ``"<source> run <run_id>"`` or ``nobody``,
            with the last refused run in parentheses.
    """

    TYPE: ClassVar[str] = "diagnostics"
    header: Header
    service: str
    rate_hz: float = 0.0
    latencies: list[StageLatency] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=dict)
    values: dict[str, float] = field(default_factory=dict)
    status: str = ""
    leases: dict[str, str] = field(default_factory=dict)


@dataclass
class CameraFrame:
    """Robot bridge -> operator, preview, recorder: one compressed image of a robot camera, at
    the camera's rate (the simulator's head camera: 15-30 Hz). Key ``.../camera/<name>``.

    Timestamps: ``header.stamp_ns`` **and** ``header.origin_ns`` are the image's capture time
    (when the sensor exposed it, or the simulator took the robot state it rendered), not the
    send time: image consumers align images by capture time (as ROS image stamps do). The
    capture time in ms modulo 2^32 is also drawn into the image's top-left corner
    (:mod:`astro_teleop.common.frame_stamp`), so a display can measure glass-to-glass latency.
    The bridge reports capture -> sent as its ``camera_capture->sent`` latency.

    Attributes:
        name: the camera (``head``), as in the key.
        width / height: image size [px], 1..8192 (``image_size_invalid``).
        encoding: ``jpeg`` (baseline JFIF, what every browser decodes).
        data: the encoded image (msgpack ``bin``); must start with the JPEG SOI marker
            (``not_jpeg``).
    """

    TYPE: ClassVar[str] = "camera_frame"
    header: Header
    name: str
    width: int
    height: int
    encoding: ImageEncoding = "jpeg"
    data: bytes = b""

    def _check_wire(self, path: str) -> None:
        """A decoded frame's size is plausible and its data is a JPEG."""
        for name in ("width", "height"):
            v = getattr(self, name)
            if not 1 <= v <= MAX_IMAGE_SIDE_PX:
                raise MessageError(
                    f"{path}.{name}".lstrip("."),
                    f"{v} px is not in 1..{MAX_IMAGE_SIDE_PX}",
                    "image_size_invalid",
                )
        if not self.data.startswith(JPEG_MAGIC):
            raise MessageError(
                f"{path}.data".lstrip("."), "data is not a JPEG (no SOI marker)", "not_jpeg"
            )


Message = (
    TrackerFrame | JointState | JointCommand | GraspCommand | IkPreview | Diagnostics | CameraFrame
)

MESSAGE_TYPES: dict[str, type] = {
    cls.TYPE: cls
    for cls in (
        TrackerFrame,
        JointState,
        JointCommand,
        GraspCommand,
        IkPreview,
        Diagnostics,
        CameraFrame,
    )
}


# --------------------------------------------------------------------------- codec

_SPECS: dict[type, tuple[tuple[str, Any], ...]] = {}


def _spec(cls: type) -> tuple[tuple[str, Any], ...]:
    """(field name, type hint) of each field of ``cls``, computed once.

    Every field is required on the wire, also those with a default in Python: a sender that
    leaves one out is not speaking this schema."""
    spec = _SPECS.get(cls)
    if spec is None:
        hints = get_type_hints(cls)
        spec = tuple((f.name, hints[f.name]) for f in dataclasses.fields(cls))
        _SPECS[cls] = spec
    return spec


_SCALARS = (float, int, str, bool, bytes, type(None))
_FIELD_NAMES: dict[type, tuple[str, ...]] = {}


def _field_names(cls: type) -> tuple[str, ...]:
    names = _FIELD_NAMES.get(cls)
    if names is None:
        names = _FIELD_NAMES[cls] = tuple(f.name for f in dataclasses.fields(cls))
    return names


def _to_wire(obj: Any) -> Any:
    if type(obj) in _SCALARS:
        return obj
    if dataclasses.is_dataclass(obj):
        return {name: _to_wire(getattr(obj, name)) for name in _field_names(type(obj))}
    if isinstance(obj, list | tuple):
        # Schema lists are homogeneous: a list of scalars goes to msgpack as it is.
        if obj and type(obj[0]) in _SCALARS:
            return obj
        return [_to_wire(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _to_wire(v) for k, v in obj.items()}
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return obj.tolist()
    return obj


def encode(msg: Any) -> bytes:
    """Encode a message dataclass to msgpack bytes (adds ``type`` and ``schema``)."""
    tag = getattr(type(msg), "TYPE", None)
    if tag not in MESSAGE_TYPES:
        raise MessageError("", f"not a message type: {type(msg).__name__}")
    body = _to_wire(msg)
    body["type"] = tag
    body["schema"] = SCHEMA_VERSION
    return msgpack.packb(body, use_bin_type=True)


# --------------------------------------------------------------------------- strict decoding
# Each field's type hint is turned once into a checker ``(value, path) -> value``, so decoding
# a message walks precomputed closures instead of inspecting ``typing`` at every field (a
# TrackerFrame at 90 Hz and a JointCommand at 500 Hz are decoded on the control path).

_Checker = typing.Callable[[Any, str], Any]


def _float_list(value: list[Any], path: str) -> list[float]:
    """Fast path of ``list[float]`` (joint arrays at 500 Hz): exact int/float, all finite."""
    out = []
    for i, v in enumerate(value):
        t = type(v)
        if t is not float and t is not int:
            raise MessageError(f"{path}[{i}]", f"expected a number, got {t.__name__}", "wrong_type")
        f = float(v)
        if f - f != 0.0:  # inf - inf and nan - nan are nan
            raise MessageError(f"{path}[{i}]", f"non-finite number {f}", "non_finite")
        out.append(f)
    return out


def _check_float(value: Any, path: str) -> float:
    t = type(value)
    if t is not float and (t is bool or not isinstance(value, int | float)):
        raise MessageError(path, f"expected a number, got {t.__name__}", "wrong_type")
    value = float(value)
    if value - value != 0.0:  # inf - inf and nan - nan are nan
        raise MessageError(path, f"non-finite number {value}", "non_finite")
    return value


def _check_int(value: Any, path: str) -> int:
    if type(value) is not int:
        raise MessageError(path, f"expected an integer, got {type(value).__name__}", "wrong_type")
    return value


def _check_bool(value: Any, path: str) -> bool:
    if not isinstance(value, bool):
        raise MessageError(path, f"expected a boolean, got {type(value).__name__}", "wrong_type")
    return value


def _check_str(value: Any, path: str) -> str:
    if not isinstance(value, str):
        raise MessageError(path, f"expected a string, got {type(value).__name__}", "wrong_type")
    return value


def _check_bytes(value: Any, path: str) -> bytes:
    if type(value) is not bytes:
        raise MessageError(
            path, f"expected binary data (msgpack bin), got {type(value).__name__}", "wrong_type"
        )
    return value


def _check_str_list(value: list[Any], path: str) -> list[str]:
    for i, v in enumerate(value):
        if type(v) is not str:
            _check_str(v, f"{path}[{i}]")
    return list(value)


_SCALAR_CHECKERS: dict[Any, _Checker] = {
    float: _check_float,
    int: _check_int,
    bool: _check_bool,
    str: _check_str,
    bytes: _check_bytes,
}
_CHECKERS: dict[Any, _Checker] = {}


def _checker(hint: Any) -> _Checker:
    """The checker of one type hint, built once."""
    chk = _CHECKERS.get(hint)
    if chk is None:
        chk = _CHECKERS[hint] = _build_checker(hint)
    return chk


def _need(value: Any, kind: type, path: str, what: str) -> None:
    if not isinstance(value, kind):
        raise MessageError(path, f"expected {what}, got {type(value).__name__}", "wrong_type")


def _build_checker(hint: Any) -> _Checker:
    scalar = _SCALAR_CHECKERS.get(hint)
    if scalar is not None:
        return scalar
    origin = get_origin(hint)
    if origin is Literal:
        choices = get_args(hint)
        allowed = frozenset(choices)

        def check_literal(value: Any, path: str) -> Any:
            if type(value) is not str or value not in allowed:
                raise MessageError(path, f"{value!r} not one of {list(choices)}", "unknown_value")
            return value

        return check_literal
    if origin in (typing.Union, types.UnionType):
        options = get_args(hint)

        def check_union(value: Any, path: str) -> Any:
            for arg in options:
                try:
                    return _checker(arg)(value, path)
                except MessageError:
                    continue
            raise MessageError(path, f"unexpected value {value!r}", "wrong_type")

        return check_union
    if dataclasses.is_dataclass(hint):
        cls = typing.cast(type, hint)

        def check_dataclass(value: Any, path: str) -> Any:
            _need(value, dict, path, "a map")
            return _from_wire(cls, value, path)

        return check_dataclass
    if origin is list:
        (item,) = get_args(hint)
        if item is float:

            def check_float_list(value: Any, path: str) -> list[float]:
                _need(value, list, path, "an array")
                return _float_list(value, path)

            return check_float_list
        if item is str:

            def check_str_list(value: Any, path: str) -> list[str]:
                _need(value, list, path, "an array")
                return _check_str_list(value, path)

            return check_str_list

        def check_list(value: Any, path: str) -> list[Any]:
            _need(value, list, path, "an array")
            item_check = _checker(item)
            return [item_check(v, f"{path}[{i}]") for i, v in enumerate(value)]

        return check_list
    if origin is dict:
        _, val_hint = get_args(hint)

        def check_dict(value: Any, path: str) -> dict[str, Any]:
            _need(value, dict, path, "a map")
            val_check = _checker(val_hint)
            out = {}
            for k, v in value.items():
                if not isinstance(k, str):
                    raise MessageError(path, f"map key {k!r} is not a string", "wrong_type")
                out[k] = val_check(v, f"{path}.{k}")
            return out

        return check_dict

    def unsupported(value: Any, path: str) -> Any:  # pragma: no cover
        raise MessageError(path, f"unsupported field type {hint!r}")

    return unsupported


@dataclass(frozen=True)
class _Plan:
    """How to decode one dataclass: its fields' checkers and its length rules, built once."""

    fields: tuple[tuple[str, _Checker], ...]
    names: frozenset[str]
    lengths: tuple[tuple[str, int], ...]
    same_length: tuple[str, ...]
    check_wire: bool


_PLANS: dict[type, _Plan] = {}


def _plan(cls: type) -> _Plan:
    plan = _PLANS.get(cls)
    if plan is None:
        spec = _spec(cls)
        plan = _PLANS[cls] = _Plan(
            fields=tuple((name, _checker(hint)) for name, hint in spec),
            names=frozenset(name for name, _ in spec),
            lengths=tuple(getattr(cls, "_lengths", {}).items()),
            same_length=tuple(getattr(cls, "_same_length", ())),
            check_wire=callable(getattr(cls, "_check_wire", None)),
        )
    return plan


def _from_wire(cls: type, data: Mapping[str, Any], path: str) -> Any:
    plan = _plan(cls)
    if len(data) > len(plan.fields) or not plan.names.issuperset(data):
        unknown = [k for k in data if k not in plan.names]
        raise MessageError(f"{path}.{unknown[0]}".lstrip("."), "unknown field", "unknown_field")
    kwargs = {}
    prefix = f"{path}." if path else ""
    for name, check in plan.fields:
        try:
            value = data[name]
        except KeyError:
            raise MessageError(f"{prefix}{name}", "missing field", "missing_field") from None
        kwargs[name] = check(value, prefix + name)
    for name, n in plan.lengths:
        if len(kwargs[name]) != n:
            raise MessageError(f"{prefix}{name}", f"expected {n} items", "wrong_length")
    if plan.same_length:
        lengths = {name: len(kwargs[name]) for name in plan.same_length}
        if len(set(lengths.values())) > 1:
            raise MessageError(path or cls.TYPE, f"array lengths differ: {lengths}", "wrong_length")
    obj = cls(**kwargs)
    if plan.check_wire:
        obj._check_wire(path)
    return obj


# --------------------------------------------------------------------------- fast decoding
# The checkers above build a path string for every field they visit, so that an error can name
# where it is. A valid message needs none of that. Each class therefore also gets a decoder
# generated from its type hints: straight-line code, the scalar checks inline, no path. It
# accepts exactly what the checkers accept (``tests/test_messages.py`` compares the two on
# mutated messages); whenever it refuses anything, ``decode`` runs the checkers, whose
# MessageError names the field, so errors are unchanged.


class _RefusedError(Exception):
    """A fast decoder refused a value: the checkers take over to say where and why."""


def _fast_floats(value: Any) -> list[float]:
    if type(value) is not list:
        raise _RefusedError
    out = []
    for v in value:
        t = type(v)
        if t is not float:
            if t is not int:
                raise _RefusedError
            v = float(v)
        if v - v != 0.0:  # inf and nan
            raise _RefusedError
        out.append(v)
    return out


def _fast_strs(value: Any) -> list[str]:
    if type(value) is not list:
        raise _RefusedError
    for v in value:
        if type(v) is not str:
            raise _RefusedError
    return list(value)


_FAST: dict[type, typing.Callable[[Any], Any]] = {}


def _fast_decoder(cls: type) -> typing.Callable[[Any], Any]:
    """The generated decoder of ``cls`` (wire map -> instance; raises on anything invalid)."""
    fn = _FAST.get(cls)
    if fn is None:
        fn = _FAST[cls] = _generate_fast_decoder(cls)
    return fn


def _fast_value(hint: Any, expr: str, env: dict[str, Any], lines: list[str], var: str) -> None:
    """Append the lines that check ``expr`` against ``hint`` and bind the result to ``var``."""
    add = lines.append
    if hint is float:
        add(f"    {var} = {expr}")
        add(f"    if type({var}) is not float:")
        add(f"        if type({var}) is not int: raise _RefusedError")
        add(f"        {var} = float({var})")
        add(f"    if {var} - {var} != 0.0: raise _RefusedError")
    elif hint in (int, bool, str, bytes):
        add(f"    {var} = {expr}")
        add(f"    if type({var}) is not {hint.__name__}: raise _RefusedError")
    elif get_origin(hint) is Literal:
        env[f"{var}_allowed"] = frozenset(get_args(hint))
        add(f"    {var} = {expr}")
        add(f"    if type({var}) is not str or {var} not in {var}_allowed: raise _RefusedError")
    elif dataclasses.is_dataclass(hint):
        env[f"{var}_decode"] = _fast_decoder(typing.cast(type, hint))
        add(f"    {var} = {var}_decode({expr})")
    elif get_origin(hint) is list and get_args(hint)[0] is float:
        add(f"    {var} = _fast_floats({expr})")
    elif get_origin(hint) is list and get_args(hint)[0] is str:
        add(f"    {var} = _fast_strs({expr})")
    elif get_origin(hint) is list:
        env[f"{var}_item"] = _fast_item(get_args(hint)[0])
        add(f"    {var} = {expr}")
        add(f"    if type({var}) is not list: raise _RefusedError")
        add(f"    {var} = [{var}_item(v) for v in {var}]")
    elif get_origin(hint) is dict:
        env[f"{var}_item"] = _fast_item(get_args(hint)[1])
        add(f"    {var} = {expr}")
        add(f"    if type({var}) is not dict: raise _RefusedError")
        add(f"    for k in {var}:")
        add("        if type(k) is not str: raise _RefusedError")
        add(f"    {var} = {{k: {var}_item(v) for k, v in {var}.items()}}")
    else:  # unions and anything rarer: the checker itself, its error turned into a refusal
        env[f"{var}_check"] = _checker(hint)
        add(f"    {var} = {var}_check({expr}, '')")


def _fast_env(**extra: Any) -> dict[str, Any]:
    """The names a generated decoder's source refers to."""
    return {"_RefusedError": _RefusedError, "_fast_floats": _fast_floats,
            "_fast_strs": _fast_strs, **extra}  # fmt: skip


def _fast_item(hint: Any) -> typing.Callable[[Any], Any]:
    """A one-value fast check of ``hint`` (list items, map values)."""
    env = _fast_env()
    lines = ["def item(x):"]
    _fast_value(hint, "x", env, lines, "v")
    lines.append("    return v")
    exec("\n".join(lines), env)  # source built above from type hints only
    return typing.cast(typing.Callable[[Any], Any], env["item"])


def _generate_fast_decoder(cls: type) -> typing.Callable[[Any], Any]:
    plan = _plan(cls)
    env = _fast_env(cls=cls, names=plan.names)
    lines = [
        "def decode_fast(d):",
        "    if type(d) is not dict or d.keys() != names: raise _RefusedError",
    ]
    hints = dict(_spec(cls))
    for i, (name, _) in enumerate(plan.fields):
        _fast_value(hints[name], f"d[{name!r}]", env, lines, f"f{i}")
    for name, n in plan.lengths:
        i = [f for f, _ in plan.fields].index(name)
        lines.append(f"    if len(f{i}) != {n}: raise _RefusedError")
    if plan.same_length:
        idx = [[f for f, _ in plan.fields].index(name) for name in plan.same_length]
        lens = ", ".join(f"len(f{i})" for i in idx)
        lines.append(f"    if len({{{lens}}}) > 1: raise _RefusedError")
    args = ", ".join(f"{name}=f{i}" for i, (name, _) in enumerate(plan.fields))
    lines.append(f"    obj = cls({args})")
    if plan.check_wire:
        lines.append("    obj._check_wire('')")
    lines.append("    return obj")
    exec("\n".join(lines), env)  # source built above from type hints only
    return typing.cast(typing.Callable[[Any], Any], env["decode_fast"])


def decode(payload: bytes | bytearray | memoryview, expected: type | None = None) -> Any:
    """Decode msgpack bytes into a message dataclass; raise :class:`MessageError` if invalid.

    Args:
        payload: the bytes received.
        expected: if given, the message must be of this class.
    """
    if len(payload) > MAX_MESSAGE_BYTES:
        raise MessageError(
            "", f"payload of {len(payload)} bytes exceeds {MAX_MESSAGE_BYTES}", "too_large"
        )
    try:
        data = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated exception types
        raise MessageError("", f"not msgpack: {exc}", "not_msgpack") from None
    if not isinstance(data, dict):
        raise MessageError("", f"expected a msgpack map, got {type(data).__name__}", "not_a_map")
    tag = data.pop("type", None)
    schema = data.pop("schema", None)
    cls = MESSAGE_TYPES.get(tag) if isinstance(tag, str) else None
    if cls is None:
        raise MessageError(
            "type", f"unknown message type {tag!r}; known: {sorted(MESSAGE_TYPES)}", "unknown_type"
        )
    if type(schema) is not int or schema != SCHEMA_VERSION:
        raise MessageError(
            "schema", f"schema {schema!r} is not the integer {SCHEMA_VERSION}", "wrong_schema"
        )
    if expected is not None and cls is not expected:
        raise MessageError("type", f"expected {expected.TYPE!r}, got {tag!r}", "wrong_message_type")
    try:
        return _fast_decoder(cls)(data)
    except Exception:  # _RefusedError, or a _check_wire's MessageError: the checkers say where
        return _from_wire(cls, data, "")


class DropCounter:
    """Thread-safe count of dropped inbound messages, by reason, with the last error kept."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self.codes: dict[str, int] = {}
        """Rejections by :attr:`MessageError.code` (finer than ``counts``)."""
        self.last_error: str = ""

    def drop(self, reason: str, error: Exception | str = "") -> None:
        with self._lock:
            self.counts[reason] = self.counts.get(reason, 0) + 1
            if isinstance(error, MessageError):
                self.codes[error.code] = self.codes.get(error.code, 0) + 1
            if error:
                self.last_error = str(error)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self.counts.values())

    def counters(self) -> dict[str, int]:
        """Diagnostics counters: ``dropped_<reason>`` and ``rejected_<code>`` for each error."""
        with self._lock:
            out = {f"dropped_{k}": v for k, v in self.counts.items()}
            out.update({f"rejected_{k}": v for k, v in self.codes.items()})
            return out


class SequenceCounter:
    """Makes headers: ``seq`` +1 per call, stamps ``stamp_ns`` now."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.run_id = secrets.randbits(31)
        self._seq = 0

    def next(self, origin_ns: int | None = None) -> Header:
        t = now_ns()
        header = Header(
            seq=self._seq,
            stamp_ns=t,
            origin_ns=t if origin_ns is None else origin_ns,
            source=self.source,
            run_id=self.run_id,
        )
        self._seq += 1
        return header
