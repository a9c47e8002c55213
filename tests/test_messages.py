"""Every wire message round-trips through the one codec; bad payloads raise MessageError."""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import get_args

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from astro_teleop.common import messages as m

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
names = st.text(min_size=1, max_size=12)
header = st.builds(
    m.Header,
    seq=st.integers(0, 2**63 - 1),
    stamp_ns=st.integers(0, 2**63 - 1),
    origin_ns=st.integers(0, 2**63 - 1),
    source=st.text(max_size=20),
)
unit_quaternion = (
    st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4)
    .filter(lambda q: math.fsum(v * v for v in q) > 0.01)
    .map(lambda q: [v / math.sqrt(math.fsum(u * u for u in q)) for v in q])
)
pose = st.builds(
    m.Pose,
    position_m=st.lists(finite, min_size=3, max_size=3),
    orientation_xyzw=unit_quaternion,
)
side = st.sampled_from(["left", "right"])
grasp = st.builds(m.GraspIntent, side=side, grasp_type=names, closure=finite)
operator = st.builds(
    m.OperatorState,
    enabled=st.booleans(),
    engaged_sets=st.lists(st.sampled_from(get_args(m.JointSetName))),
    grasps=st.lists(grasp, max_size=2),
    hand_lock=st.booleans(),
    calibrated=st.booleans(),
    episode=st.integers(0, 2**63 - 1),
)
tracker = st.builds(
    m.TrackerPose,
    name=st.sampled_from(["head", "left", "right", "waist"]),
    pose=pose,
    valid=st.booleans(),
    sensed_ns=st.integers(0, 2**62),
)
controller = st.builds(
    m.ControllerInput,
    side=side,
    layout=names,
    buttons=st.dictionaries(names, st.booleans(), max_size=4),
    axes=st.dictionaries(names, finite, max_size=4),
)


@st.composite
def joint_arrays(draw: st.DrawFn) -> tuple[list[str], list[float], list[float]]:
    n = draw(st.integers(0, 20))
    return (
        draw(st.lists(names, min_size=n, max_size=n)),
        draw(st.lists(finite, min_size=n, max_size=n)),
        draw(st.lists(finite, min_size=n, max_size=n)),
    )


@st.composite
def any_message(draw: st.DrawFn) -> object:
    kind = draw(st.sampled_from(sorted(m.MESSAGE_TYPES)))
    h = draw(header)
    if kind == "trackers":
        return m.TrackerFrame(
            header=h,
            trackers=draw(st.lists(tracker, max_size=4)),
            controllers=draw(st.lists(controller, max_size=2)),
            operator=draw(operator),
        )
    if kind in ("joint_state", "joint_command"):
        n, p, v = draw(joint_arrays())
        if kind == "joint_state":
            return m.JointState(
                header=h,
                names=n,
                position_rad=p,
                velocity_rad_s=v,
                mode=draw(st.sampled_from(["following", "holding"])),
                grasps=[m.GraspState(side="left", closure=0.5)],
                last_command_seq=draw(st.integers(-1, 10**9)),
            )
        return m.JointCommand(
            header=h,
            names=n,
            position_rad=p,
            velocity_rad_s=v,
            source_seq=draw(st.integers(-1, 10**9)),
        )
    if kind == "grasp_command":
        return m.GraspCommand(header=h, grasps=draw(st.lists(grasp, max_size=2)))
    if kind == "ik_preview":
        n, p, _ = draw(joint_arrays())
        return m.IkPreview(
            header=h,
            names=n,
            position_rad=p,
            targets=[m.TaskTarget(task="left_hand", pose=draw(pose))],
            near_pairs=[m.PairDistance(a="a", b="b", distance_m=draw(finite))],
            operator=draw(operator),
        )
    if kind == "camera_frame":
        return m.CameraFrame(
            header=h,
            name=draw(names),
            width=draw(st.integers(1, m.MAX_IMAGE_SIDE_PX)),
            height=draw(st.integers(1, m.MAX_IMAGE_SIDE_PX)),
            data=m.JPEG_MAGIC + draw(st.binary(max_size=64)),
        )
    assert kind == "diagnostics", kind
    return m.Diagnostics(
        header=h,
        service="ik",
        rate_hz=draw(finite),
        latencies=[m.StageLatency("ik_solve", 0.1, 0.2, 0.3, 4)],
        counters=draw(st.dictionaries(names, st.integers(0, 10**9), max_size=3)),
        values=draw(st.dictionaries(names, finite, max_size=3)),
        status="ok",
    )


