"""Episode marks: the ``episode`` action in every layout, ``OperatorState.episode`` on the wire,
the recorder's events and ``astro-teleop export`` cutting a recording where the operator marked.

The recording test runs ``astro-teleop record`` as a process on a loopback router against a
stream whose tracker frames come from the gateway's own ``process`` on scripted controller
inputs (the operator presses the episode button four times: two episodes)."""

from __future__ import annotations

import argparse
import json
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from helpers_gateway import ScaledOperator, controllers, sample
from stackutil import CLI, interrupt_and_wait, spawn
from test_gateway_input import LAYOUTS, RATE_HZ, grips, play
from test_record_session import _check
from test_record_support import (
    RecorderWatch,
    client_config,
    joint_state,
    lossless_router,
    tracker_frame,
    write_recording,
)

from astro_teleop.common.config import load_toml
from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import (
    Header,
    JointCommand,
    MessageError,
    OperatorState,
    TrackerFrame,
    decode,
    encode,
)
from astro_teleop.common.zenoh_session import open_session
from astro_teleop.services.mr_preview.status import StatusBoard
from astro_teleop.services.recorder import export
from astro_teleop.services.recorder.config import RecorderConfig
from astro_teleop.services.recorder.episodes import (
    EVENT_SCHEMA,
    EVENTS_TOPIC,
    EpisodeMarker,
    episodes_of,
    marked_episodes,
)
from astro_teleop.services.recorder.reader import RecordingFile
from astro_teleop.services.recorder.session_file import StaticInfo
from astro_teleop.services.recorder.writer import Item, RecordingWriter
from astro_teleop.services.tracker_gateway.config import GatewayConfig
from astro_teleop.services.tracker_gateway.gateway import TrackerGateway
from astro_teleop.services.tracker_gateway.robot_neutral import astro_fallback

KEYS = Keys()
ROOT = KEYS.root

# ------------------------------------------------------------------ the wire


def _raw_frame(episode: object) -> dict:
    d = msgpack.unpackb(encode(tracker_frame(1)), raw=False)
    d["operator"]["episode"] = episode
    return d


def test_episode_round_trips_and_is_validated() -> None:
    f = tracker_frame(3)
    f.operator.episode = 12
    assert decode(encode(f), TrackerFrame).operator.episode == 12
    assert OperatorState().episode == 0  # constructors elsewhere keep working
    for value, code in ((-1, "episode_negative"), (True, "wrong_type"), (1.0, "wrong_type")):
        with pytest.raises(MessageError) as err:
            decode(msgpack.packb(_raw_frame(value)))
        assert (err.value.code, err.value.field) == (code, "operator.episode"), err.value
    d = _raw_frame(0)
    del d["operator"]["episode"]
    with pytest.raises(MessageError) as err:
        decode(msgpack.packb(d))
    assert (err.value.code, err.value.field) == ("missing_field", "operator.episode")


# ------------------------------------------------------------------ layouts and the gateway

# How each layout's episode input is pressed (the left and right controller state while held).
PRESS = {
    "quest_touch": {"rb": {"thumbstick": True}},
    "index": {"rb": {"thumbstick": True}},
    "vive_wand": {"ra": {"touchpad_y": 0.95}},
    "webxr_generic": {"ra": {"thumbstick_y": 0.9}},
    "scripted": {"rb": {"episode": True}},
    "hand": {"rb": {"palm_up": True}},
}


def test_every_layout_binds_episode_to_an_input_nothing_else_reads() -> None:
    assert set(PRESS) == set(LAYOUTS)
    for name, layout in LAYOUTS.items():
        b = layout.actions["episode"]
        mine = {(r.side, r.kind, r.name) for r in b.refs}
        for action, other in layout.actions.items():
            if action != "episode":
                shared = mine & {(r.side, r.kind, r.name) for r in other.refs}
                assert not shared, (name, action, shared)
        # A brush of the input must not cut an episode where it sits under a thumb.
        assert b.gesture == ("press" if name == "scripted" else "long"), name


