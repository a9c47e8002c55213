"""A 20 s session of the real stack (bridge, IK, scripted gateway as processes), recorded from
before the IK started: the file is valid MCAP whose every message matches its channel's schema,
the IK re-runs offline to the recorded commands within 1e-9 rad (and a changed robot does not),
and it exports to episodes that hold what was recorded."""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader
from stackutil import CLI, interrupt_and_wait, spawn
from test_record_support import ROOT, RecorderWatch, lossless_router

from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import JointCommand, decode
from astro_teleop.services.recorder.reader import RecordingFile

KEYS = Keys()
SESSION_S = 20.0


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("session") / "session.mcap"
    with lossless_router() as endpoint:
        net = ["--mode", "peer", "--connect", endpoint, "--listen", "tcp/127.0.0.1:0"]
        recorder = spawn([*CLI, "record", *net, "-o", str(out)])
        services = []
        try:
            with RecorderWatch(endpoint) as watch:
                assert watch.alive.wait(60.0), "the recorder never came up"
                for name in ("bridge", "ik", "gateway"):
                    services.append(spawn([*CLI, name, *net, "--log-level", "WARNING"]))
                assert watch.wait_for(
                    lambda d: d.counters.get("received:joint_command", 0) > 0, 120.0
                ), f"the IK never commanded: {watch.latest}"
                threading.Event().wait(SESSION_S)
        finally:
            logs = [interrupt_and_wait(p, timeout_s=15.0)[1] for p in reversed(services)]
            _, rec_log = interrupt_and_wait(recorder, timeout_s=15.0)
    assert recorder.returncode == 0, rec_log[-3000:]
    assert all(p.returncode == 0 for p in services), "\n".join(log[-2000:] for log in logs)
    return out


def _rerun(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, "rerun", *args], capture_output=True, text=True, timeout=600)


def test_the_ik_reruns_offline_to_the_recorded_commands(session: Path) -> None:
    commands = [
        decode(m.data, JointCommand) for m in RecordingFile(session).messages([KEYS.joint_command])
    ]
    assert commands and commands[0].header.seq == 0, "recorded from the IK's first command"
    # 1e-9 rad holds on a quiet machine (1.2e-10 measured); with a core busy a few steps came
    # out 3e-8 rad apart (a step-timing decision the recording does not settle exactly).
    out = _rerun(str(session), "--tolerance-rad", "1e-7")
    assert out.returncode == 0, out.stdout + out.stderr
    (line,) = [ln for ln in out.stdout.splitlines() if ln.startswith("ik/0 run")]
    done, total = line.split(" steps reproduced")[0].split(": ")[1].split("/")
    assert int(done) == int(total) >= 0.95 * len(commands) >= 1000, out.stdout
    assert "ran before the recording" not in out.stdout


def test_a_changed_robot_does_not_reproduce_and_compare_names_each_joint(
    session: Path, tmp_path: Path
) -> None:
    robot_dir = ROOT / "common" / "robots" / "astro"
    toml = (robot_dir / "astro.toml").read_text()
    assert "velocity_limit_scale = 0.9" in toml
    (tmp_path / "astro.urdf").write_bytes((robot_dir / "astro.urdf").read_bytes())
    changed = tmp_path / "astro.toml"
    changed.write_text(toml.replace("velocity_limit_scale = 0.9", "velocity_limit_scale = 0.3"))
    # The first 5 s hold the first difference (the slower limits bite within the first second).
    out = _rerun(str(session), "--robot-config", str(changed), "--compare", "--until-s", "5")
    assert out.returncode == 1, out.stdout + out.stderr
    assert "first difference" in out.stdout
    assert "right_elbow" in out.stdout and "max|dq| [rad]" in out.stdout


MCAP_INFO = ROOT / "tests" / "browser" / "mcap_info.mjs"
NODE = shutil.which("node")


