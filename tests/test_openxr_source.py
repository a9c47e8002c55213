"""The OpenXR source: pure pose/button conversion against fixtures, and its failure without a
runtime (these machines have pyopenxr but no SteamVR/Monado)."""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from astro_teleop.common.config import ConfigError
from astro_teleop.common.messages import ControllerInput
from astro_teleop.services.tracker_gateway.sources import create_source
from astro_teleop.services.tracker_gateway.sources.base import TrackerSourceError
from astro_teleop.services.tracker_gateway.sources.openxr_mapping import (
    BINDINGS,
    BOOL_ACTIONS,
    FLOAT_ACTIONS,
    LAYOUT_AXES,
    LAYOUT_BUTTONS,
    POSE_ACTIONS,
    VEC2_ACTIONS,
    AnalogPress,
    HandState,
    OpenXRSnapshot,
    sample_from_snapshot,
)

FIXTURES = Path(__file__).parent / "fixtures"
SNAPSHOTS = json.loads((FIXTURES / "openxr" / "snapshots.json").read_text())["cases"]
CONVENTION = json.loads((FIXTURES / "webxr" / "frame_convention.json").read_text())
LAYOUTS_TOML = Path(__file__).parents[1] / "services" / "tracker_gateway" / "layouts.toml"
DEFAULT_PROFILES = {
    "/interaction_profiles/oculus/touch_controller": "quest_touch",
    "/interaction_profiles/valve/index_controller": "index",
    "/interaction_profiles/htc/vive_controller": "vive_wand",
}


def snapshot_of(d: dict) -> OpenXRSnapshot:
    return OpenXRSnapshot(
        time_ns=d["time_ns"],
        poses={n: (v["p"], v["q"]) for n, v in d["poses"].items()},
        hands={
            side: HandState(
                profile=h["profile"],
                bools=h["bools"],
                floats=h["floats"],
                vec2={k: tuple(v) for k, v in h["vec2"].items()},
            )
            for side, h in d["hands"].items()
        },
    )


def same_rotation(q1: list[float], q2: list[float]) -> bool:
    return abs(abs(float(np.dot(q1, q2))) - 1.0) < 1e-9


@pytest.mark.parametrize("case", SNAPSHOTS, ids=lambda c: c["name"])
def test_snapshot_fixture_converts_to_the_expected_sample(case: dict) -> None:
    previous = {side: ControllerInput(side=side, buttons=b) for side, b in case["previous"].items()}
    sample = sample_from_snapshot(
        snapshot_of(case["snapshot"]), 7, DEFAULT_PROFILES, "quest_touch", previous, AnalogPress()
    )
    exp = case["expected"]
    assert sample.seq == 7 and sample.sensed_ns == case["snapshot"]["time_ns"]
    assert set(sample.poses) == set(exp["poses_zup"])
    for name, pose in exp["poses_zup"].items():
        np.testing.assert_allclose(sample.poses[name].position_m, pose["p"], atol=1e-12)
        assert same_rotation(sample.poses[name].orientation_xyzw, pose["q"]), (name, case["why"])
    assert set(sample.controllers) == {s for s in ("left", "right") if s in exp}
    for side in sample.controllers:
        got = sample.controllers[side]
        assert got.layout == exp[side]["layout"]
        assert got.buttons == exp[side]["buttons"], case["why"]
        assert got.axes == pytest.approx(exp[side]["axes"]), case["why"]


@pytest.mark.parametrize("case", CONVENTION["orientations"], ids=lambda c: c["name"])
def test_openxr_uses_the_webxr_frame_convention(case: dict) -> None:
    """OpenXR's stage space has WebXR's axes: the same physical poses, the same z-up result."""
    snap = OpenXRSnapshot(time_ns=0, poses={"right": ([0.0, 0.0, -1.0], case["q_xr"])})
    pose = sample_from_snapshot(snap, 0, {}, "quest_touch", {}, AnalogPress()).poses["right"]
    x, y, z, w = pose.orientation_xyzw
    fwd = [1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w)]
    up = [2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)]
    np.testing.assert_allclose(fwd, case["forward_zup"], atol=1e-9, err_msg=case["why"])
    np.testing.assert_allclose(up, case["up_zup"], atol=1e-9, err_msg=case["why"])
    np.testing.assert_allclose(pose.position_m, [1.0, 0.0, 0.0], atol=1e-12)