@pytest.mark.parametrize("layout", sorted(PRESS))
def test_the_episode_input_toggles_numbered_episodes_and_nothing_else(layout: str) -> None:
    long = LAYOUTS[layout].actions["episode"].gesture == "long"
    hold_s = 1.3 if long else 0.15
    starts = [0.5, 2.5, 4.5, 6.5]  # start 1, end, start 2, end
    brush = 8.5  # a short touch: ignored by a long gesture (scripted: press, not tested)

    def state(t: float) -> tuple[dict, dict]:
        held = any(a <= t < a + hold_s for a in starts) or (long and brush <= t < brush + 0.3)
        return grips(layout, True, True, **(PRESS[layout] if held else {}))

    frames = play(layout, state, 9.5)
    at = {round(t * RATE_HZ): s for t, s, _ in frames}

    def episode(t: float) -> int:
        return at[round(t * RATE_HZ)].episode

    assert [episode(t) for t in (0.3, 2.3, 4.3, 6.3, 8.3, 9.4)] == [0, 1, 0, 2, 0, 0]
    if long:  # fires once held 1 s, not on the press
        assert episode(1.4) == 0 and episode(1.6) == 1
    # Nothing else moved: selections, hand lock, grasp types, no calibration.
    assert all(s.engaged_sets == ["left_arm", "right_arm", "head", "torso"] for _, s, _ in frames)
    assert not any(s.hand_lock for _, s, _ in frames)
    assert all(g.grasp_type == "power" for _, s, _ in frames for g in s.grasps)
    assert not any(c for _, _, c in frames)


def test_webxr_generic_without_a_stick_uses_the_touchpad_top_edge() -> None:
    def state(t: float) -> tuple[dict, dict]:
        return grips("webxr_generic", True, True, ra={"touchpad_y": 0.9 if t >= 0.2 else 0.0})

    assert play("webxr_generic", state, 1.5)[-1][1].episode == 1


def test_the_gateway_puts_the_episode_in_its_frames(tmp_path: Path) -> None:
    gw = _gateway(tmp_path)
    op = ScaledOperator(gw.robot, 1.0, 0.0, (0.0, 0.0))
    episodes = []
    for k in range(60):
        pressed = 10 <= k < 15 or 30 <= k < 35
        ctrl = controllers("scripted", {}, {"buttons": {"episode": pressed}})
        frame = gw.process(sample(op.neutral(), ctrl, t_s=1.0 + k / RATE_HZ, seq=k))
        episodes.append(decode(encode(frame), TrackerFrame).operator.episode)
    assert episodes[:10] == [0] * 10 and episodes[10:30] == [1] * 20 and episodes[30:] == [0] * 30


def test_the_status_panel_shows_the_episode_recording() -> None:
    board = StatusBoard()
    assert "episode 3 recording" in board.markdown(0, None, None, OperatorState(episode=3), 1e3)
    assert "no episode" in board.markdown(0, None, None, OperatorState(), 1e3)


def _gateway(tmp_path: Path) -> TrackerGateway:
    cfg = load_toml(
        GatewayConfig,
        None,
        {
            "source": {"type": "scripted"},
            "input": {"layout": "scripted"},
            "calibration": {"file": str(tmp_path / "cal.json"), "load_on_start": False},
        },
    )
    return TrackerGateway(cfg, robot=astro_fallback())


# ------------------------------------------------------------------ marks and the writer


def _frame(seq: int, episode: int, run_id: int = 8, source: str = "gateway/0") -> bytes:
    f = tracker_frame(seq, run_id)
    f.header.source = source
    f.operator.episode = episode
    return encode(f)


def test_marker_follows_each_run_and_pairs_starts_with_ends() -> None:
    m = EpisodeMarker()
    ev = []
    for t, run, ep in [
        (1, 1, 3),  # joined during episode 3
        (2, 1, 3),
        (3, 1, 4),  # the frame with 0 lost: end 3 and start 4
        (4, 2, 0),  # a restarted gateway: run 2
        (5, 1, 0),
        (6, 2, 1),
        (7, 2, 1),  # run 2 stops in its episode 1
    ]:
        ev += m.update(t, "gateway/0", run, t, ep)
    assert [(e.t_ns, e.event, e.episode, e.run_id, e.observed) for e in ev] == [
        (1, "start", 3, 1, False),
        (3, "end", 3, 1, True),
        (3, "start", 4, 1, True),
        (5, "end", 4, 1, True),
        (6, "start", 1, 2, True),
    ]
    eps = [
        (e.episode, e.start_ns, e.end_ns, e.start_observed, e.end_observed)
        for e in episodes_of(ev, m.last_ns)
    ]
    assert eps == [(3, 1, 3, False, True), (4, 3, 5, True, True), (1, 6, 7, True, False)]


