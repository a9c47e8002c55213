"""Preview scene logic without a browser: quaternions, shape instancing, scene updates,
near-contact selection, virtual tracker frames, status text and the config."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from astro_teleop.common.config import ConfigError, from_mapping, load_toml
from astro_teleop.common.messages import (
    Diagnostics,
    Header,
    IkPreview,
    JointState,
    MessageError,
    OperatorState,
    PairDistance,
    Pose,
    StageLatency,
    TaskTarget,
    TrackerFrame,
    TrackerPose,
    decode,
    encode,
)
from astro_teleop.common.runtime import Received
from astro_teleop.services.mr_preview.config import PreviewConfig
from astro_teleop.services.mr_preview.robot import PreviewRobot, load_preview_robot
from astro_teleop.services.mr_preview.scene import SceneBuilder, pose_to_wxyz, wxyz_to_pose
from astro_teleop.services.mr_preview.shapes import ShapeLayer, rotations_to_wxyz
from astro_teleop.services.mr_preview.status import StatusBoard
from astro_teleop.services.mr_preview.virtual_trackers import VirtualTrackers

EXAMPLE_TOML = Path(__file__).resolve().parents[1] / "services" / "mr_preview" / "preview.toml"


@pytest.fixture(scope="module")
def robot() -> PreviewRobot:
    return load_preview_robot("")


def _builder(robot: PreviewRobot, near_m: float = 0.03) -> SceneBuilder:
    return SceneBuilder(
        robot=robot,
        visual=ShapeLayer(robot.model, robot.visual_model),
        collision=ShapeLayer(robot.model, robot.collision_model),
        near_contact_m=near_m,
        eye_frame="head_camera",
    )


def _joint_state(robot: PreviewRobot, q: np.ndarray, seq: int = 0) -> Received[JointState]:
    msg = JointState(
        header=Header(seq=seq, source="bridge/test"),
        names=list(robot.joint_names),
        position_rad=[float(v) for v in q],
        velocity_rad_s=[0.0] * len(q),
    )
    return Received(msg, 0)


def _preview(robot: PreviewRobot, q: np.ndarray, pairs: list[PairDistance]) -> Received[IkPreview]:
    msg = IkPreview(
        header=Header(source="ik/test"),
        names=list(robot.joint_names),
        position_rad=[float(v) for v in q],
        near_pairs=pairs,
        targets=[TaskTarget(task="left_hand", pose=Pose(position_m=[0.3, 0.2, 0.5]))],
    )
    return Received(msg, 0)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
        lambda v: np.linalg.norm(v) > 1e-3
    )
)
def test_rotations_to_wxyz_matches_pinocchio(v: list[float]) -> None:
    q = pin.Quaternion(v[3], v[0], v[1], v[2]).normalized()  # (w, x, y, z)
    R = q.toRotationMatrix()
    got = rotations_to_wxyz(R[None])[0]
    want = np.array([q.w, q.x, q.y, q.z])
    want = want if want[0] >= 0 else -want
    # q and -q are the same rotation; compare the rotation they make.
    assert np.allclose(pin.Quaternion(got[0], *got[1:]).toRotationMatrix(), R, atol=1e-9)
    assert np.allclose(np.abs(got @ want), 1.0, atol=1e-9)


def test_rotations_to_wxyz_half_turns() -> None:
    for axis in np.eye(3):
        R = pin.exp3(np.pi * axis)
        got = rotations_to_wxyz(R)
        assert np.allclose(np.abs(got[1:]), axis, atol=1e-9)


def test_shape_layer_instances_capsules_and_placements(robot: PreviewRobot) -> None:
    collision = ShapeLayer(robot.model, robot.collision_model)
    n_capsules = sum(
        type(g.geometry).__name__ == "Capsule" for g in robot.collision_model.geometryObjects
    )
    n_spheres = sum(
        type(g.geometry).__name__ == "Sphere" for g in robot.collision_model.geometryObjects
    )
    assert n_capsules > 0
    assert len(collision.instances["cylinder"]) == n_capsules
    assert len(collision.instances["sphere"]) == n_spheres + 2 * n_capsules

    data = robot.model.createData()
    gdata = pin.GeometryData(robot.collision_model)
    q = robot.q_neutral.copy()
    pin.forwardKinematics(robot.model, data, q)
    pin.updateGeometryPlacements(robot.model, data, robot.collision_model, gdata)
    oMg = np.array([M.homogeneous for M in gdata.oMg])
    placed = collision.place(oMg)
    cyl_pos, cyl_wxyz = placed.primitives["cylinder"]
    for k, g in enumerate(collision.instances["cylinder"].geom):
        M = gdata.oMg[int(g)]
        assert np.allclose(cyl_pos[k], M.translation, atol=1e-6)
        assert np.allclose(np.abs(cyl_wxyz[k] @ rotations_to_wxyz(M.rotation)), 1.0, atol=1e-6)
    # The two caps of a capsule sit at +-halfLength along its axis.
    g0 = int(collision.instances["cylinder"].geom[0])
    caps = np.flatnonzero(collision.instances["sphere"].geom == g0)
    half = robot.collision_model.geometryObjects[g0].geometry.halfLength
    M = gdata.oMg[g0]
    sph_pos = placed.primitives["sphere"][0]
    want = sorted([(M.act(np.array([0, 0, s * half]))).tolist() for s in (-1, 1)])
    assert np.allclose(sorted(sph_pos[caps].tolist()), want, atol=1e-6)


def test_scene_builder_recomputes_only_what_changed(robot: PreviewRobot) -> None:
    b = _builder(robot)
    first = b.build(None, None, None)
    assert first.solid is not None and first.eye is not None  # neutral pose before any data
    assert b.build(None, None, None).empty

    js = _joint_state(robot, robot.q_neutral)
    f1 = b.build(js, None, None)
    assert f1.solid is not None and f1.ghost is None
    assert b.build(js, None, None).empty  # same record: nothing to push

    q = robot.q_neutral.copy()
    q[robot.joint_names.index("neck_yaw")] = 0.6
    f2 = b.build(_joint_state(robot, q, seq=1), None, None)
    assert f2.eye is not None and f1.eye is not None
    assert not np.allclose(f2.eye[0], f1.eye[0])  # the eye turned with the neck
    # The arms did not move: every left-arm instance stays where it was.
    assert f1.solid is not None and f2.solid is not None
    box1, box2 = f1.solid.primitives["box"], f2.solid.primitives["box"]
    links = np.array(b.visual.links)[b.visual.instances["box"].geom]
    visor, base = links == "head_link", links == "base_link"
    assert visor.any() and base.any()
    assert not np.allclose(box1[0][visor], box2[0][visor])  # the visor swung round
    assert np.allclose(box1[0][base], box2[0][base]) and np.allclose(box1[1][base], box2[1][base])
    cyl1, cyl2 = f1.solid.primitives["cylinder"], f2.solid.primitives["cylinder"]
    arm = np.array(
        [
            n.startswith("left_")
            for n in np.array(b.visual.links)[b.visual.instances["cylinder"].geom]
        ]
    )
    assert arm.any() and np.allclose(cyl1[0][arm], cyl2[0][arm])


def test_near_pairs_select_their_collision_shapes(robot: PreviewRobot) -> None:
    b = _builder(robot, near_m=0.03)
    q = robot.q_neutral
    f = b.build(None, _preview(robot, q, [PairDistance("left_hand_0", "torso_link_0", 0.01)]), None)
    assert f.highlight_mask is not None and f.ghost is not None
    names = {n for n, on in zip(b.collision.names, f.highlight_mask, strict=True) if on}
    assert names == {"left_hand_0", "torso_link_0"}
    assert f.targets is not None and np.allclose(f.targets["left_hand"][0], [0.3, 0.2, 0.5])
    f = b.build(None, _preview(robot, q, [PairDistance("left_hand_0", "torso_link_0", 0.05)]), None)
    assert f.highlight_mask is not None and not f.highlight_mask.any()
    # A link name selects every collision shape of that link.
    f = b.build(None, _preview(robot, q, [PairDistance("torso_link", "head_link", 0.0)]), None)
    names = {n for n, on in zip(b.collision.names, f.highlight_mask, strict=True) if on}
    assert names == {"torso_link_0", "torso_link_1", "head_link_0"}


def test_scene_builder_rejects_unknown_joints_and_frames(robot: PreviewRobot) -> None:
    b = _builder(robot)
    js = _joint_state(robot, robot.q_neutral).msg
    js.names[0] = "no_such_joint"
    with pytest.raises(MessageError, match="no_such_joint"):
        b.validate_joint_state(js)
    tf = TrackerFrame(header=Header(), trackers=[], frame="vr_world")
    with pytest.raises(MessageError, match="robot_base"):
        b.validate_trackers(tf)


def test_trackers_are_drawn_in_the_base_frame(robot: PreviewRobot) -> None:
    b = _builder(robot)
    tf = TrackerFrame(
        header=Header(),
        trackers=[
            TrackerPose(name="left", pose=Pose([0.4, 0.2, 0.9], [0.0, 0.0, 0.7071068, 0.7071068])),
            TrackerPose(name="head", pose=Pose([0.1, 0.0, 1.2]), valid=False),
        ],
    )
    f = b.build(None, None, Received(tf, 0))
    assert f.trackers is not None and set(f.trackers) == {"left", "head"}
    assert np.allclose(f.trackers["left"].wxyz, [0.7071068, 0, 0, 0.7071068], atol=1e-6)
    assert not f.trackers["head"].valid


def test_pose_conversions_round_trip() -> None:
    p = wxyz_to_pose(np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 2.0, 0.0]))
    assert p.orientation_xyzw == [0.0, 1.0, 0.0, 0.0]
    pos, wxyz = pose_to_wxyz(p)
    assert np.allclose(pos, [1, 2, 3]) and np.allclose(wxyz, [0, 0, 1, 0])


def test_virtual_trackers_make_valid_frames() -> None:
    v = VirtualTrackers(grasp_types=["power", "pinch"])
    v.set_pose("left", np.array([0.3, 0.2, 0.8]), np.array([1.0, 0, 0, 0]))
    v.set_pose("head", np.array([0.0, 0.0, 1.3]), np.array([0.0, 0, 0, 3.0]))
    v.enabled = True
    v.set_engaged("left_arm", True)
    v.set_grasp("left", grasp_type="pinch", closure=1.7)
    f1 = decode(encode(v.frame()), TrackerFrame)
    f2 = decode(encode(v.frame()), TrackerFrame)
    assert f2.header.seq == f1.header.seq + 1 and f1.header.source == "preview/virtual"
    assert [t.name for t in f1.trackers] == ["head", "left"]  # only trackers with a pose
    assert f1.trackers[0].pose.orientation_xyzw == [0.0, 0.0, 1.0, 0.0]
    op = f1.operator
    assert op.enabled and op.calibrated and op.engaged_sets == ["left_arm"]
    left = next(g for g in op.grasps if g.side == "left")
    assert left.grasp_type == "pinch" and left.closure == 1.0  # clipped to 0..1
    with pytest.raises(ValueError, match="grasp type"):
        v.set_grasp("right", grasp_type="hook")
    with pytest.raises(ValueError, match="invalid pose"):
        v.set_pose("right", np.array([np.nan, 0, 0]), np.array([1.0, 0, 0, 0]))
    with pytest.raises(KeyError, match="joint set"):
        v.set_engaged("tail", True)


def test_status_board_markdown() -> None:
    board = StatusBoard()
    diag = Diagnostics(
        header=Header(source="ik/0"),
        service="ik",
        rate_hz=250.0,
        latencies=[StageLatency("ik_solve", 0.21, 0.48, 0.9, 100)],
        status="following",
    )
    board.on_diagnostics(Received(diag, 1_000_000_000))
    js = JointState(
        header=Header(), names=["a"], position_rad=[0.0], velocity_rad_s=[0.0], mode="following"
    )
    text = board.markdown(
        1_100_000_000, Received(js, 1_000_000_000), None, OperatorState(enabled=True), 500.0
    )
    assert "| ik | **no** | 250 Hz | following |" in text
    assert "IK solve:** p50 0.21 ms, p99 0.48 ms" in text
    assert "**bridge mode:** following" in text and "enabled" in text
    stale = board.markdown(3_000_000_000, Received(js, 1_000_000_000), None, None, 500.0)
    assert "stale" in stale
    assert "warning" not in text


def test_status_board_shows_who_holds_each_lease() -> None:
    board = StatusBoard()
    for service, leases in (
        ("ik", {"trackers": "gateway/0 run 7", "joint_state": "bridge/0 run 9"}),
        ("bridge", {"joint_command": "ik/0 run 3 (refused evil/0 run 1)"}),
    ):
        diag = Diagnostics(header=Header(), service=service, leases=leases)
        board.on_diagnostics(Received(diag, 1_000_000_000))
    text = board.markdown(1_100_000_000, None, None, None, 500.0)
    assert "| bridge: `joint_command` | ik/0 run 3 (refused evil/0 run 1) |" in text
    assert "| ik: `trackers` | gateway/0 run 7 |" in text
    assert "| ik: `joint_state` | bridge/0 run 9 |" in text


def test_status_board_warns_of_a_second_publisher() -> None:
    board = StatusBoard()
    diag = Diagnostics(
        header=Header(source="bridge/0"),
        service="bridge",
        counters={"second_publisher_joint_command": 1, "second_publisher_grasp_command": 0},
    )
    board.on_diagnostics(Received(diag, 1_000_000_000))
    text = board.markdown(1_100_000_000, None, None, None, 500.0)
    warnings = [line for line in text.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "bridge sees 2 publishers of `joint_command`" in warnings[0]


def test_example_toml_is_the_defaults() -> None:
    assert load_toml(PreviewConfig, EXAMPLE_TOML) == PreviewConfig()


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"prot": 1}, "prot"),
        ({"port": 0}, "port"),
        ({"render_rate_hz": 500.0}, "render_rate_hz"),
        ({"ghost_rgb": [0, 0]}, "ghost_rgb"),
        ({"tracker_frames": {"head": "head"}}, "tracker_frames"),  # removed: the robot TOML's
        ({"first_person_frame": "head_camera"}, "first_person_frame"),  # moved: robot TOML
        ({"zenoh": {"mode": "boss"}}, "zenoh.mode"),
    ],
)
def test_bad_config_names_the_key(data: dict[str, object], key: str) -> None:
    with pytest.raises(ConfigError) as exc:
        from_mapping(PreviewConfig, data)
    assert exc.value.key == key
