"""The benchmark <-> IK worker protocol: the problem, the typed messages, one codec.

Transport: the worker's stdin and stdout, each message one frame (a 4-byte little-endian
length, then a msgpack map ``{"v": PROTOCOL_VERSION, "type": <tag>, <fields>}``). Arrays
travel as ``{"shape": [...], "f8": <bytes>}`` (little-endian float64, C order), so ``q``
round-trips bit for bit. Lock-step: the benchmark sends one request and waits for its reply.

Requests and replies:
    ``Init(problem)`` -> ``Ready``; ``Reset(q)`` -> ``Done``;
    ``Step(q, targets)`` -> ``StepResult`` (one step from the measured ``q``);
    ``Block(q0, targets[n])`` -> ``BlockResult`` (``n`` steps closed loop inside the worker);
    ``Close()`` -> the worker exits. A worker that cannot answer replies ``Error(message)``.

Units: ``q`` [rad] in the order of ``Problem.joint_names``; targets are homogeneous 4x4
matrices in the world frame (the URDF root), one per ``Problem.tasks`` entry, in that order;
times [s].

This module needs only the standard library, numpy and msgpack: every reference's venv
imports it.
"""

from __future__ import annotations

import os
import select
import struct
import time
from dataclasses import MISSING, asdict, dataclass, field, fields
from typing import IO, Any, ClassVar

import msgpack
import numpy as np

PROTOCOL_VERSION = 1
MAX_FRAME_BYTES = 256 * 1024 * 1024
"""Largest frame either side accepts [bytes]."""
_HEADER = struct.Struct("<I")


class ProtocolError(RuntimeError):
    """A frame or message that does not follow this protocol (the message says why)."""


@dataclass
class TaskSpec:
    """One tracker task, as the robot config defines it (``tasks.<name>``)."""

    name: str
    """Task name (``left_hand``, ``head``...): the key of its target."""
    type: str
    """``pose``, ``orientation``, ``position_axis`` or ``yaw`` (``robot_model.TaskType``)."""
    frame: str
    """Controlled frame (a URDF link)."""
    weight: float
    """Weight ``w`` [cost / (task unit/s)^2] (position rows for ``pose``)."""
    orientation_weight: float
    """``pose``: weight of the orientation rows relative to ``weight`` [m^2/rad^2]."""
    gain_per_s: float
    """Proportional gain ``K_p`` [1/s]: a step corrects ``min(1, K_p dt)`` of the error."""
    axis: str = "x"
    """``position_axis``: the world axis along which the frame's position is controlled."""


@dataclass
class GeometrySpec:
    """One collision geometry, as the project's loader reads it (capsules from cylinders)."""

    name: str
    """Geometry name, pinocchio's ``<link>_<k>`` (k-th collision element of the link)."""
    link: str
    """URDF link the geometry is fixed to."""
    shape: str
    """``capsule`` (size: radius, length of the cylindrical part [m]), ``sphere`` (radius
    [m]) or ``box`` (full side lengths x, y, z [m])."""
    size: list[float]
    """Dimensions [m], see ``shape``."""
    placement: list[float]
    """Pose of the geometry in its link's frame, a 4x4 homogeneous matrix, row-major."""


