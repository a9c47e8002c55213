"""WebXR -> z-up frame conversion and Gamepad button mapping, against fixtures.

``frame_convention.json``: poses whose z-up meaning is written down from physics (where the
controller points, where its top faces), not from the formula. ``quest3_iwer_frames.json``:
pose frames the real operator page sent under Meta's Quest 3 emulator (iwer), with the
emulator settings that produced them; the expected z-up poses are recomputed here from those
settings with independent matrix code.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from astro_teleop.services.tracker_gateway.sources.webxr import DEFAULT_PROFILE_LAYOUTS
from astro_teleop.services.tracker_gateway.sources.webxr_frames import (
    HeadYawFilter,
    pose_xr_to_zup,
    position_xr_to_zup,
    quaternion_xr_to_zup,
    yaw_of,
)
from astro_teleop.services.tracker_gateway.sources.webxr_protocol import (
    PoseFrame,
    controller_input_from_gamepad,
    layout_for_profiles,
    parse_frame,
    poses_to_zup,
)

FIXTURES = Path(__file__).parent / "fixtures" / "webxr"
C = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def rotmat(q: list[float]) -> np.ndarray:
    """Rotation matrix of a unit quaternion [x, y, z, w] (independent of the code under test)."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def assert_same_rotation(q_a: list[float], R_b: np.ndarray, atol: float = 1e-6) -> None:
    np.testing.assert_allclose(rotmat(q_a), R_b, atol=atol)


CONVENTION = json.loads((FIXTURES / "frame_convention.json").read_text())


@pytest.mark.parametrize("case", CONVENTION["orientations"], ids=lambda c: c["name"])
def test_orientation_fixture_axes_point_where_physics_says(case: dict) -> None:
    q = quaternion_xr_to_zup(case["q_xr"])
    R = rotmat(q)
    np.testing.assert_allclose(R @ [1, 0, 0], case["forward_zup"], atol=1e-9, err_msg=case["why"])
    np.testing.assert_allclose(R @ [0, 0, 1], case["up_zup"], atol=1e-9, err_msg=case["why"])
    assert math.isclose(np.linalg.det(R), 1.0, abs_tol=1e-9)


@pytest.mark.parametrize("case", CONVENTION["positions"], ids=lambda c: c["why"])
def test_position_fixture(case: dict) -> None:
    np.testing.assert_allclose(position_xr_to_zup(case["p_xr"]), case["p_zup"], atol=1e-12)


def test_change_of_basis_is_a_proper_rotation() -> None:
    np.testing.assert_allclose(C @ C.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(C) == pytest.approx(1.0)


unit_quats = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
    lambda q: math.sqrt(sum(c * c for c in q)) > 0.1
)
positions = st.lists(st.floats(-5, 5), min_size=3, max_size=3)


