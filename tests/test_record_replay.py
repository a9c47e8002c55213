"""`astro-teleop replay` as a process: recorded timing, rate, range, key subset, re-stamped
headers, and no commands to a bridge that may drive real hardware."""

from __future__ import annotations

import subprocess
import threading
from pathlib import Path

import pytest
from stackutil import CLI
from test_record_support import (
    client_config,
    joint_state,
    lossless_router,
    tracker_frame,
    write_recording,
)

from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import (
    SCHEMA_VERSION,
    Diagnostics,
    Header,
    JointCommand,
    TrackerFrame,
    decode,
    encode,
    now_ns,
)
from astro_teleop.common.zenoh_session import open_session
from astro_teleop.services.recorder.hardware_guard import driver_of, judge

KEYS = Keys()
MS = 1_000_000
SIM = frozenset({"sim_astro"})


def _recording(tmp_path: Path) -> tuple[Path, list[bytes], list[bytes]]:
    """2 s recorded a minute ago: trackers every 20 ms, joint states every 10 ms, commands."""
    t0 = now_ns() - 60_000 * MS
    msgs, frames, commands = [], [], []
    for i in range(200):
        msgs.append((KEYS.joint_state, t0 + i * 10 * MS, encode(joint_state(i))))
        if i % 2 == 0:
            frames.append(encode(tracker_frame(i // 2)))
            msgs.append((KEYS.trackers, t0 + i * 10 * MS + 1, frames[-1]))
        if i % 4 == 0:
            h = Header(i // 4, now_ns(), now_ns(), "ik/0", 3)
            commands.append(encode(JointCommand(h, ["a"], [0.1], [0.0], -1)))
            msgs.append((KEYS.joint_command, t0 + i * 10 * MS + 2, commands[-1]))
    return write_recording(tmp_path / "r.mcap", msgs, KEYS.root), frames, commands


class Listener:
    """Collects (arrival [ns], payload) on a key from a client session."""

    def __init__(self, endpoint: str, key: str) -> None:
        self.got: list[tuple[int, bytes]] = []
        self._cm = open_session(client_config(endpoint))
        self._key = key
        self._cond = threading.Condition()

    def _on(self, sample) -> None:
        with self._cond:
            self.got.append((now_ns(), sample.payload.to_bytes()))
            self._cond.notify_all()

    def wait_for(self, n: int, timeout_s: float) -> bool:
        """Until ``n`` samples arrived (the last ones may still be in flight on exit)."""
        with self._cond:
            return self._cond.wait_for(lambda: len(self.got) >= n, timeout_s)

    def __enter__(self) -> Listener:
        s = self._cm.__enter__()
        self._sub = s.declare_subscriber(self._key, self._on)
        return self

    def __exit__(self, *exc: object) -> None:
        self._sub.undeclare()
        self._cm.__exit__(*exc)


def _replay(endpoint: str, path: Path, *flags: str) -> subprocess.CompletedProcess[str]:
    cmd = [*CLI, "replay", str(path), "--mode", "client", "--connect", endpoint, *flags]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def test_replay_restamps_as_a_new_run_and_keeps_recorded_timing_at_rate(tmp_path: Path) -> None:
    path, frames, _ = _recording(tmp_path)
    with (
        lossless_router() as endpoint,
        Listener(endpoint, KEYS.trackers) as trackers,
        Listener(endpoint, KEYS.joint_state) as states,
    ):
        out = _replay(endpoint, path, "--keys", "trackers", "--rate", "2")
        trackers.wait_for(len(frames), 10.0)
    assert out.returncode == 0, out.stdout + out.stderr
    assert not states.got, "only the chosen key is replayed"
    assert len(trackers.got) == len(frames)
    msgs = [decode(p, TrackerFrame) for _, p in trackers.got]
    originals = [decode(p, TrackerFrame) for p in frames]
    assert [m.header.seq for m in msgs] == list(range(len(frames)))
    assert {m.header.source for m in msgs} == {"replay/0"}
    assert len({m.header.run_id for m in msgs}) == 1
    for m, o in zip(msgs, originals, strict=True):
        assert abs(m.header.stamp_ns - now_ns()) < 60_000 * MS  # fresh, not a minute old
        # Every stamp moved by the same offset: relative timing and latencies kept exactly.
        assert m.header.stamp_ns - m.header.origin_ns == o.header.stamp_ns - o.header.origin_ns
        shift = m.header.stamp_ns - o.header.stamp_ns
        assert [t.sensed_ns - shift for t in m.trackers] == [t.sensed_ns for t in o.trackers]
        assert m.operator == o.operator and m.trackers[0].pose == o.trackers[0].pose
    # Recorded span 1.98 s at rate 2: ~0.99 s. Never early; late only by the machine's load.
    span_s = (trackers.got[-1][0] - trackers.got[0][0]) * 1e-9
    assert 0.9 * 0.99 <= span_s < 0.99 + 3.0, span_s
    gaps_ms = [(b[0] - a[0]) * 1e-6 for a, b in zip(trackers.got, trackers.got[1:], strict=False)]
    assert sorted(gaps_ms)[len(gaps_ms) // 2] == pytest.approx(10.0, abs=3.0)


def test_replay_time_range_and_original_headers(tmp_path: Path) -> None:
    path, frames, _ = _recording(tmp_path)
    with lossless_router() as endpoint, Listener(endpoint, KEYS.trackers) as trackers:
        flags = ("--keys", "trackers", "--start-s", "0.5", "--end-s", "1.0", "--original-headers")
        out = _replay(endpoint, path, *flags)
        trackers.wait_for(25, 10.0)
    assert out.returncode == 0, out.stdout + out.stderr
    # Frames logged at 0.5 s <= t < 1.0 s (every 20 ms, 1 ns after the state): 25 of them,
    # republished byte for byte.
    assert [p for _, p in trackers.got] == frames[25:50]


class FakeBridge:
    """A bridge's token and diagnostics with a chosen status (no driver is run)."""

    def __init__(self, endpoint: str, status: str) -> None:
        self.status = status
        self._cm = open_session(client_config(endpoint))
        self._stop = threading.Event()

    def __enter__(self) -> FakeBridge:
        s = self._cm.__enter__()
        self._token = s.liveliness().declare_token(KEYS.alive("bridge"))
        self._pub = s.declare_publisher(KEYS.diagnostics("bridge"))
        self._thread = threading.Thread(target=self._run)
        self._thread.start()
        return self

    def _run(self) -> None:
        seq = 0
        while not self._stop.wait(0.1):
            d = Diagnostics(Header(seq, now_ns(), now_ns(), "bridge/0", 11), "bridge")
            d.status = self.status
            self._pub.put(encode(d))
            seq += 1

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self._pub.undeclare()
        self._token.undeclare()
        self._cm.__exit__(*exc)


@pytest.mark.parametrize(
    ("status", "flags", "allowed"),
    [
        ("following ik/0 run 5 (astro_hardware)", (), False),
        ("holding (no command yet); commander nobody", (), False),
        ("following ik/0 run 5 (astro_hardware)", ("--allow-hardware",), True),
        ("following ik/0 run 5 (sim_astro)", (), True),
    ],
)
def test_commands_are_refused_when_a_bridge_may_drive_real_hardware(
    tmp_path: Path, status: str, flags: tuple[str, ...], allowed: bool
) -> None:
    path, _, commands = _recording(tmp_path)
    with (
        lossless_router() as endpoint,
        FakeBridge(endpoint, status),
        Listener(endpoint, KEYS.joint_command) as got,
    ):
        out = _replay(endpoint, path, "--keys", "joint_command", "--rate", "4", *flags)
        got.wait_for(len(commands), 10.0 if allowed else 0.5)
    if allowed:
        assert out.returncode == 0, out.stdout + out.stderr
        assert len(got.got) == len(commands)
    else:
        assert out.returncode == 3, out.stdout + out.stderr
        assert "refusing to publish commands" in out.stdout and "--allow-hardware" in out.stdout
        assert not got.got, "a refused replay published commands"


def test_the_guard_rules() -> None:
    assert driver_of("following ik/0 run 12 (sim_astro)") == "sim_astro"
    assert driver_of("holding (watchdog: no valid command for 100 ms); commander x") is None
    assert judge({}, False, SIM).allowed
    assert not judge({}, True, SIM).allowed  # a token but no diagnostics yet
    assert judge({"bridge/0 run 1": "sim_astro"}, True, SIM).allowed
    assert not judge(
        {"bridge/0 run 1": "sim_astro", "bridge/1 run 2": "astro_hardware"}, True, SIM
    ).allowed
    assert not judge({"bridge/0 run 1": "my_new_robot"}, True, SIM).allowed  # unknown = real
    assert not judge({"bridge/0 run 1": None}, True, SIM).allowed


def test_the_rerun_takes_a_starved_recorder_s_late_stamps_back_to_the_arrival() -> None:
    """A recorder starved of CPU logs some messages late (up to 144 ms measured, a core
    busy): the re-run feeds each input at the earlier of its log time and its publish time
    plus its topic's usual delay, so those land where the IK received them; the others keep
    their log time. A constant offset between the machines' clocks is taken up too."""
    from astro_teleop.services.recorder.offline_ik import arrival_times
    from astro_teleop.services.recorder.reader import Recorded

    def rec(topic: str, published: int, logged: int) -> Recorded:
        return Recorded(topic, logged, published, b"", "msgpack", "astro_teleop.JointState.v2")

    clock_offset = 7_000_000_000  # the recorder's clock 7 s ahead of the publishers'
    inputs = [rec("a/joint_state", t, t + clock_offset + 300_000) for t in range(0, 10**8, 10**6)]
    inputs[40] = rec("a/joint_state", 40 * 10**6, 40 * 10**6 + clock_offset + 120_000_000)  # late
    inputs.append(rec("a/trackers", 5 * 10**6, 5 * 10**6 + clock_offset + 250_000))
    inputs.append(rec("a/trackers", 0, 1234))  # no publish time (not a stamped message)
    got = arrival_times(inputs)
    assert got[40] == 40 * 10**6 + clock_offset + 300_000, "the late one, back at its arrival"
    assert got[:40] == [r.log_time_ns for r in inputs[:40]]
    assert got[-2] == inputs[-2].log_time_ns and got[-1] == 1234


def _old_schema_recording(path: Path) -> Path:
    """A recording whose metadata says its messages follow schema 1 (before
    ``JointCommand.state_seq``), as the recorder of that version wrote it."""
    from mcap.writer import Writer

    from astro_teleop.services.recorder.static_info import META_RECORDING, META_SOFTWARE

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="astro_teleop", library="test")
        w.add_metadata(META_RECORDING, {"key_root": Keys().root, "schema_version": "1"})
        w.add_metadata(META_SOFTWARE, {"astro-teleop": "0.1.0", "git_commit": "c0ffee"})
        w.finish()
    return path


@pytest.mark.parametrize("command", ["rerun", "replay"])
def test_a_recording_of_another_schema_is_refused_naming_both_versions(
    tmp_path: Path, command: str
) -> None:
    old = _old_schema_recording(tmp_path / "old.mcap")
    out = subprocess.run([*CLI, command, str(old)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 1, out
    assert (
        f"its messages follow schema 1, this install decodes schema {SCHEMA_VERSION} only"
        in out.stderr
        and "astro-teleop 0.1.0, git_commit c0ffee" in out.stderr
    ), out.stderr
