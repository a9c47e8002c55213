"""Tracker sources: scripted (reproducible, smooth, injectable), recording + replay, factory."""

from __future__ import annotations

import threading
import time

import msgpack
import numpy as np
import pytest

from astro_teleop.common.clock import SteppedClock
from astro_teleop.common.config import ConfigError
from astro_teleop.common.messages import Pose
from astro_teleop.common.rotations import quat_to_matrix, rotation_angle
from astro_teleop.services.tracker_gateway.recording import (
    RecordingError,
    TrackerRecorder,
    read_recording,
)
from astro_teleop.services.tracker_gateway.sources import KNOWN_SOURCES, create_source
from astro_teleop.services.tracker_gateway.sources.base import TrackerSourceError
from astro_teleop.services.tracker_gateway.sources.replay import ReplaySource, ReplaySourceConfig
from astro_teleop.services.tracker_gateway.sources.scripted import (
    ScriptedMotion,
    ScriptedSource,
    ScriptedSourceConfig,
)

TRACKERS = ("head", "left", "right", "waist")


def trajectory(motion: ScriptedMotion, duration_s: float, rate_hz: float):
    n = int(duration_s * rate_hz)
    pos = {k: np.empty((n, 3)) for k in TRACKERS}
    rot = {k: [] for k in TRACKERS}
    for i in range(n):
        poses = motion.poses_at(i / rate_hz)
        for k in TRACKERS:
            pos[k][i] = poses[k].position_m
            rot[k].append(quat_to_matrix(poses[k].orientation_xyzw))
    return pos, rot


def test_scripted_motion_is_reproducible_from_the_seed():
    a = ScriptedMotion(ScriptedSourceConfig(seed=11))
    b = ScriptedMotion(ScriptedSourceConfig(seed=11))
    c = ScriptedMotion(ScriptedSourceConfig(seed=12))
    for t in (0.0, 1.7, 4.2, 33.3):
        assert a.sample_at(t) == b.sample_at(t)
    assert a.sample_at(5.0).poses != c.sample_at(5.0).poses


def test_scripted_motion_is_smooth_and_within_human_ranges():
    rate = 100.0
    dt = 1.0 / rate
    motion = ScriptedMotion(ScriptedSourceConfig(seed=3))
    pos, rot = trajectory(motion, 20.0, rate)
    neutral = motion.neutral_body()
    for k in TRACKERS:
        v = np.linalg.norm(np.diff(pos[k], axis=0), axis=1) / dt
        acc = np.linalg.norm(np.diff(pos[k], n=2, axis=0), axis=1) / dt**2
        w = (
            np.array(
                [rotation_angle(r1 @ r0.T) for r0, r1 in zip(rot[k], rot[k][1:], strict=False)]
            )
            / dt
        )
        assert v.max() < 0.5, k  # [m/s]
        assert acc.max() < 3.0, k  # [m/s^2]
        assert w.max() < 2.5, k  # [rad/s]
        assert np.abs(pos[k] - neutral[k]).max() < 0.2, k  # [m]
    # it really moves (the hands sweep several centimetres)
    assert np.ptp(pos["left"], axis=0).max() > 0.1
    # and holds the exact neutral pose before the motion starts (for the calibration press)
    np.testing.assert_allclose(
        pos["left"][: int(0.9 * rate)], neutral["left"][None].repeat(int(0.9 * rate), 0)
    )


def test_scripted_source_timing_and_overrides():
    clock = SteppedClock()
    src = ScriptedSource(ScriptedSourceConfig(rate_hz=90.0), clock=clock)
    with src:
        first = [src.read(0.5) for _ in range(3)]  # sample 0 at once, then one per period
        pose = Pose([1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0])
        src.override(
            poses={"left": pose, "waist": None}, buttons={"right": {"enable": False, "x": True}}
        )
        t0 = clock.now_s()
        samples = [src.read(0.5) for _ in range(45)]
        elapsed = clock.now_s() - t0
        clock.advance(1.0)  # the reader stalls for 90 periods: no burst of stale samples
        late = [src.read(0.5) for _ in range(3)]
        src.clear_overrides()
        after = src.read(0.5)
    assert [s.seq for s in first] == [0, 1, 2]
    assert elapsed == pytest.approx(45 / 90.0)  # 45 samples at 90 Hz
    assert late[0].seq - samples[-1].seq > 80 and src.skipped > 0
    assert [s.seq for s in late[1:]] == [late[0].seq + 1, late[0].seq + 2]
    assert all(s.poses["left"] == pose and "waist" not in s.poses for s in samples)
    assert all(s.controllers["right"].buttons["x"] for s in samples)
    assert "waist" in after.poses and after.poses["left"] != pose
    seqs = [s.seq for s in samples]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)


def test_scripted_source_close_wakes_a_blocked_read():
    src = ScriptedSource(ScriptedSourceConfig(rate_hz=0.5))
    src.open()
    src.read(0.1)  # sample 0 is due at once
    threading.Timer(0.1, src.close).start()
    t0 = time.perf_counter()
    assert src.read(1.5) is None
    assert time.perf_counter() - t0 < 0.5