@settings(max_examples=300, deadline=None)
@given(any_message())
def test_every_message_round_trips(msg: object) -> None:
    decoded = m.decode(m.encode(msg))
    assert type(decoded) is type(msg)
    assert decoded == msg


def test_every_message_type_is_covered_and_tagged() -> None:
    for tag, cls in m.MESSAGE_TYPES.items():
        assert tag == cls.TYPE
        assert dataclasses.fields(cls)[0].name == "header", f"{tag} must start with a header"


def _valid_state() -> m.JointState:
    return m.JointState(
        header=m.Header(seq=3, stamp_ns=5),
        names=["a", "b"],
        position_rad=[0.1, 0.2],
        velocity_rad_s=[0.0, 0.0],
    )


def _raw(msg: object) -> dict:
    return msgpack.unpackb(m.encode(msg))


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d.update(type="nope"), "type"),
        (lambda d: d.update(schema=99), "schema"),
        (lambda d: d.update(schema=float(m.SCHEMA_VERSION)), "schema"),
        (lambda d: d.update(schema=True), "schema"),
        (lambda d: d.pop("schema"), "schema"),
        (lambda d: d.pop("names"), "names"),
        (lambda d: d.update(extra=1), "extra"),
        (lambda d: d.update(position_rad=[0.1]), "joint_state"),
        (lambda d: d.update(position_rad=[0.1, "x"]), "position_rad[1]"),
        (lambda d: d.update(position_rad=[0.1, math.nan]), "position_rad[1]"),
        (lambda d: d.update(position_rad=[0.1, math.inf]), "position_rad[1]"),
        (lambda d: d.update(mode="dancing"), "mode"),
        (lambda d: d["header"].update(seq=True), "header.seq"),
        (lambda d: d["header"].update(seq=1.5), "header.seq"),
        (lambda d: d.update(header="h"), "header"),
    ],
)
def test_decode_rejects_bad_fields_and_names_them(mutate, field: str) -> None:
    d = _raw(_valid_state())
    mutate(d)
    with pytest.raises(m.MessageError) as err:
        m.decode(msgpack.packb(d))
    assert err.value.field.startswith(field), err.value


@pytest.mark.parametrize(
    "payload",
    [b"", b"\xc1", b"\x93\x01\x02\x03", msgpack.packb("str"), msgpack.packb({1: 2}), b"\xff" * 10],
)
def test_decode_rejects_garbage(payload: bytes) -> None:
    with pytest.raises(m.MessageError):
        m.decode(payload)


def test_decode_rejects_oversized_payload_before_parsing() -> None:
    with pytest.raises(m.MessageError, match="exceeds"):
        m.decode(b"\x00" * (m.MAX_MESSAGE_BYTES + 1))


def test_decode_expected_type() -> None:
    payload = m.encode(_valid_state())
    assert isinstance(m.decode(payload, m.JointState), m.JointState)
    with pytest.raises(m.MessageError, match="expected 'joint_command'"):
        m.decode(payload, m.JointCommand)


def test_pose_lengths_checked() -> None:
    frame = m.TrackerFrame(header=m.Header(), trackers=[m.TrackerPose(name="head", pose=m.Pose())])
    d = _raw(frame)
    d["trackers"][0]["pose"]["orientation_xyzw"] = [0.0, 0.0, 1.0]
    with pytest.raises(m.MessageError, match="expected 4 items"):
        m.decode(msgpack.packb(d))


def test_numpy_arrays_encode_as_lists() -> None:
    import numpy as np

    msg = m.JointCommand(
        header=m.Header(),
        names=["a", "b"],
        position_rad=np.array([1.0, 2.0]),
        velocity_rad_s=np.zeros(2),
    )
    assert m.decode(m.encode(msg)).position_rad == [1.0, 2.0]


def test_sequence_counter_increments_and_stamps() -> None:
    seq = m.SequenceCounter("ik/0")
    a, b = seq.next(), seq.next(origin_ns=42)
    assert (a.seq, b.seq) == (0, 1)
    assert b.stamp_ns >= a.stamp_ns > 0
    assert b.origin_ns == 42 and a.origin_ns == a.stamp_ns
    assert a.source == "ik/0"


def _frame() -> m.TrackerFrame:
    return m.TrackerFrame(
        header=m.Header(seq=1, stamp_ns=5, origin_ns=4, source="gateway/0", run_id=2),
        trackers=[m.TrackerPose(name="head", pose=m.Pose(), valid=True, sensed_ns=4)],
        controllers=[m.ControllerInput(side="left")],
        operator=m.OperatorState(grasps=[m.GraspIntent(side="left")]),
    )