def test_analog_press_has_hysteresis() -> None:
    a = AnalogPress(press=0.6, release=0.4)
    trace = [0.0, 0.55, 0.6, 0.5, 0.41, 0.4, 0.5, 0.59, 0.61]
    pressed, out = False, []
    for v in trace:
        pressed = a(v, pressed)
        out.append(pressed)
    assert out == [False, False, True, True, True, False, False, False, True]


def test_layouts_name_exactly_what_layouts_toml_describes() -> None:
    """Every button/axis the gateway's layout table binds for OpenXR layouts is produced."""
    import tomllib

    table = tomllib.loads(LAYOUTS_TOML.read_text())
    for layout in LAYOUT_BUTTONS:
        for action, spec in table[layout]["actions"].items():
            for inp in spec["inputs"]:
                side, kind, name = inp.split(".")
                produced = LAYOUT_BUTTONS[layout][side] if kind == "button" else LAYOUT_AXES[layout]
                assert name in produced, f"{layout}.{action} needs {inp}"


def test_every_binding_targets_a_declared_action() -> None:
    declared = set(BOOL_ACTIONS) | set(FLOAT_ACTIONS) | set(VEC2_ACTIONS) | set(POSE_ACTIONS)
    for profile, table in BINDINGS.items():
        assert set(table) <= declared, profile
        for layout_side in LAYOUT_BUTTONS.values():
            for names in layout_side.values():
                assert set(names.values()) <= declared


# --------------------------------------------------------------------------- failures