def test_record_then_replay_gives_the_same_samples_and_timing(tmp_path):
    path = tmp_path / "session.trk"
    live = ScriptedSource(ScriptedSourceConfig(seed=5, rate_hz=90.0))
    recorded = []
    with live, TrackerRecorder(path, "scripted") as rec:
        for _ in range(60):
            s = live.read(0.5)
            rec.write(s)
            recorded.append(s)
    header, it = read_recording(path)
    assert header["format"] == "astro-teleop-trackers" and header["source"] == "scripted"
    assert list(it) == recorded

    # Every wait wakes 2 ms late, as on a loaded machine.
    clock = SteppedClock(overshoot_s=0.002)
    replay = ReplaySource(ReplaySourceConfig(path=str(path), restamp=False), clock=clock)
    with replay:
        t_emit, got = [], []
        for _ in range(60):
            got.append(replay.read(0.5))
            t_emit.append(clock.now_s())
        assert replay.read(0.05) is None and replay.status()["finished"]
    assert got == recorded
    # replay follows the recorded schedule (absolute offsets from the first sample): the
    # overshoot of each wait does not accumulate
    rec_off = (np.array([s.sensed_ns for s in recorded]) - recorded[0].sensed_ns) * 1e-9
    err = (np.array(t_emit) - t_emit[0]) - rec_off
    assert np.all(err >= -1e-9) and err.max() <= 0.002 + 1e-9


def test_replay_loops_and_scales_the_rate(tmp_path):
    path = tmp_path / "short.trk"
    motion = ScriptedMotion(ScriptedSourceConfig())
    with TrackerRecorder(path) as rec:
        for k in range(10):
            rec.write(motion.sample_at(k / 50, seq=k, sensed_ns=1_000_000_000 + k * 20_000_000))
    clock = SteppedClock()
    src = ReplaySource(ReplaySourceConfig(path=str(path), loop=True, rate_scale=2.0), clock=clock)
    with src:
        t0 = clock.now_s()
        got = [src.read(0.5) for _ in range(25)]
        elapsed = clock.now_s() - t0
    assert [s.seq for s in got] == [k % 10 for k in range(25)]
    assert src.loops == 2
    assert elapsed == pytest.approx(0.24)  # 24 periods of 20 ms at 2x
    stamps = [s.sensed_ns for s in got]
    assert stamps == sorted(stamps)  # restamped at emission


def test_bad_recordings_are_refused(tmp_path):
    bad = tmp_path / "bad.trk"
    bad.write_bytes(msgpack.packb({"format": "something-else", "version": 1}))
    with pytest.raises(RecordingError, match="not an astro-teleop-trackers recording"):
        read_recording(bad)
    bad.write_bytes(msgpack.packb({"format": "astro-teleop-trackers", "version": 99}))
    with pytest.raises(RecordingError, match="version 99"):
        read_recording(bad)
    bad.write_bytes(
        msgpack.packb({"format": "astro-teleop-trackers", "version": 1})
        + msgpack.packb({"t": 1, "seq": 0, "poses": {"elbow": [0] * 7}})
    )
    _, it = read_recording(bad)
    with pytest.raises(RecordingError, match="record 1: unknown tracker 'elbow'"):
        list(it)
    with pytest.raises(TrackerSourceError, match="recording not found"):
        ReplaySource(ReplaySourceConfig(path=str(tmp_path / "missing.trk"))).open()


def test_create_source_by_name_and_config_errors():
    src = create_source("scripted", {"seed": 4, "rate_hz": 60.0})
    assert isinstance(src, ScriptedSource) and src.config.seed == 4
    assert KNOWN_SOURCES == ("scripted", "replay", "webxr", "openxr")
    with pytest.raises(
        ConfigError,
        match=r"source\.type: unknown tracker source 'kinect'; "
        r"valid choices: scripted, replay, webxr, openxr",
    ):
        create_source("kinect", {})
    with pytest.raises(
        ConfigError, match=r"source\.options\.sead: unknown key; valid keys: .*seed"
    ):
        create_source("scripted", {"sead": 1})
    with pytest.raises(ConfigError, match=r"source\.options\.inputs: invalid choice 'dmeo'"):
        create_source("scripted", {"inputs": "dmeo"})
    with pytest.raises(ConfigError, match=r"source\.options\.rate_scale: must be > 0"):
        create_source("replay", {"rate_scale": 0.0})


def test_a_source_that_cannot_be_imported_is_a_clear_error(monkeypatch):
    import sys

    from astro_teleop.services.tracker_gateway.sources.base import SOURCES

    monkeypatch.delitem(SOURCES, "openxr", raising=False)
    monkeypatch.setitem(sys.modules, "astro_teleop.services.tracker_gateway.sources.openxr", None)
    with pytest.raises(TrackerSourceError, match="tracker source 'openxr' cannot be loaded"):
        create_source("openxr", {})