def test_the_writer_records_each_start_and_end_and_ignores_invalid_frames(tmp_path: Path) -> None:
    out = tmp_path / "w.mcap"
    writer = RecordingWriter(load_toml(RecorderConfig, None), out, StaticInfo())
    writer.start()
    writer.opened.wait(10.0)
    bad = msgpack.unpackb(_frame(2, 0), raw=False)
    bad["operator"]["episode"] = -5
    payloads = [_frame(0, 0), _frame(1, 1), msgpack.packb(bad), _frame(3, 1), _frame(4, 0)]
    for i, p in enumerate(payloads):
        writer.submit(Item(KEYS.trackers, 1_000_000_000 * (i + 1), p))
    writer.close()
    assert writer.error is None
    rec = RecordingFile(out)
    events = [json.loads(m.data) for m in rec.messages([EVENTS_TOPIC])]
    assert [(e["event"], e["episode"], e["seq"], e["timestamp"]["sec"]) for e in events] == [
        ("start", 1, 1, 2),
        ("end", 1, 4, 5),
    ]
    logs = [json.loads(m.data)["message"] for m in rec.messages(["/foxglove/log"])]
    assert "episode 1 start: gateway/0 run 8" in logs and "episode 1 end: gateway/0 run 8" in logs
    assert writer.counts.episode_events == 2


def _export(path: Path, out: Path, *flags: str) -> dict:
    parser = argparse.ArgumentParser()
    export.add_arguments(parser)
    assert export.run(parser.parse_args([str(path), "--out", str(out), *flags])) == 0
    return json.loads((out / "meta.json").read_text())