def test_no_runtime_fails_at_once_saying_what_to_install(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("xr", reason="pyopenxr not installed (covered by the next test)")
    # A hermetic "no runtime": no active_runtime.json reachable and a broken explicit manifest.
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    monkeypatch.setenv("XDG_CONFIG_DIRS", str(tmp_path / "etc"))
    monkeypatch.delenv("XR_RUNTIME_JSON", raising=False)
    source = create_source("openxr", {})
    t0 = time.perf_counter()
    with pytest.raises(TrackerSourceError) as err:
        source.open()
    took_s = time.perf_counter() - t0
    msg = str(err.value)
    assert "no OpenXR runtime" in msg
    assert "SteamVR or Monado" in msg and "XR_RUNTIME_JSON" in msg
    assert took_s < 2.0, f"took {took_s:.2f} s to fail"
    source.close()  # idempotent after a failed open


def test_runtime_manifest_path_that_does_not_exist_is_named(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("xr")
    missing = tmp_path / "steamxr_linux64.json"
    monkeypatch.setenv("XR_RUNTIME_JSON", str(missing))
    with pytest.raises(TrackerSourceError, match=r"XR_RUNTIME_JSON=.*does not exist"):
        create_source("openxr", {}).open()


def test_broken_runtime_manifest_is_no_runtime(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("xr")
    manifest = tmp_path / "broken_runtime.json"
    manifest.write_text(
        '{"file_format_version": "1.0.0", "runtime": {"library_path": "./nope.so"}}'
    )
    monkeypatch.setenv("XR_RUNTIME_JSON", str(manifest))
    with pytest.raises(TrackerSourceError, match="no OpenXR runtime") as err:
        create_source("openxr", {}).open()
    assert str(manifest) in str(err.value)


def test_without_pyopenxr_the_message_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "xr", None)  # `import xr` raises ImportError
    with pytest.raises(TrackerSourceError, match=r"pip install 'astro-teleop\[openxr\]'"):
        create_source("openxr", {}).open()


def test_config_errors_name_the_key_and_choices() -> None:
    with pytest.raises(ConfigError, match=r"source\.options\.default_layout.*vive_wand"):
        create_source("openxr", {"default_layout": "joycon"})
    with pytest.raises(ConfigError, match="analog_release"):
        create_source("openxr", {"analog_press": 0.3, "analog_release": 0.5})
    with pytest.raises(ConfigError, match="reference_space"):
        create_source("openxr", {"reference_space": "floor"})


def test_yaw_of_fixture_headset_is_plus_90_deg() -> None:
    from astro_teleop.services.tracker_gateway.sources.webxr_frames import yaw_of

    sample = sample_from_snapshot(
        snapshot_of(SNAPSHOTS[0]["snapshot"]), 0, DEFAULT_PROFILES, "quest_touch", {}, AnalogPress()
    )
    assert yaw_of(sample.poses["head"].orientation_xyzw) == pytest.approx(math.pi / 2)
    assert yaw_of(sample.poses["waist"].orientation_xyzw) == pytest.approx(math.pi / 2)


# --------------------------------------------------------------------------- Monado recording

RECORDING = json.loads((FIXTURES / "openxr" / "monado_recording.json").read_text())
TOUCH = "/interaction_profiles/oculus/touch_controller"
INDEX = "/interaction_profiles/valve/index_controller"


def xr_to_zup(p: list[float], q: list[float]) -> tuple[list[float], list[float]]:
    """docs/webxr.md's change of basis written out (x_zup = -z, y_zup = -x, z_zup = y)."""
    return [-p[2], -p[0], p[1]], [-q[2], -q[0], q[1], q[3]]


def expected_inputs(layout: str, side: str, sent: dict) -> tuple[dict, dict]:
    """Buttons and axes a layout names for what was set on Monado's Index controllers."""
    g = sent.get
    pressed = {k: g(k, 0.0) >= 0.6 for k in ("squeeze_value", "trigger_value", "trackpad_force")}
    stick, pad = g("thumbstick", [0.0, 0.0]), g("trackpad", [0.0, 0.0])
    if layout == "index":
        buttons = {
            "trigger": g("trigger_click", False),
            "grip": pressed["squeeze_value"],
            "thumbstick": g("thumbstick_click", False),
            "touchpad": pressed["trackpad_force"],
            "a": g("a_click", False),
            "b": g("b_click", False),
        }
        axes = {"touchpad_x": pad[0], "touchpad_y": pad[1]}
    else:  # Touch, as Monado emulates it on an Index controller: a/b of the left are x/y
        face = ("x", "y") if side == "left" else ("a", "b")
        buttons = {
            "trigger": pressed["trigger_value"],
            "grip": pressed["squeeze_value"],
            "thumbstick": g("thumbstick_click", False),
            face[0]: g("a_click", False),
            face[1]: g("b_click", False),
            "thumbrest": False,  # an Index controller has no thumb rest
        }
        axes = {}
    axes |= {
        "trigger": g("trigger_value", 0.0),
        "grip": g("squeeze_value", 0.0),
        "thumbstick_x": stick[0],
        "thumbstick_y": stick[1],
    }
    return buttons, axes


def test_the_recording_comes_from_monado() -> None:
    assert "Monado 25" in RECORDING["runtime"] and "headless" in RECORDING["runtime"]
    profiles = {h["profile"] for c in RECORDING["cases"] for h in c["snapshot"]["hands"].values()}
    assert profiles == {TOUCH, INDEX}


@pytest.mark.parametrize("case", RECORDING["cases"], ids=lambda c: c["name"])
def test_monado_recording_converts_to_what_was_set(case: dict) -> None:
    """Recorded from Monado by ./teleop openxr-test; expected values from what the test set on
    its remote driver (not from this code's output)."""
    sample = sample_from_snapshot(
        snapshot_of(case["snapshot"]), 1, DEFAULT_PROFILES, "quest_touch", {}, AnalogPress()
    )
    sent = case["sent"]
    assert set(sample.poses) == {"head", "left", "right"}  # no waist: Monado 25 has no tracker
    for name in ("head", "left", "right"):
        p, q = xr_to_zup(sent[name]["p"], sent[name]["q"])
        np.testing.assert_allclose(sample.poses[name].position_m, p, atol=1e-6)
        got = sample.poses[name].orientation_xyzw
        assert abs(abs(float(np.dot(got, q))) - 1.0) < 1e-6, (name, case["why"])
    for side in ("left", "right"):
        ctrl = sample.controllers[side]
        buttons, axes = expected_inputs(ctrl.layout, side, sent[side]["inputs"])
        assert ctrl.layout == ("quest_touch" if "touch" in case["name"] else "index")
        assert ctrl.buttons == buttons, (side, case["why"])
        assert ctrl.axes == pytest.approx(axes, abs=1e-6), (side, case["why"])


@pytest.mark.parametrize("profile", [INDEX, TOUCH], ids=["index", "touch"])
def test_the_runtime_bound_every_suggested_input(profile: str) -> None:
    """Monado reported every action bound for a profile as active on the right hands, and
    nothing else: the binding paths of BINDINGS exist (a wrong path is refused or inactive)."""
    cases = [c for c in RECORDING["cases"] if c["snapshot"]["hands"]["left"]["profile"] == profile]
    assert cases
    for side in ("left", "right"):
        want = set()
        for action, specs in BINDINGS[profile].items():
            for spec in specs:
                only, _, _ = spec.rpartition(":")
                if action != "grip_pose" and only in ("", side):
                    want.add(action)
        for case in cases:
            h = case["snapshot"]["hands"][side]
            assert set(h["bools"]) | set(h["floats"]) | set(h["vec2"]) == want, (side, profile)


def test_hand_written_snapshots_agree_with_the_runtime_on_active_actions() -> None:
    """A hand-only action (Touch x/y left, a/b right) is inactive, hence absent, on the other
    hand, as Monado reports it; the hand-written cases follow that."""
    recorded = {
        (c["snapshot"]["hands"][s]["profile"], s): set(c["snapshot"]["hands"][s]["bools"])
        for c in RECORDING["cases"]
        for s in ("left", "right")
    }
    for case in SNAPSHOTS:
        for side, h in case["snapshot"]["hands"].items():
            if (h["profile"], side) in recorded:
                assert set(h["bools"]) == recorded[(h["profile"], side)], (case["name"], side)


def test_graphics_choice_follows_the_runtime_extensions() -> None:
    from astro_teleop.services.tracker_gateway.sources.openxr import choose_graphics

    monado = {"XR_MND_headless", "XR_KHR_convert_timespec_time", "XR_KHR_opengl_enable"}
    assert choose_graphics("auto", monado) == "headless"
    assert choose_graphics("opengl", monado) == "opengl"
    assert choose_graphics("auto", {"XR_KHR_opengl_enable"}) == "opengl"  # SteamVR
    with pytest.raises(TrackerSourceError, match="lacks XR_MND_headless"):
        choose_graphics("headless", {"XR_KHR_opengl_enable"})
    with pytest.raises(TrackerSourceError, match="lacks XR_KHR_opengl_enable"):
        choose_graphics("auto", {"XR_KHR_vulkan_enable2"})


def test_openxr_test_script_parses_and_is_wired() -> None:
    import subprocess

    root = Path(__file__).parents[1]
    for script in ("ci/openxr_test.sh", "ci/openxr/in_container.sh"):
        subprocess.run(["bash", "-n", str(root / script)], check=True)
    assert "openxr-test)" in (root / "teleop").read_text()
    assert "./teleop openxr-test" in (root / ".ci" / "run").read_text()
