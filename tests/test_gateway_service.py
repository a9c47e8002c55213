"""The gateway as a service: real loopback Zenoh, the CLI, SIGINT, config errors."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from netutil import free_port, loopback_router, peer_config

from astro_teleop.common.config import ConfigError, load_toml
from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import Diagnostics, TrackerFrame, decode, now_ns
from astro_teleop.common.zenoh_session import open_session
from astro_teleop.services.launcher import die_with_parent
from astro_teleop.services.tracker_gateway.config import GatewayConfig
from astro_teleop.services.tracker_gateway.gateway import TrackerGateway
from astro_teleop.services.tracker_gateway.recording import read_recording
from astro_teleop.services.tracker_gateway.sources.scripted import (
    ScriptedMotion,
    ScriptedSourceConfig,
)

CLI = [sys.executable, "-m", "astro_teleop.services.cli"]


def gateway_config(endpoint: str, tmp_path: Path, **over) -> GatewayConfig:
    data = {
        "zenoh": {"mode": "peer", "connect": [endpoint]},
        "source": {"type": "scripted", "options": {"seed": 2}},
        "calibration": {"file": str(tmp_path / "cal.json")},
    }
    data.update(over)
    return load_toml(GatewayConfig, None, data)


class Collector:
    """Decodes every sample of one message type with its arrival time."""

    def __init__(self, cls: type) -> None:
        self.cls = cls
        self.items: list[tuple[int, object]] = []
        self.lock = threading.Lock()
        self.first = threading.Event()

    def __call__(self, sample) -> None:
        t = now_ns()
        msg = decode(sample.payload.to_bytes(), self.cls)  # strict: raises if invalid
        with self.lock:
            self.items.append((t, msg))
        self.first.set()


def test_gateway_publishes_valid_tracker_frames_at_90_hz(tmp_path):
    keys = Keys()
    with loopback_router() as (_router, endpoint), open_session(peer_config(endpoint)) as session:
        frames, diags = Collector(TrackerFrame), Collector(Diagnostics)
        token_up, token_gone = threading.Event(), threading.Event()
        token_keys: list[str] = []

        def on_token(sample) -> None:
            token_keys.append(str(sample.key_expr))
            (token_up if sample.kind == zenoh.SampleKind.PUT else token_gone).set()

        subs = [
            session.declare_subscriber(keys.trackers, frames),
            session.declare_subscriber(keys.diagnostics("gateway"), diags),
            session.liveliness().declare_subscriber(keys.all_alive, on_token, history=True),
        ]
        gw = TrackerGateway(gateway_config(endpoint, tmp_path))
        stop = threading.Event()
        thread = threading.Thread(target=gw.run, args=(stop,), daemon=True)
        thread.start()
        assert frames.first.wait(10.0)
        assert token_up.wait(10.0), "the gateway declared no liveliness token"
        time.sleep(1.6)
        stop.set()
        thread.join(2.0)
        assert not thread.is_alive()
        assert token_gone.wait(10.0), "the gateway's liveliness token outlived it"
        for s in subs:
            s.undeclare()
    assert set(token_keys) == {keys.alive("gateway")}

    items = frames.items
    assert len(items) > 120
    msgs: list[TrackerFrame] = [m for _, m in items]
    seqs = [m.header.seq for m in msgs]
    assert all(b > a for a, b in itertools.pairwise(seqs))
    # A loaded 2-core machine may drop a few frames (publisher congestion control: drop).
    assert len(seqs) >= 0.95 * (seqs[-1] - seqs[0] + 1)
    stamps = np.array([m.header.stamp_ns for m in msgs]) * 1e-9
    window = stamps > stamps[0] + 0.3
    rate = (seqs[-1] - seqs[int(np.argmax(window))]) / (stamps[-1] - stamps[window][0])
    d = diags.items[-1][1]
    # What arrived is what the gateway says it achieved; 90 Hz itself is the benchmarks' job,
    # here only a gross stall fails (a busy 2-core machine).
    assert rate == pytest.approx(d.rate_hz, rel=0.1), (rate, d.rate_hz)
    assert 45.0 < rate < 95.0, rate  # published frames per second
    for t_recv, m in items:
        assert m.frame == "robot_base"
        assert [p.name for p in m.trackers] == ["head", "left", "right", "waist"]
        assert all(p.sensed_ns == m.header.origin_ns for p in m.trackers)
        assert m.header.origin_ns <= m.header.stamp_ns <= t_recv
        assert m.header.stamp_ns - m.header.origin_ns < 50e6
        assert m.header.source == "gateway/0"
        assert {c.side for c in m.controllers} == {"left", "right"}
        assert [g.side for g in m.operator.grasps] == ["left", "right"]
    age = np.array([m.header.stamp_ns - m.header.origin_ns for m in msgs]) * 1e-6
    assert np.median(age) < 10.0  # [ms] sensed -> sent inside the gateway (~0.1 ms idle)
    # scripted demo timeline: calibrate at 0.5 s, enable from 1.0 s
    assert not msgs[0].operator.calibrated and msgs[-1].operator.calibrated
    assert msgs[-1].operator.enabled
    assert msgs[-1].operator.engaged_sets == ["left_arm", "right_arm", "head", "torso"]
    assert (tmp_path / "cal.json").is_file()
    head = np.array(msgs[-1].trackers[0].pose.position_m)
    assert np.linalg.norm(head - [0.0, 0.0, 0.92]) < 0.1  # near Astro's neutral head
    assert 2 <= len(diags.items) <= 6
    assert d.service == "gateway" and d.counters["frames"] > 100
    assert d.values["calibrated"] == 1.0 and "sensed->sent" in [s.stage for s in d.latencies]


def test_stored_calibration_is_reloaded_at_start(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    first = TrackerGateway(gateway_config(endpoint, tmp_path))
    neutral = ScriptedMotion(ScriptedSourceConfig(motion=False, operator_height_m=1.9)).sample_at(0)
    assert not first.calibration.calibrated
    assert first.calibrate(neutral)
    second = TrackerGateway(gateway_config(endpoint, tmp_path))
    assert second.calibration.calibrated
    assert second.calibration.operator_head_height_m == pytest.approx(0.932 * 1.9)
    frame = second.process(neutral)
    assert frame.operator.calibrated
    off = TrackerGateway(
        gateway_config(
            endpoint,
            tmp_path,
            calibration={"file": str(tmp_path / "cal.json"), "load_on_start": False},
        )
    )
    assert not off.calibration.calibrated


def test_bad_config_names_the_key_and_the_valid_choices(tmp_path):
    bad = tmp_path / "gw.toml"
    bad.write_text('[source]\ntype = "kinect"\n')
    with pytest.raises(ConfigError, match=r"source\.type: unknown tracker source 'kinect'; valid"):
        load_toml(GatewayConfig, bad)
    bad.write_text("[scaling]\nleft_armm = 0.5\n")
    with pytest.raises(
        ConfigError, match=r"scaling\.left_armm: unknown key; valid keys: head, left_arm"
    ):
        load_toml(GatewayConfig, bad)
    bad.write_text('[input]\nselected_sets = ["left_arm", "legs"]\n')
    with pytest.raises(ConfigError, match=r"input\.selected_sets\[1\]: unknown joint set 'legs'"):
        load_toml(GatewayConfig, bad)
    cfg = load_toml(GatewayConfig, None, {"input": {"layout": "wiimote"}})
    with pytest.raises(
        ConfigError,
        match=r"input\.layout: unknown layout 'wiimote'; valid choices: hand, index, quest_touch",
    ):
        TrackerGateway(cfg)
    # the shipped example parses
    example = Path(__file__).resolve().parents[1] / "services/tracker_gateway/gateway.toml"
    assert load_toml(GatewayConfig, example).source.type == "scripted"
    # and the CLI reports a bad file with the key and exits 2
    bad.write_text('[source]\ntype = "kinect"\n')
    r = subprocess.run(
        [*CLI, "gateway", "-c", str(bad)], capture_output=True, text=True, timeout=30
    )
    assert r.returncode == 2
    assert (
        "source.type" in r.stderr and "valid choices: scripted, replay, webxr, openxr" in r.stderr
    )
    bad.write_text("[source.options]\nsead = 3\n")
    r = subprocess.run(
        [*CLI, "gateway", "-c", str(bad)], capture_output=True, text=True, timeout=30
    )
    assert r.returncode == 2
    assert "source.options.sead: unknown key; valid keys:" in r.stderr


def test_gateway_help_runs():
    r = subprocess.run([*CLI, "gateway", "--help"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    for flag in ("--source", "--record", "--replay", "--layout", "--connect", "--config"):
        assert flag in r.stdout


def test_subprocess_gateway_records_and_stops_on_sigint_within_2_s(tmp_path):
    keys = Keys()
    rec = tmp_path / "session.trk"
    with loopback_router() as (router, endpoint):
        frames = Collector(TrackerFrame)
        sub = router.declare_subscriber(keys.trackers, frames)
        proc = subprocess.Popen(
            [
                *CLI,
                "gateway",
                "--connect",
                endpoint,
                "--record",
                str(rec),
                "--calibration-file",
                str(tmp_path / "cal.json"),
                "--log-level",
                "WARNING",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            preexec_fn=die_with_parent,
        )
        try:
            assert frames.first.wait(20.0), "no frame from the subprocess gateway"
            time.sleep(0.3)
            t0 = time.perf_counter()
            proc.send_signal(signal.SIGINT)
            rc = proc.wait(timeout=5.0)
            elapsed = time.perf_counter() - t0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        sub.undeclare()
    stderr = proc.stderr.read() if proc.stderr else ""
    assert rc == 0, stderr
    assert elapsed < 2.0, elapsed
    header, samples = read_recording(rec)
    recorded = list(samples)
    assert header["source"] == "scripted" and len(recorded) >= 20
    assert [s.seq for s in recorded] == sorted(s.seq for s in recorded)