@dataclass
class Problem:
    """Everything a worker needs to set up the benchmark's IK problem."""

    robot_config: str
    """The robot TOML (the project's own workers load the robot from it)."""
    urdf_path: str
    """The URDF the references load."""
    package_dirs: list[str]
    """Mesh search folders (the URDF's folder first)."""
    joint_names: list[str]
    """Active joints, in ``q`` order."""
    q_lower: list[float]
    """Lower position limits [rad]."""
    q_upper: list[float]
    """Upper position limits [rad]."""
    v_max: list[float]
    """Velocity limits [rad/s] (the URDF's times ``velocity_limit_scale``)."""
    q0: list[float]
    """Start (neutral) posture [rad]."""
    dt_s: float
    """Control period [s]."""
    tasks: list[TaskSpec]
    """Tracker tasks, in the order of each step's targets."""
    posture_cost: float
    """Posture regularisation towards ``q0``, in pink's and mink's cost convention (the
    objective weighs the squared error by ``posture_cost ** 2``) [cost / rad]."""
    geometries: list[GeometrySpec]
    """Every collision geometry."""
    pairs: list[tuple[str, str]]
    """Checked collision pairs, by geometry name."""
    collision_margin_m: float
    """Clearance the references keep between a pair [m] (placo's margin, mink's d_min)."""
    collision_activation_m: float
    """Distance below which a pair is constrained [m] (placo's trigger, mink's detection
    distance)."""
    options: dict[str, float] = field(default_factory=dict)
    """Per-solver overrides (e.g. ours: ``safety_margin_m``, ``barrier_weight``)."""

    def to_wire(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_wire(cls, raw: object) -> Problem:
        data = _expect_fields(raw, cls)
        try:
            data["tasks"] = [TaskSpec(**_expect_fields(t, TaskSpec)) for t in data["tasks"]]
            data["geometries"] = [
                GeometrySpec(**_expect_fields(g, GeometrySpec)) for g in data["geometries"]
            ]
            data["pairs"] = [(str(a), str(b)) for a, b in data["pairs"]]
        except (TypeError, ValueError) as exc:
            raise ProtocolError(f"bad Problem: {exc}") from None
        return cls(**data)

    @property
    def nv(self) -> int:
        """Number of active joints."""
        return len(self.joint_names)


def _expect_fields(raw: object, cls: type) -> dict[str, Any]:
    """``raw`` as the keyword arguments of dataclass ``cls``: every field without a default
    present, no unknown key."""
    if not isinstance(raw, dict):
        raise ProtocolError(f"{cls.__name__}: expected a map, got {type(raw).__name__}")
    names = {f.name for f in fields(cls)}
    required = {
        f.name for f in fields(cls) if f.default is MISSING and f.default_factory is MISSING
    }
    missing = sorted(required - raw.keys())
    extra = sorted(raw.keys() - names)
    if missing or extra:
        raise ProtocolError(
            f"{cls.__name__}: missing fields {missing}, unknown fields {extra}; "
            f"valid fields: {', '.join(sorted(names))}"
        )
    return dict(raw)


def pack_array(a: np.ndarray) -> dict[str, Any]:
    """A float64 array as ``{"shape", "f8"}`` (exact)."""
    arr = np.ascontiguousarray(a, dtype="<f8")
    return {"shape": list(arr.shape), "f8": arr.tobytes()}


def unpack_array(raw: object, what: str = "array") -> np.ndarray:
    """Inverse of :func:`pack_array`; raises :class:`ProtocolError` on a malformed array."""
    if not isinstance(raw, dict) or set(raw) != {"shape", "f8"}:
        raise ProtocolError(f"{what}: expected {{shape, f8}}, got {raw!r:.80}")
    shape = tuple(int(n) for n in raw["shape"])
    data = raw["f8"]
    if not isinstance(data, bytes) or len(data) != 8 * int(np.prod(shape, dtype=np.int64)):
        raise ProtocolError(f"{what}: {len(data)} bytes do not fit the shape {shape}")
    return np.frombuffer(data, dtype="<f8").reshape(shape).astype(float)


@dataclass
class Message:
    """Base of every message: ``TYPE`` is the wire tag, ``ARRAYS`` the float64 array fields."""

    TYPE: ClassVar[str] = ""
    ARRAYS: ClassVar[tuple[str, ...]] = ()


@dataclass
class Init(Message):
    TYPE: ClassVar[str] = "init"
    problem: Problem


@dataclass
class Ready(Message):
    TYPE: ClassVar[str] = "ready"
    solver: str
    """Solver name as the worker reports it."""
    versions: dict[str, str]
    """Package -> version of everything the solver runs on (and the Python)."""
    notes: list[str]
    """How the worker configured its solver where it differs from the problem."""
    n_pairs: int
    """Collision pairs the solver actually checks."""


@dataclass
class Reset(Message):
    TYPE: ClassVar[str] = "reset"
    ARRAYS: ClassVar[tuple[str, ...]] = ("q",)
    q: np.ndarray
    """Start configuration [rad]; the solver forgets any state of earlier steps."""


@dataclass
class Done(Message):
    TYPE: ClassVar[str] = "done"


@dataclass
class Step(Message):
    TYPE: ClassVar[str] = "step"
    ARRAYS: ClassVar[tuple[str, ...]] = ("q", "targets")
    q: np.ndarray
    """Measured configuration [rad]."""
    targets: np.ndarray
    """``(n_tasks, 4, 4)`` task targets (world frame)."""


@dataclass
class StepResult(Message):
    TYPE: ClassVar[str] = "step_result"
    ARRAYS: ClassVar[tuple[str, ...]] = ("q_next",)
    q_next: np.ndarray
    """Commanded configuration [rad] (``q`` itself when the solve failed)."""
    step_time_s: float
    """``time.perf_counter`` around the solver step only [s]."""
    ok: bool
    """False when the solver found no solution (it then holds ``q``)."""


@dataclass
class Block(Message):
    TYPE: ClassVar[str] = "block"
    ARRAYS: ClassVar[tuple[str, ...]] = ("q0", "targets")
    q0: np.ndarray
    """Configuration the block starts from [rad]."""
    targets: np.ndarray
    """``(n_steps, n_tasks, 4, 4)`` targets of consecutive steps (world frame)."""


@dataclass
class BlockResult(Message):
    TYPE: ClassVar[str] = "block_result"
    ARRAYS: ClassVar[tuple[str, ...]] = ("q", "step_times_s", "ok")
    q: np.ndarray
    """``(n_steps, nv)`` configuration after each step [rad]."""
    step_times_s: np.ndarray
    """``(n_steps,)`` time of each solver step [s]."""
    ok: np.ndarray
    """``(n_steps,)`` 1.0 where the step solved, 0.0 where it held."""


@dataclass
class Close(Message):
    TYPE: ClassVar[str] = "close"


@dataclass
class Error(Message):
    TYPE: ClassVar[str] = "error"
    message: str


MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls
    for cls in (Init, Ready, Reset, Done, Step, StepResult, Block, BlockResult, Close, Error)
}
"""Wire tag -> message class."""