def _paths(data: object, path: str = "") -> list[str]:
    """Every field path of a wire map (first list item only), depth first."""
    out = []
    if isinstance(data, dict):
        for k, v in data.items():
            if path == "" and k in ("type", "schema"):
                continue
            p = f"{path}.{k}" if path else k
            out.append(p)
            if k not in ("buttons", "axes", "counters", "values"):
                out += _paths(v, p)
    elif isinstance(data, list) and data and isinstance(data[0], dict):
        out += _paths(data[0], f"{path}[0]")
    return out


def _pop(data: dict, path: str) -> None:
    *parents, last = path.replace("[0]", ".0").split(".")
    node: object = data
    for part in parents:
        node = node[int(part)] if part.isdigit() else node[part]  # type: ignore[index]
    del node[last]  # type: ignore[union-attr]


@pytest.mark.parametrize("path", _paths(_raw(_frame())))
def test_every_field_of_a_tracker_frame_is_required(path: str) -> None:
    """The documented fields are all required on the wire, also those with Python defaults
    (``frame``, ``controllers``, ``operator.grasps``, ``trackers[].valid``, ...)."""
    d = _raw(_frame())
    _pop(d, path)
    with pytest.raises(m.MessageError) as err:
        m.decode(msgpack.packb(d))
    assert err.value.code == "missing_field"
    assert err.value.field == path, err.value


@pytest.mark.parametrize("cls", sorted(m.MESSAGE_TYPES.values(), key=lambda c: c.TYPE))
def test_every_field_of_every_message_is_required(cls: type) -> None:
    for f in dataclasses.fields(cls):
        d = _raw(m.decode(m.encode(_frame())) if cls is m.TrackerFrame else _minimal(cls))
        del d[f.name]
        with pytest.raises(m.MessageError, match="missing field"):
            m.decode(msgpack.packb(d))


def _minimal(cls: type) -> object:
    kwargs = {"header": m.Header()}
    if cls is m.Diagnostics:
        kwargs["service"] = "ik"
    if cls in (m.JointState, m.JointCommand):
        kwargs |= {"names": [], "position_rad": [], "velocity_rad_s": []}
    if cls is m.IkPreview:
        kwargs |= {"names": [], "position_rad": []}
    if cls is m.GraspCommand:
        kwargs["grasps"] = []
    if cls is m.CameraFrame:
        kwargs |= {"name": "head", "width": 2, "height": 1, "data": m.JPEG_MAGIC}
    return cls(**kwargs)


def _camera_frame() -> m.CameraFrame:
    return m.CameraFrame(
        header=m.Header(seq=1, stamp_ns=5, origin_ns=5, source="bridge/0", run_id=2),
        name="head",
        width=640,
        height=480,
        data=m.JPEG_MAGIC + bytes(range(256)) * 200,
    )


def test_a_camera_frame_s_image_travels_as_msgpack_bin() -> None:
    msg = _camera_frame()
    payload = m.encode(msg)
    assert len(payload) < len(msg.data) + 200  # bin, not an array of ints or base64
    assert msgpack.unpackb(payload)["data"] == msg.data
    assert m.decode(payload, m.CameraFrame) == msg


@pytest.mark.parametrize(
    ("mutate", "code"),
    [
        (lambda d: d.update(width=0), "image_size_invalid"),
        (lambda d: d.update(height=m.MAX_IMAGE_SIDE_PX + 1), "image_size_invalid"),
        (lambda d: d.update(data=b"\x89PNG\r\n\x1a\n"), "not_jpeg"),
        (lambda d: d.update(data=list(m.JPEG_MAGIC)), "wrong_type"),
        (lambda d: d.update(data="\xff\xd8\xff"), "wrong_type"),
        (lambda d: d.update(encoding="png"), "unknown_value"),
        (lambda d: d.update(width=640.0), "wrong_type"),
    ],
)
def test_camera_frame_rejections_carry_their_reason(mutate, code: str) -> None:
    d = _raw(_camera_frame())
    mutate(d)
    with pytest.raises(m.MessageError) as err:
        m.decode(msgpack.packb(d, use_bin_type=True))
    assert err.value.code == code, err.value


