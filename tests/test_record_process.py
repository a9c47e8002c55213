"""`astro-teleop record` as a process on a loopback router, against a scripted publisher.

Ctrl-C finalises the file (summary, index, gap metadata) and every payload is in it bit for
bit; a SIGKILLed recorder leaves a file that mcap reads up to its last complete chunk; files
rotate by age, each self-contained, nothing lost or doubled at the boundaries.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from pathlib import Path

from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from stackutil import CLI, interrupt_and_wait, spawn
from test_record_support import ROOT, RecorderWatch, ScriptedStack, lossless_router

from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import JointState, decode
from astro_teleop.services.recorder.reader import RecordingFile

KEYS = Keys()


def _record(endpoint: str, out: Path, *extra: str) -> object:
    return spawn(
        [*CLI, "record", "--mode", "client", "--connect", endpoint, "-o", str(out), *extra]
    )


def _started(watch: RecorderWatch, proc) -> None:
    if not watch.alive.wait(60.0):
        proc.kill()
        raise AssertionError(f"the recorder never came up:\n{proc.communicate()[0][-3000:]}")


def test_ctrl_c_finalises_a_file_with_every_payload_bit_exact(tmp_path: Path) -> None:
    out = tmp_path / "session.mcap"
    calibration = tmp_path / "cal.json"
    calibration.write_text('{"robot": "astro", "heading_rad": 0.25}')
    stack = ScriptedStack("", skip={10, 11, 300})
    with lossless_router() as endpoint:
        stack.endpoint = endpoint
        proc = _record(endpoint, out, "--calibration", str(calibration))
        try:
            with RecorderWatch(endpoint) as watch:
                _started(watch, proc)
                stack.run(seconds=1.0)  # ~500 joint states at 500 Hz, 100 tracker frames
                n_sent = sum(len(v) for v in stack.sent.values())
                assert watch.wait_for(lambda d: d.counters["received"] >= n_sent + 2, 30.0), (
                    watch.latest
                )
                diag = watch.latest
        finally:
            took_s, log = interrupt_and_wait(proc, timeout_s=15.0)
    assert proc.returncode == 0, log[-3000:]
    assert took_s < 2.0, f"stopping took {took_s:.2f} s"
    assert diag is not None
    assert diag.counters["missing"] == 3 and diag.counters["gaps"] == 2, diag.counters
    assert diag.counters["dropped_queue_full"] == 0

    # mcap's own reader: a complete file with summary and index.
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        channels = {c.topic: c for c in summary.channels.values()}
        got: dict[str, list[bytes]] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            got.setdefault(channel.topic, []).append(message.data)
            if channel.topic == KEYS.joint_state:
                assert schema is not None and schema.name == "astro_teleop.JointState.v2"
                assert channel.message_encoding == "msgpack"
                header = decode(message.data, JointState).header
                assert message.publish_time == header.stamp_ns
                assert header.stamp_ns <= message.log_time < header.stamp_ns + int(5e9)
                assert message.sequence == header.seq
    for key, payloads in stack.sent.items():
        assert got[key] == payloads, f"{key}: not every payload bit-exact and in order"
    assert channels[KEYS.joint_command].metadata["note"].startswith("payloads that did not")

    rec = RecordingFile(out)
    assert rec.complete
    meta = rec.metadata()
    gaps = meta["astro_teleop.gaps"]
    assert gaps["missing_total"] == "3" and gaps["gaps_total"] == "2"
    (run,) = [v for k, v in gaps.items() if k.startswith(KEYS.joint_state)]
    assert "missing=3 gaps=2" in run
    software = meta["astro_teleop.software"]
    assert software["astro-teleop"] and len(software["sources_ik_sha256"]) == 64
    assert meta["astro_teleop.calibration"]["json"] == calibration.read_text()
    files = rec.attachments()
    robot_dir = ROOT / "common" / "robots" / "astro"
    assert files["robot/astro.toml"] == (robot_dir / "astro.toml").read_bytes()
    assert files["robot/astro.urdf"] == (robot_dir / "astro.urdf").read_bytes()
    alive = [m.data for m in rec.messages([KEYS.alive("gateway")])]
    assert alive == [
        b'{"key": "astro_teleop/astro/alive/gateway", "alive": true}',
        b'{"key": "astro_teleop/astro/alive/gateway", "alive": false}',
    ]


def test_a_killed_recorder_leaves_a_file_readable_up_to_its_last_chunk(tmp_path: Path) -> None:
    out = tmp_path / "killed.mcap"
    config = tmp_path / "record.toml"
    config.write_text("chunk_duration_ms = 200.0\n")
    stack = ScriptedStack("")
    with lossless_router() as endpoint:
        stack.endpoint = endpoint
        proc = _record(endpoint, out, "--config", str(config))
        try:
            with RecorderWatch(endpoint) as watch:
                _started(watch, proc)
                stop = threading.Event()
                publisher = threading.Thread(target=stack.run, args=(60.0, stop))
                publisher.start()
                # Killed while messages flow, once the recorder has taken in a good part.
                assert watch.wait_for(lambda d: d.counters["written"] >= 1000, 60.0)
                t_kill_ns = time.time_ns()
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
                stop.set()
                publisher.join(10)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    rec = RecordingFile(out)
    assert not rec.complete, "a killed recorder cannot have written the summary"
    states = [m for m in rec.messages([KEYS.joint_state])]
    assert len(states) >= 500, len(states)
    # What was read is the sent stream's beginning, bit for bit: nothing corrupt, no holes.
    sent = stack.sent[KEYS.joint_state]
    assert [m.data for m in states] == sent[: len(states)]
    # At most about two chunk durations lost (one being filled, one being written), with a
    # wide margin for a busy machine.
    assert t_kill_ns - states[-1].log_time_ns < 3_000_000_000
    # mcap's stream reader reads the same messages up to the cut.
    with open(out, "rb") as f:
        n = 0
        try:
            for record in StreamReader(f).records:
                n += type(record).__name__ == "Message"
        except Exception as exc:  # the truncated last record
            assert type(exc).__name__ == "EndOfFile", exc
    assert n >= len(states)
    fixed_run = subprocess.run(
        [*CLI, "record", "--recover", str(out)], capture_output=True, text=True, timeout=120
    )
    assert fixed_run.returncode == 0, fixed_run.stdout + fixed_run.stderr
    recovered = tmp_path / "killed-recovered.mcap"
    assert f"to {recovered}" in fixed_run.stdout
    fixed = RecordingFile(recovered)
    assert fixed.complete
    assert [m.data for m in fixed.messages([KEYS.joint_state])] == [m.data for m in states]
    assert "robot/astro.urdf" in fixed.attachments()


def test_files_rotate_by_age_each_self_contained_and_nothing_lost(tmp_path: Path) -> None:
    out = tmp_path / "rot.mcap"
    stack = ScriptedStack("")
    with lossless_router() as endpoint:
        stack.endpoint = endpoint
        proc = _record(endpoint, out, "--max-duration-s", "0.6")
        try:
            with RecorderWatch(endpoint) as watch:
                _started(watch, proc)
                stack.run(seconds=2.0)
                n = len(stack.sent[KEYS.joint_state])
                assert watch.wait_for(lambda d: d.counters["received"] >= n, 30.0)
                assert watch.wait_for(lambda d: d.counters["files"] >= 3, 30.0), watch.latest
        finally:
            _, log = interrupt_and_wait(proc, timeout_s=15.0)
    assert proc.returncode == 0, log[-3000:]
    files = sorted(tmp_path.glob("rot*.mcap"))
    assert len(files) >= 3 and files[0] == out
    states: list[bytes] = []
    for path in files:
        rec = RecordingFile(path)
        assert rec.complete, path
        assert "robot/astro.urdf" in rec.attachments(), path
        assert rec.metadata()["astro_teleop.gaps"]["missing_total"] == "0", path
        states += [m.data for m in rec.messages([KEYS.joint_state])]
    assert states == stack.sent[KEYS.joint_state]