def encode(message: Message) -> bytes:
    """One message as a msgpack payload (without the frame header)."""
    body: dict[str, Any] = {"v": PROTOCOL_VERSION, "type": message.TYPE}
    for f in fields(message):
        value = getattr(message, f.name)
        if f.name in message.ARRAYS:
            value = pack_array(value)
        elif isinstance(value, Problem):
            value = value.to_wire()
        body[f.name] = value
    return msgpack.packb(body, use_bin_type=True)


def decode(payload: bytes) -> Message:
    """A payload back into its message; :class:`ProtocolError` names what is wrong."""
    try:
        raw = msgpack.unpackb(payload, raw=False)
    except (ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as exc:
        raise ProtocolError(f"undecodable msgpack payload: {exc}") from None
    if not isinstance(raw, dict):
        raise ProtocolError(f"expected a map, got {type(raw).__name__}")
    if raw.get("v") != PROTOCOL_VERSION:
        raise ProtocolError(f"protocol version {raw.get('v')!r}, expected {PROTOCOL_VERSION}")
    tag = raw.get("type")
    cls = MESSAGE_TYPES.get(tag) if isinstance(tag, str) else None
    if cls is None:
        raise ProtocolError(
            f"unknown message type {tag!r}; valid choices: {', '.join(sorted(MESSAGE_TYPES))}"
        )
    body = {k: v for k, v in raw.items() if k not in ("v", "type")}
    data = _expect_fields(body, cls)
    for name in cls.ARRAYS:
        data[name] = unpack_array(data[name], f"{cls.TYPE}.{name}")
    if cls is Init:
        data["problem"] = Problem.from_wire(data["problem"])
    return cls(**data)


def write_message(stream: IO[bytes], message: Message) -> None:
    """Send one framed message and flush."""
    payload = encode(message)
    stream.write(_HEADER.pack(len(payload)) + payload)
    stream.flush()


def _read_exact(fd: int, n: int, deadline: float | None) -> bytes:
    chunks: list[bytes] = []
    left = n
    while left:
        if deadline is not None:
            wait_s = deadline - time.monotonic()
            if wait_s <= 0.0 or not select.select([fd], [], [], wait_s)[0]:
                raise TimeoutError(f"no complete frame within the deadline ({n - left}/{n} B)")
        chunk = os.read(fd, left)
        if not chunk:
            raise EOFError(f"stream closed after {n - left} of {n} bytes")
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def read_message(fd: int, timeout_s: float | None = None) -> Message:
    """Read one framed message from file descriptor ``fd``.

    Raises:
        EOFError: the other side closed the stream.
        TimeoutError: no whole frame within ``timeout_s`` (None: wait forever).
        ProtocolError: an oversized frame or a malformed message.
    """
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    (size,) = _HEADER.unpack(_read_exact(fd, _HEADER.size, deadline))
    if size > MAX_FRAME_BYTES:
        raise ProtocolError(f"frame of {size} B exceeds the limit of {MAX_FRAME_BYTES} B")
    return decode(_read_exact(fd, size, deadline))