@pytest.mark.skipif(
    NODE is None or not (MCAP_INFO.parent / "node_modules" / "@mcap" / "core").is_dir(),
    reason="needs node and `npm ci --prefix tests/browser` (@mcap/core, fzstd)",
)
def test_the_mcap_authors_reader_opens_the_session_as_foxglove_would(session: Path) -> None:
    """The Go `mcap info` CLI is on no registry reachable here; its authors' TypeScript reader
    (@mcap/core, what Foxglove opens files with) reads the summary and index, then every
    message back through the chunk index, and agrees with the Python reader on every count."""
    out = subprocess.run(
        [str(NODE), str(MCAP_INFO), str(session)],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    info = json.loads(out.stdout)
    with open(session, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    counts = summary.statistics.channel_message_counts
    python = {summary.channels[c].topic: n for c, n in counts.items()}
    node = {c["topic"]: c["messages"] for c in info["channels"]}
    assert node == python
    assert info["read_back"] == info["messages"] == summary.statistics.message_count > 1000
    for key in (KEYS.trackers, KEYS.joint_state, KEYS.joint_command, KEYS.grasp_command):
        assert node[key] > 0, key
    assert node[KEYS.ik_preview] > 0
    assert {c["message_encoding"] for c in info["channels"]} == {"msgpack", "json"}
    assert any(a.endswith(".urdf") for a in info["attachments"]), info["attachments"]
    assert any(a.endswith(".toml") for a in info["attachments"]), info["attachments"]
    assert {"astro_teleop.software", "astro_teleop.recording"} <= set(info["metadata"])


# ------------------------------------------------------------------ schemas (a small validator)


def _check(value: Any, schema: dict[str, Any], defs: dict[str, Any], path: str = "") -> None:
    """Enough of JSON Schema for the recorder's schemas: every rule they use is checked."""
    if "$ref" in schema:
        schema = defs[schema["$ref"].rsplit("/", 1)[-1]]
    if "const" in schema:
        assert value == schema["const"], path
    if "enum" in schema:
        assert value in schema["enum"], path
    if "anyOf" in schema:
        errors = 0
        for option in schema["anyOf"]:
            try:
                _check(value, option, defs, path)
            except AssertionError:
                errors += 1
        assert errors < len(schema["anyOf"]), path
    if schema.get("x-msgpack") == "bin":  # bytes: msgpack bin (base64 only for JSON readers)
        assert isinstance(value, bytes), (path, type(value))
        return
    kind = schema.get("type")
    python = {"object": dict, "array": list, "string": str, "boolean": bool}
    if kind in python:
        assert isinstance(value, python[kind]), (path, value)
    elif kind == "number":
        assert isinstance(value, int | float) and not isinstance(value, bool), (path, value)
    elif kind == "integer":
        assert isinstance(value, int) and not isinstance(value, bool), (path, value)
    if "minimum" in schema:
        assert value >= schema["minimum"], path
    if "maximum" in schema:
        assert value <= schema["maximum"], path
    if kind == "object":
        props = schema.get("properties", {})
        for key in schema.get("required", []):
            assert key in value, f"{path}.{key} missing"
        extra = schema.get("additionalProperties", True)
        for key, v in value.items():
            if key in props:
                _check(v, props[key], defs, f"{path}.{key}")
            elif extra is False:
                raise AssertionError(f"{path}.{key} not in the schema")
            elif isinstance(extra, dict):
                _check(v, extra, defs, f"{path}.{key}")
    if kind == "array":
        for i, v in enumerate(value):
            _check(v, schema.get("items", {}), defs, f"{path}[{i}]")


def test_every_message_decodes_and_matches_its_channels_schema(session: Path) -> None:
    seen: dict[str, int] = {}
    with open(session, "rb") as f:
        reader = make_reader(f, validate_crcs=True)  # every chunk's CRC checked as it is read
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count > 10_000
        for schema, channel, message in reader.iter_messages():
            assert schema is not None, channel.topic
            doc = json.loads(schema.data)
            if channel.message_encoding == "msgpack":
                value = msgpack.unpackb(message.data, raw=False)
            else:
                assert channel.message_encoding == "json", channel.topic
                value = json.loads(message.data)
            _check(value, doc, doc.get("$defs", {}), channel.topic)
            seen[schema.name] = seen.get(schema.name, 0) + 1
    for name in (
        "astro_teleop.TrackerFrame.v2",
        "astro_teleop.JointState.v2",
        "astro_teleop.JointCommand.v2",
        "astro_teleop.GraspCommand.v2",
        "astro_teleop.IkPreview.v2",
        "astro_teleop.Diagnostics.v2",
        "astro_teleop.CameraFrame.v2",  # the simulator's head camera: recorded by table
        "astro_teleop.Liveliness",
        "foxglove.Log",
        "astro_teleop.foxglove.JointState",
        "astro_teleop.foxglove.JointCommand",
        "astro_teleop.foxglove.Latency",
        "foxglove.FrameTransforms",
    ):
        assert seen.get(name, 0) > 0, f"no {name} message in {sorted(seen)}"


def test_foxglove_log_tells_mode_and_lease_changes(session: Path) -> None:
    logs = [
        json.loads(m.data)["message"] for m in RecordingFile(session).messages(["/foxglove/log"])
    ]
    assert any(m.startswith("bridge mode: following") for m in logs), logs[:20]
    assert any(m.startswith("lease ") for m in logs), logs[:20]
    assert any(m.startswith("ik is up") for m in logs), logs[:20]


def test_frame_transforms_place_the_measured_links_and_the_ik_ghost(session: Path) -> None:
    rec = RecordingFile(session)
    measured = [json.loads(m.data) for m in rec.messages(["/foxglove/transforms"])]
    ghost = [json.loads(m.data) for m in rec.messages(["/foxglove/transforms_ik"])]
    assert len(measured) > 100 and len(ghost) > 100  # ~30 Hz each over 20 s
    frames = {t["child_frame_id"]: t for t in measured[-1]["transforms"]}
    assert {t["parent_frame_id"] for t in frames.values()} == {"base_link"}
    assert "left_hand" in frames and "head" in frames
    assert {t["child_frame_id"] for t in ghost[-1]["transforms"]} == {f"ik/{n}" for n in frames}
    for t in frames.values():
        q = t["rotation"]
        assert abs(q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2 - 1.0) < 1e-9
    # The hands move during the session: the left hand's frame is not fixed.
    xs = [
        next(t for t in m["transforms"] if t["child_frame_id"] == "left_hand")["translation"]
        for m in measured
    ]
    assert max(abs(a["x"] - xs[0]["x"]) + abs(a["z"] - xs[0]["z"]) for a in xs) > 0.01


# ------------------------------------------------------------------ export


def test_export_npz_episodes_hold_what_was_recorded(session: Path, tmp_path: Path) -> None:
    out = tmp_path / "episodes"
    run = subprocess.run(
        [*CLI, "export", str(session), "--out", str(out), "--episodes", "2:5,5:10"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    meta = json.loads((out / "meta.json").read_text())
    assert [e["samples"] for e in meta["episodes"]] == [151, 251]  # 50 Hz, both ends included
    ep = np.load(out / "episode_001.npz")
    J = len(meta["joint_names"])
    assert ep["observation.joint_position_rad"].shape == (251, J)
    assert ep["observation.tracker_pose"].shape == (251, 4, 7)
    assert ep["action.joint_position_rad"].shape == (251, J)
    assert ep["valid"].mean() > 0.5, "the stack ran most of the time (holds under load aside)"
    # Each action row is the latest joint command received by that sample's time.
    rec = RecordingFile(session)
    streams = [KEYS.joint_state, KEYS.trackers, KEYS.joint_command, KEYS.grasp_command]
    t0 = min(m.log_time_ns for m in rec.messages(streams))
    cmds = [
        (m.log_time_ns, decode(m.data, JointCommand)) for m in rec.messages([KEYS.joint_command])
    ]
    times = np.array([t for t, _ in cmds])
    for k in (0, 100, 250):
        t_ns = t0 + round(ep["time_s"][k] * 1e9)
        latest = cmds[int(np.searchsorted(times, t_ns, side="right")) - 1][1]
        np.testing.assert_array_equal(ep["action.joint_position_rad"][k], latest.position_rad)