def test_no_marks_exports_the_whole_recording_and_an_open_episode_ends_with_its_run(
    tmp_path: Path,
) -> None:
    s = 1_000_000_000
    plain = [(KEYS.trackers, s + k * s // 10, _frame(k, 0)) for k in range(30)]
    plain += [(KEYS.joint_state, s + k * s // 10, encode(joint_state(k))) for k in range(30)]
    meta = _export(write_recording(tmp_path / "plain.mcap", plain, ROOT), tmp_path / "a")
    assert meta["episodes_from"] == "whole_recording" and len(meta["episodes"]) == 1
    assert meta["episodes"][0]["episode"] is None and meta["episodes"][0]["samples"] == 146
    open_end = [(KEYS.trackers, s + k * s // 10, _frame(k, 0 if k < 10 else 1)) for k in range(30)]
    meta = _export(write_recording(tmp_path / "open.mcap", open_end, ROOT), tmp_path / "b")
    (ep,) = meta["episodes"]
    assert (ep["episode"], ep["start_observed"], ep["end_observed"]) == (1, True, False)
    assert ep["marked_start_s"] == pytest.approx(1.0) and ep["marked_end_s"] == pytest.approx(2.9)
    assert ep["end_s"] == pytest.approx(2.9)  # up to the run's last frame, included


# ------------------------------------------------------------------ a real recording

PRESSES_S = (0.5, 1.3, 1.7, 2.5)  # start 1, end 1, start 2, end 2 (scripted: press)
STREAM_S = 3.2


def _publish(endpoint: str, tmp_path: Path) -> int:
    """The gateway's frames on scripted inputs at 90 Hz, with joint states and commands."""
    gw = _gateway(tmp_path)
    op = ScaledOperator(gw.robot, 1.0, 0.0, (0.0, 0.0))
    neutral = op.neutral()
    names = [f"j{i}" for i in range(17)]
    sent = 0
    tick = threading.Event()
    with open_session(client_config(endpoint)) as s:
        pubs = {
            k: s.declare_publisher(k) for k in (KEYS.trackers, KEYS.joint_state, KEYS.joint_command)
        }
        t_start = time.monotonic()
        for k in range(int(STREAM_S * RATE_HZ)):
            due = t_start + k / RATE_HZ
            tick.wait(max(0.0, due - time.monotonic()))
            t = k / RATE_HZ
            pressed = any(a <= t < a + 0.1 for a in PRESSES_S)
            ctrl = controllers("scripted", {}, {"buttons": {"episode": pressed}})
            frame = gw.process(sample(neutral, ctrl, t_s=time.time(), seq=k))
            pubs[KEYS.trackers].put(encode(frame))
            pubs[KEYS.joint_state].put(encode(joint_state(k)))
            h = Header(k, frame.header.stamp_ns, frame.header.stamp_ns, "ik/0", 5)
            cmd = JointCommand(h, names, [0.01 * k] * 17, [0.0] * 17, frame.header.seq)
            pubs[KEYS.joint_command].put(encode(cmd))
            sent += 3
        for p in pubs.values():
            p.undeclare()
    return sent


@pytest.fixture(scope="module")
def marked_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("marked")
    out = tmp / "marked.mcap"
    with lossless_router() as endpoint:
        proc = spawn([*CLI, "record", "--mode", "client", "--connect", endpoint, "-o", str(out)])
        try:
            with RecorderWatch(endpoint) as watch:
                assert watch.alive.wait(60.0), "the recorder never came up"
                sent = _publish(endpoint, tmp)
                assert watch.wait_for(lambda d: d.counters["received"] >= sent, 30.0), watch.latest
                assert watch.wait_for(lambda d: d.counters["episode_events"] == 4, 10.0), (
                    watch.latest
                )
        finally:
            _, log = interrupt_and_wait(proc, timeout_s=15.0)
    assert proc.returncode == 0, log[-3000:]
    return out


def _boundaries(path: Path) -> list[tuple[int, int]]:
    """(log time [ns], episode) of each recorded tracker frame whose episode changed."""
    out, was = [], 0
    for m in RecordingFile(path).messages([KEYS.trackers]):
        ep = decode(m.data, TrackerFrame).operator.episode
        if ep != was:
            out.append((m.log_time_ns, ep))
            was = ep
    return out


def test_the_recorder_writes_each_start_and_end_as_an_event(marked_recording: Path) -> None:
    rec = RecordingFile(marked_recording)
    events = [json.loads(m.data) for m in rec.messages([EVENTS_TOPIC])]
    for e in events:
        _check(e, EVENT_SCHEMA, {})  # the channel's JSON Schema, as the session test checks
    changes = _boundaries(marked_recording)
    assert [ep for _, ep in changes] == [1, 0, 2, 0]
    assert [(e["event"], e["episode"], e["observed"]) for e in events] == [
        ("start", 1, True),
        ("end", 1, True),
        ("start", 2, True),
        ("end", 2, True),
    ]
    for e, (t_ns, _) in zip(events, changes, strict=True):
        assert e["timestamp"]["sec"] * 1_000_000_000 + e["timestamp"]["nsec"] == t_ns
    logs = [json.loads(m.data)["message"] for m in rec.messages(["/foxglove/log"])]
    assert sum(m.startswith("episode ") for m in logs) == 4, logs
    frames = [(m.log_time_ns, decode(m.data, TrackerFrame)) for m in rec.messages([KEYS.trackers])]
    assert [(e.episode, e.start_ns, e.end_ns) for e in marked_episodes(frames)] == [
        (1, changes[0][0], changes[1][0]),
        (2, changes[2][0], changes[3][0]),
    ]


def test_export_cuts_exactly_the_two_marked_episodes(
    marked_recording: Path, tmp_path: Path
) -> None:
    meta = _export(marked_recording, tmp_path / "eps")
    assert meta["episodes_from"] == "operator_marks"
    eps = meta["episodes"]
    assert [e["episode"] for e in eps] == [1, 2] and [e["file"] for e in eps] == [
        "episode_000.npz",
        "episode_001.npz",
    ]
    rec = RecordingFile(marked_recording)
    t0 = min(
        m.log_time_ns for m in rec.messages([KEYS.trackers, KEYS.joint_state, KEYS.joint_command])
    )
    (s1, _), (e1, _), (s2, _), (e2, _) = _boundaries(marked_recording)
    for e, (a, b) in zip(eps, [(s1, e1), (s2, e2)], strict=True):
        assert e["marked_start_s"] == pytest.approx((a - t0) * 1e-9, abs=1e-9)
        assert e["marked_end_s"] == pytest.approx((b - t0) * 1e-9, abs=1e-9)
        assert e["start_observed"] and e["end_observed"]
        ep = np.load(tmp_path / "eps" / e["file"])
        assert ep["time_s"][0] == pytest.approx(e["marked_start_s"], abs=1e-9)
        assert e["marked_end_s"] - 0.02 <= ep["time_s"][-1] < e["marked_end_s"]  # end excluded
        assert len(ep["time_s"]) == e["samples"]
        assert abs(e["samples"] - 0.8 * 50) <= 3, e  # 0.8 s between presses at 50 Hz
        assert ep["observation.operator_enabled"].shape == (e["samples"],)
    # --episodes still overrides the marks.
    meta = _export(marked_recording, tmp_path / "ranges", "--episodes", "0:1")
    assert meta["episodes_from"] == "time_ranges" and len(meta["episodes"]) == 1
    assert meta["episodes"][0]["episode"] is None and meta["episodes"][0]["samples"] == 51