@pytest.mark.parametrize(
    ("mutate", "code"),
    [
        (lambda d: d.update(frame="world"), "unknown_value"),
        (lambda d: d["operator"].update(engaged_sets=["left_leg"]), "unknown_value"),
        (lambda d: d["operator"].update(episode=-1), "episode_negative"),
        (
            lambda d: d["trackers"][0]["pose"].update(orientation_xyzw=[1, 1, 1, 1]),
            "quaternion_not_unit",
        ),
        (
            lambda d: d["trackers"][0]["pose"].update(orientation_xyzw=[0, 0, 0, 1.002]),
            "quaternion_not_unit",
        ),
        (
            lambda d: d["trackers"][0]["pose"].update(orientation_xyzw=[0, 0, 0, 0]),
            "quaternion_zero",
        ),
        (lambda d: d["trackers"][0].update(valid=1), "wrong_type"),
        (lambda d: d["header"].update(origin_ns=1.0), "wrong_type"),
        (lambda d: d.update(schema=float(m.SCHEMA_VERSION)), "wrong_schema"),
        (lambda d: d.pop("frame"), "missing_field"),
        (lambda d: d.update(extra=1), "unknown_field"),
    ],
)
def test_tracker_frame_rejections_carry_their_reason(mutate, code: str) -> None:
    d = _raw(_frame())
    mutate(d)
    with pytest.raises(m.MessageError) as err:
        m.decode(msgpack.packb(d))
    assert err.value.code == code, err.value


def test_a_quaternion_within_tolerance_is_kept_as_sent() -> None:
    d = _raw(_frame())
    d["trackers"][0]["pose"]["orientation_xyzw"] = [0.0, 0.0, 0.0, 1.0005]
    assert m.decode(msgpack.packb(d)).trackers[0].pose.orientation_xyzw[3] == 1.0005


def test_drop_counter_counts_each_rejection_by_reason() -> None:
    drops = m.DropCounter()
    for payload in (b"\xc1", msgpack.packb({"type": "trackers", "schema": True})):
        try:
            m.decode(payload)
        except m.MessageError as exc:
            drops.drop("malformed_trackers", exc)
    assert drops.counters() == {
        "dropped_malformed_trackers": 2,
        "rejected_not_msgpack": 1,
        "rejected_wrong_schema": 1,
    }


_ODD_VALUES = [
    None,
    True,
    0,
    -1,
    2**70,
    1.5,
    math.nan,
    math.inf,
    "",
    "left",
    b"\xff\xd8\xff",
    [],
    [1.0],
    {},
    {"a": 1},
]


def _leaf_paths(data: object, path: tuple = ()) -> list[tuple]:
    """Every value's path (map keys and list indices) in a wire map, containers included."""
    out = [path] if path else []
    if isinstance(data, dict):
        for k, v in data.items():
            if not path and k in ("type", "schema"):
                continue
            out += _leaf_paths(v, (*path, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            out += _leaf_paths(v, (*path, i))
    return out


def _mutations(wire: dict) -> list[dict]:
    """The wire map as sent, and with each value replaced by each odd value, each map key
    removed, and an unknown key added to each map."""
    out = [wire]
    for where in _leaf_paths(wire):
        parent_path, last = where[:-1], where[-1]
        for action in [*_ODD_VALUES, "remove", "add"]:
            mutated = copy.deepcopy(wire)
            node = mutated
            for part in parent_path:
                node = node[part]
            if action == "remove":
                if not isinstance(node, dict):
                    continue
                del node[last]
            elif action == "add":
                if not isinstance(node, dict):
                    continue
                node["unexpected"] = 1
            else:
                node[last] = copy.deepcopy(action)
            out.append(mutated)
    return out


@settings(max_examples=40, deadline=None)
@given(any_message())
def test_the_generated_decoder_accepts_exactly_what_the_checkers_accept(msg) -> None:
    """``decode`` runs a generated decoder first and the field checkers only when it refuses:
    on a valid message and on every single mutation of it (each value replaced by each odd
    value, each key removed, a key added), whatever the generated decoder returns is what the
    checkers return, and whatever it refuses the checkers refuse too (so every error still
    names its field)."""
    wire = _raw(msg)
    cls = m.MESSAGE_TYPES[wire.pop("type")]
    wire.pop("schema")
    for case in _mutations(wire):
        try:
            fast = m._fast_decoder(cls)(copy.deepcopy(case))
        except Exception:  # refused: decode falls back to the checkers
            fast = None
        try:
            slow = m._from_wire(cls, copy.deepcopy(case), "")
        except m.MessageError:
            slow = None
        if fast is not None:
            assert slow == fast and type(slow) is type(fast), case
        else:
            assert slow is None, f"the generated decoder refused what the checkers accept: {case}"