@settings(max_examples=200, deadline=None)
@given(q=unit_quats, p=positions)
def test_conversion_is_c_t_ct(q: list[float], p: list[float]) -> None:
    """For any pose: p' = C p and R' = C R C^T (both frames re-expressed)."""
    pose = pose_xr_to_zup(p, q)
    np.testing.assert_allclose(pose.position_m, C @ p, atol=1e-12)
    assert_same_rotation(pose.orientation_xyzw, C @ rotmat(q) @ C.T, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(q1=unit_quats, q2=unit_quats)
def test_conversion_commutes_with_composition(q1: list[float], q2: list[float]) -> None:
    """Relative motions convert consistently: conv(R1 R2) = conv(R1) conv(R2)."""
    R12 = rotmat(q1) @ rotmat(q2)
    lhs = C @ R12 @ C.T
    rhs = rotmat(quaternion_xr_to_zup(q1)) @ rotmat(quaternion_xr_to_zup(q2))
    np.testing.assert_allclose(lhs, rhs, atol=1e-9)


def test_zero_quaternion_rejected() -> None:
    with pytest.raises(ValueError, match="no direction"):
        quaternion_xr_to_zup([0.0, 0.0, 0.0, 0.0])


# --------------------------------------------------------------------------- recorded frames

RECORDED = json.loads((FIXTURES / "quest3_iwer_frames.json").read_text())


def _frame(case: dict) -> PoseFrame:
    frame = parse_frame(json.dumps(case["frame"]), 16384)
    assert isinstance(frame, PoseFrame)
    return frame


def _expected_grip_xr(side: str, p: list[float], q: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """World-from-grip = world-from-target-ray (the emulator's setting) * grip offset."""
    T = np.eye(4)
    T[:3, :3] = rotmat(q)
    T[:3, 3] = p
    offset = np.array(RECORDED["grip_offsets_column_major"][side]).reshape(4, 4).T
    G = T @ offset
    return G[:3, 3], G[:3, :3]


@pytest.mark.parametrize("case", RECORDED["cases"], ids=lambda c: c["name"])
def test_recorded_page_frames_convert_to_the_emulated_poses(case: dict) -> None:
    poses = poses_to_zup(_frame(case))
    emu = case["emulator"]["poses"]
    head = poses["head"]
    np.testing.assert_allclose(head.position_m, C @ emu["head"]["p"], atol=1e-6)
    assert_same_rotation(head.orientation_xyzw, C @ rotmat(emu["head"]["q"]) @ C.T)
    for side in ("left", "right"):
        p_xr, R_xr = _expected_grip_xr(side, emu[side]["p"], emu[side]["q"])
        np.testing.assert_allclose(poses[side].position_m, C @ p_xr, atol=1e-6)
        assert_same_rotation(poses[side].orientation_xyzw, C @ R_xr @ C.T, atol=1e-5)


def test_recorded_headset_turned_left_has_yaw_plus_90() -> None:
    poses = poses_to_zup(_frame(RECORDED["cases"][0]))
    assert yaw_of(poses["head"].orientation_xyzw) == pytest.approx(math.pi / 2, abs=1e-6)


def test_recorded_buttons_and_axes_are_named_for_quest_touch() -> None:
    idle, pressed = (_frame(c) for c in RECORDED["cases"])
    layouts = {}
    for frame in (idle, pressed):
        layouts[id(frame)] = {
            side: layout_for_profiles(pad.profiles, DEFAULT_PROFILE_LAYOUTS, "webxr_generic")
            for side, pad in frame.inputs.items()
        }
    assert set(layouts[id(pressed)].values()) == {"quest_touch"}

    idle_right = controller_input_from_gamepad("right", idle.inputs["right"], "quest_touch")
    assert idle_right.layout == "quest_touch"
    assert set(idle_right.buttons) == {"trigger", "grip", "thumbstick", "a", "b", "thumbrest"}
    assert not any(idle_right.buttons.values())

    right = controller_input_from_gamepad("right", pressed.inputs["right"], "quest_touch")
    left = controller_input_from_gamepad("left", pressed.inputs["left"], "quest_touch")
    assert right.buttons["trigger"] and right.buttons["a"]
    assert not right.buttons["b"] and not right.buttons["grip"]
    assert right.axes["trigger"] == pytest.approx(1.0)
    assert set(left.buttons) == {"trigger", "grip", "thumbstick", "x", "y", "thumbrest"}
    assert left.buttons["y"] and not left.buttons["x"] and not left.buttons["trigger"]
    assert left.axes["grip"] == pytest.approx(0.8, abs=1e-6)
    assert left.axes["thumbstick_x"] == pytest.approx(0.5)
    # The emulator pushed the stick forward (WebXR y = -1): delivered as +1 (OpenXR convention).
    assert left.axes["thumbstick_y"] == pytest.approx(1.0)


def test_generic_layout_names_the_touchpad() -> None:
    frame = _frame(RECORDED["cases"][1])
    generic = controller_input_from_gamepad("left", frame.inputs["left"], "webxr_generic")
    assert set(generic.buttons) == {"trigger", "grip", "touchpad", "thumbstick"}
    assert generic.axes["touchpad_x"] == 0.0
    assert generic.axes["thumbstick_y"] == pytest.approx(1.0)


# --------------------------------------------------------------------------- torso yaw filter


def test_head_yaw_filter_low_passes_and_turns_the_short_way() -> None:
    from astro_teleop.common.messages import Pose

    f = HeadYawFilter(time_constant_s=0.5, below_head_m=0.6)
    head0 = Pose(
        [0.0, 0.0, 1.6],
        [0.0, 0.0, math.sin(math.radians(170) / 2), math.cos(math.radians(170) / 2)],
    )
    w0 = f.update(head0, 0.0)
    assert w0 is not None
    assert yaw_of(w0.orientation_xyzw) == pytest.approx(math.radians(170))
    assert w0.position_m == pytest.approx([0.0, 0.0, 1.0])
    # The head snaps to -170 deg (20 deg to the left across +-180): after one time constant the
    # waist has moved 1 - 1/e of the 20 deg the short way, never through 0.
    head1 = Pose(
        [0.0, 0.0, 1.6],
        [0.0, 0.0, math.sin(math.radians(-170) / 2), math.cos(math.radians(-170) / 2)],
    )
    yaws = []
    for k in range(1, 51):
        w = f.update(head1, k * 0.01)
        yaws.append(math.degrees(yaw_of(w.orientation_xyzw)))
    after_tau = yaws[49] if yaws[49] > 0 else yaws[49] + 360
    assert after_tau == pytest.approx(170 + 20 * (1 - math.exp(-1)), abs=0.2)
    assert all(abs(y) > 160 for y in yaws), "turned the long way through 0"


def test_head_yaw_filter_holds_when_looking_straight_up() -> None:
    from astro_teleop.common.messages import Pose

    f = HeadYawFilter(time_constant_s=0.2)
    assert f.update(Pose([0, 0, 1.6], [0, 0, 0, 1]), 0.0) is not None
    s = math.sqrt(0.5)
    up = Pose([0, 0, 1.6], [0.0, -s, 0.0, s])  # pitched 90 deg up: heading undefined
    w = f.update(up, 1.0)
    assert w is not None and yaw_of(w.orientation_xyzw) == pytest.approx(0.0)
