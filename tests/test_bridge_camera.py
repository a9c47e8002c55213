"""The bridge's camera: the simulator renders the head camera's view, the bridge stamps, encodes
and publishes it as ``CameraFrame`` on real loopback Zenoh, and its config names bad keys."""

from __future__ import annotations

import io
import threading
import time
from typing import Any

import numpy as np
import pytest
from helpers_bridge import astro_model, astro_spec, bridge_rig
from PIL import Image

from astro_teleop.common import frame_stamp
from astro_teleop.common.config import ConfigError, from_mapping, load_toml
from astro_teleop.common.messages import CameraFrame, decode
from astro_teleop.services.robot_bridge.config import BridgeConfig
from astro_teleop.services.robot_bridge.drivers import DriverError
from astro_teleop.services.robot_bridge.drivers.sim_astro import SimAstro, SimAstroConfig
from astro_teleop.services.robot_bridge.spec import RobotSpec

W, H = 640, 480
ARM_UP = {  # the right hand raised in front of the head camera
    "right_shoulder_pitch": -1.4,
    "right_shoulder_roll": -0.1,
    "right_elbow": 0.6,
}


# ------------------------------------------------------------------ configuration


@pytest.mark.parametrize(
    ("table", "key", "says"),
    [
        ({"camera": {"widht_px": 640}}, "camera.widht_px", "unknown key; valid keys: enabled"),
        ({"camera": {"rate_hz": 0.0}}, "camera.rate_hz", "(0, 120]"),
        ({"camera": {"width_px": 320}}, "camera.width_px", "384..8192"),
        ({"camera": {"height_px": 16}}, "camera.height_px", "32..8192"),
        ({"camera": {"jpeg_quality": 100}}, "camera.jpeg_quality", "1..95"),
        ({"camera": {"name": "head/left"}}, "camera.name", "one key segment"),
        ({"camera": {"enabled": "yes"}}, "camera.enabled", "true or false"),
        ({"camera": {"width_px": 640.5}}, "camera.width_px", "integer"),
        (
            {"driver": {"options": {"camera_fov_x_deg": 200.0}}},
            "driver.options.camera_fov_x_deg",
            "(10, 170)",
        ),
        (
            {"driver": {"options": {"camera_pich_down_deg": 10.0}}},
            "driver.options.camera_pich_down_deg",
            "camera_pitch_down_deg",
        ),
    ],
)
def test_bad_camera_keys_are_named(table: dict[str, Any], key: str, says: str) -> None:
    with pytest.raises(ConfigError) as err:
        from_mapping(BridgeConfig, table)
    assert err.value.key == key, err.value
    assert says in str(err.value), err.value


def test_a_bad_camera_key_in_a_file_names_the_file(tmp_path: Any) -> None:
    path = tmp_path / "bridge.toml"
    path.write_text("[camera]\nrate_hz = -5.0\n")
    with pytest.raises(ConfigError, match=r"bridge\.toml: camera\.rate_hz: must be in"):
        load_toml(BridgeConfig, path)


# ------------------------------------------------------------------ the simulated camera


def _sim(initial: dict[str, float] | None = None, spec: RobotSpec | None = None) -> SimAstro:
    driver = SimAstro(SimAstroConfig(initial_position_rad=initial or {}), spec or astro_spec())
    driver.connect()
    return driver


def test_the_image_changes_when_the_arm_moves_into_view() -> None:
    still = _sim()
    raised = _sim(ARM_UP)
    try:
        a = still.capture("head", W, H)
        b = still.capture("head", W, H)
        up = raised.capture("head", W, H)
    finally:
        still.disconnect()
        raised.disconnect()
    assert a.rgb.shape == (H, W, 3) and a.rgb.dtype == np.uint8 and a.rgb.flags.writeable
    np.testing.assert_array_equal(a.rgb, b.rgb)  # same state, same image
    assert a.stamp_ns > 0 and b.stamp_ns >= a.stamp_ns
    diff = np.abs(up.rgb.astype(int) - a.rgb.astype(int)).max(axis=2)
    changed = diff > 30
    # The raised arm covers part of the right half of the image (the robot's right).
    assert changed[:, W // 2 :].mean() > 0.05, changed[:, W // 2 :].mean()
    assert changed[:, : W // 4].mean() < 0.01, "the left side of the view changed"
    # Something is in front of the robot at rest: the table, the box, the floor, its hands.
    colours = {tuple(c) for c in a.rgb[::8, ::8].reshape(-1, 3)}
    assert len(colours) > 10


def test_a_spec_without_geometry_has_no_camera() -> None:
    bare = astro_spec()
    bare = RobotSpec(
        joint_names=bare.joint_names,
        q_lower=bare.q_lower,
        q_upper=bare.q_upper,
        v_max=bare.v_max,
        a_max=bare.a_max,
        q_neutral=bare.q_neutral,
    )
    driver = _sim(spec=bare)
    try:
        assert driver.camera_names() == ()
        with pytest.raises(DriverError, match="has no camera 'head'"):
            driver.capture("head", W, H)
    finally:
        driver.disconnect()
    assert _sim().camera_names() == ("head",)


# ------------------------------------------------------------------ the bridge on Zenoh


class Frames:
    """Camera frames as they arrive (receive time, raw payload size, decoded message)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.items: list[tuple[int, int, CameraFrame]] = []

    def on_sample(self, sample: Any) -> None:
        payload = sample.payload.to_bytes()
        msg = decode(payload, CameraFrame)
        with self.lock:
            self.items.append((time.time_ns(), len(payload), msg))

    def snapshot(self) -> list[tuple[int, int, CameraFrame]]:
        with self.lock:
            return list(self.items)


def test_the_simulator_bridge_publishes_stamped_jpeg_frames_at_15_hz_or_more() -> None:
    with bridge_rig(robot_model=astro_model()) as rig:
        keys = rig.bridge.keys
        time.sleep(0.5)  # nobody subscribes yet: the camera idles
        idle = rig.counters()
        assert idle["camera_frames"] == 0 and idle["camera_idle_no_subscriber"] > 0
        frames = Frames()
        sub = rig.session.declare_subscriber(keys.camera("head"), frames.on_sample)
        try:
            deadline = time.monotonic() + 20.0
            while len(frames.snapshot()) < 5 and time.monotonic() < deadline:
                time.sleep(0.05)
            t0 = time.monotonic()
            n0 = len(frames.snapshot())
            time.sleep(3.0)
            got = frames.snapshot()
            rate_hz = (len(got) - n0) / (time.monotonic() - t0)
        finally:
            sub.undeclare()
        diag = rig.bridge.diagnostics()
    assert len(got) > 10, f"{len(got)} frames; bridge counters {rig.counters()}"
    assert rate_hz >= 15.0, f"{rate_hz:.1f} frames/s; counters {diag.counters}"
    stamps = [m.header.stamp_ns for _, _, m in got]
    span_s = (stamps[-1] - stamps[n0]) * 1e-9
    assert (len(got) - 1 - n0) / span_s >= 15.0  # the capture stamps agree
    sizes = []
    for received_ns, size, msg in got:
        assert (msg.name, msg.width, msg.height, msg.encoding) == ("head", W, H, "jpeg")
        assert msg.header.origin_ns == msg.header.stamp_ns <= received_ns
        assert msg.header.source == rig.bridge.header.source
        image = Image.open(io.BytesIO(msg.data))
        assert image.format == "JPEG" and image.size == (W, H)
        pixels = np.asarray(image.convert("RGB"))
        stamp = frame_stamp.decode(pixels)
        assert stamp is not None, "no frame stamp in the image"
        assert abs(stamp - frame_stamp.stamp_ms_of(msg.header.stamp_ns)) <= 1
        sizes.append(size)
    seqs = [m.header.seq for _, _, m in got]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert 5_000 < np.median(sizes) < 200_000, sizes[:5]
    stages = {s.stage: s for s in diag.latencies}
    assert {"camera_capture", "camera_encode", "camera_capture->sent"} <= stages.keys()
    assert diag.counters["camera_frames"] >= len(got) and diag.counters["camera_errors"] == 0
    assert diag.values["camera_frame_kb"] > 0
    print(
        f"\ncamera: {rate_hz:.1f} frames/s, median {np.median(sizes) / 1e3:.1f} kB, capture "
        f"p50 {stages['camera_capture'].p50_ms:.1f} ms, encode p50 "
        f"{stages['camera_encode'].p50_ms:.1f} ms, capture->sent p50 "
        f"{stages['camera_capture->sent'].p50_ms:.1f} ms; bridge loop {diag.rate_hz:.0f} Hz"
    )


def test_a_camera_the_driver_lacks_is_a_warning_and_the_bridge_runs_without(
    caplog: pytest.LogCaptureFixture,
) -> None:
    with caplog.at_level("WARNING"), bridge_rig({"camera": {"name": "wrist"}}) as rig:
        assert rig.bridge.camera is None
        assert rig.states.wait_for(lambda m: True, 5.0) is not None
    warned = [r.getMessage() for r in caplog.records if "camera 'wrist'" in r.getMessage()]
    assert warned and "its cameras: head" in warned[0], warned


def test_camera_off_publishes_nothing() -> None:
    with bridge_rig({"camera": {"enabled": False}}, robot_model=astro_model()) as rig:
        frames = Frames()
        sub = rig.session.declare_subscriber(rig.bridge.keys.all_cameras, frames.on_sample)
        time.sleep(1.0)
        sub.undeclare()
        assert rig.bridge.camera is None and frames.snapshot() == []
        assert not any(k.startswith("camera_") for k in rig.counters())
