"""Shared helpers of the recorder tests (a scripted publisher, waiting for the recorder) and the
unit tests of the recorder's pure parts: sequence accounting, schemas, the queue's drops."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import pytest
import zenoh
from netutil import free_port

from astro_teleop.common.config import from_mapping, load_toml
from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import (
    MESSAGE_TYPES,
    Diagnostics,
    DropCounter,
    GraspIntent,
    Header,
    JointCommand,
    JointState,
    OperatorState,
    Pose,
    TrackerFrame,
    TrackerPose,
    encode,
    now_ns,
)
from astro_teleop.common.runtime import Inbox
from astro_teleop.common.zenoh_session import ZenohConfig, open_session
from astro_teleop.services.recorder.config import RecorderConfig
from astro_teleop.services.recorder.gaps import GapCounter
from astro_teleop.services.recorder.schemas import json_schema, schema_name
from astro_teleop.services.recorder.session_file import SessionFile, StaticInfo
from astro_teleop.services.recorder.static_info import build_static_info
from astro_teleop.services.recorder.writer import Item, RecordingWriter, numbered_path, parse

ROOT = Path(__file__).resolve().parents[1]
NAMES = [f"j{i}" for i in range(17)]


@contextlib.contextmanager
def lossless_router() -> Iterator[str]:
    """A loopback router without Zenoh's ingress rate limit (which drops the second of two
    messages arriving closer than 1/rate: a test's publisher can burst after a stall); yields
    its endpoint. What is lost is then the test's to explain."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = ZenohConfig(mode="router", connect=[], listen=[endpoint], ingress_max_rate_hz={})
    with open_session(cfg):
        yield endpoint


def client_config(endpoint: str) -> ZenohConfig:
    """Through the router only: every message takes one path (no peer links forming), and no
    ingress rate limit (a replay after a stall bursts: what is lost is the test's to explain)."""
    return ZenohConfig(mode="client", connect=[endpoint], ingress_max_rate_hz={})


def joint_state(seq: int, run_id: int = 7, source: str = "bridge/0") -> JointState:
    t = now_ns()
    return JointState(
        header=Header(seq, t, t, source, run_id),
        names=NAMES,
        position_rad=[0.001 * seq + i for i in range(17)],
        velocity_rad_s=[0.0] * 17,
        mode="following",
        grasps=[],
        last_command_seq=seq - 1,
        command_latency_ms=1.5,
        end_to_end_latency_ms=9.0,
    )


def tracker_frame(seq: int, run_id: int = 8) -> TrackerFrame:
    t = now_ns()
    return TrackerFrame(
        header=Header(seq, t, t, "gateway/0", run_id),
        trackers=[TrackerPose("head", Pose([0.1, 0.0, 0.6], [0.0, 0.0, 0.0, 1.0]), True, t)],
        controllers=[],
        operator=OperatorState(
            enabled=seq > 3,
            engaged_sets=["left_arm"],
            grasps=[GraspIntent("left", "power", 0.0)],
            hand_lock=False,
            calibrated=True,
        ),
        frame="robot_base",
    )


@dataclass
class ScriptedStack:
    """Publishes a known stream on a robot's keys: joint states at ~500 Hz with chosen seqs
    skipped, tracker frames every 5th, one garbage payload, a liveliness token that comes and
    goes. Keeps every payload sent, per key, for bit-exact comparison."""

    endpoint: str
    keys: Keys = field(default_factory=Keys)
    skip: set[int] = field(default_factory=set)
    sent: dict[str, list[bytes]] = field(default_factory=dict)
    garbage: bytes = b"\xc1not msgpack"

    def run(self, seconds: float, stop: threading.Event | None = None) -> None:
        stop = stop or threading.Event()
        tick = threading.Event()
        k = self.keys
        with open_session(client_config(self.endpoint)) as s:
            pubs = {key: s.declare_publisher(key) for key in (k.joint_state, k.trackers)}
            token = s.liveliness().declare_token(k.alive("gateway"))
            garbage_pub = s.declare_publisher(k.joint_command)
            t_end = time.monotonic() + seconds
            seq = 0
            while time.monotonic() < t_end and not stop.is_set():
                if seq not in self.skip:
                    self._put(pubs[k.joint_state], k.joint_state, encode(joint_state(seq)))
                if seq % 5 == 0:
                    self._put(pubs[k.trackers], k.trackers, encode(tracker_frame(seq // 5)))
                if seq == 50:
                    self._put(garbage_pub, k.joint_command, self.garbage)
                seq += 1
                tick.wait(0.002)
            token.undeclare()
            tick.wait(0.2)  # the token's deletion reaches the recorder
            for p in (*pubs.values(), garbage_pub):
                p.undeclare()

    def _put(self, pub: zenoh.Publisher, key: str, payload: bytes) -> None:
        pub.put(payload)
        self.sent.setdefault(key, []).append(payload)


class RecorderWatch:
    """The recorder's token and latest diagnostics, seen from a test session."""

    def __init__(self, endpoint: str, keys: Keys | None = None) -> None:
        self.keys = keys or Keys()
        self.alive = threading.Event()
        self.latest: Diagnostics | None = None
        self.changed = threading.Condition()
        self._cm = open_session(client_config(endpoint))

    def __enter__(self) -> RecorderWatch:
        s = self._cm.__enter__()
        inbox: Inbox[Diagnostics] = Inbox(Diagnostics, DropCounter(), on_message=self._on_diag)
        self._subs = [
            s.declare_subscriber(self.keys.diagnostics("recorder"), inbox.on_sample),
            s.liveliness().declare_subscriber(
                self.keys.alive("recorder"), self._on_alive, history=True
            ),
        ]
        return self

    def __exit__(self, *exc: object) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._cm.__exit__(*exc)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.alive.set()

    def _on_diag(self, rec) -> None:
        with self.changed:
            self.latest = rec.msg
            self.changed.notify_all()

    def wait_for(self, pred, timeout_s: float) -> bool:
        """Until the recorder's diagnostics satisfy ``pred`` (event-driven, bounded)."""
        deadline = time.monotonic() + timeout_s
        with self.changed:
            while not (self.latest is not None and pred(self.latest)):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.changed.wait(left)
        return True


# --------------------------------------------------------------------------- unit tests


def test_gap_counter_counts_missing_per_run_and_late_joiners_are_no_gap() -> None:
    g = GapCounter()
    for seq in (57, 58, 61, 62, 62, 63):  # joined at 57; 59, 60 lost; 62 twice
        g.seen("t", "bridge/0", 1, seq)
    for seq in (0, 1):  # a restart: new run from 0
        g.seen("t", "bridge/0", 2, seq)
    acc = g.runs[("t", "bridge/0", 1)]
    assert (acc.missing, acc.gaps, acc.out_of_order, acc.received) == (2, 1, 1, 6)
    assert g.missing_total == 2 and g.runs[("t", "bridge/0", 2)].missing == 0
    nxt = g.carry_over()
    assert nxt.seen("t", "bridge/0", 1, 65) == 1  # 64 lost across the file boundary
    assert nxt.metadata()["missing_total"] == "1"


@pytest.mark.parametrize("msg_type", sorted(MESSAGE_TYPES))
def test_every_message_type_has_a_schema_naming_type_and_version(msg_type: str) -> None:
    schema = json.loads(json.dumps(json_schema(msg_type)))
    assert schema["title"] == schema_name(msg_type) and schema_name(msg_type).endswith(".v2")
    assert schema["x-message-type"] == msg_type
    cls = MESSAGE_TYPES[msg_type]
    fields = {f.name for f in dataclasses.fields(cls)} | {"type", "schema"}
    assert set(schema["properties"]) == fields == set(schema["required"])


def test_parse_reads_type_and_header_and_refuses_other_payloads() -> None:
    msg = joint_state(5)
    p = parse(encode(msg))
    assert p is not None and (p.msg_type, p.seq, p.source) == ("joint_state", 5, "bridge/0")
    assert p.stamp_ns == msg.header.stamp_ns
    assert parse(b"\xc1") is None
    assert parse(msgpack.packb({"type": "joint_state", "schema": 2})) is None
    assert parse(msgpack.packb([1, 2])) is None
    cmd = JointCommand(Header(1, 2, 3, "ik/0", 4), ["a"], [0.0], [0.0], -1)
    assert parse(encode(cmd)).msg_type == "joint_command"  # type: ignore[union-attr]


def test_a_full_queue_drops_new_samples_and_counts_them(tmp_path: Path) -> None:
    config = from_mapping(RecorderConfig, {"queue_size": 10})
    writer = RecordingWriter(config, tmp_path / "x.mcap", StaticInfo())  # not started
    accepted = [writer.submit(Item("k", i, b"p")) for i in range(25)]
    assert accepted.count(True) == 10 and writer.counts.dropped_queue_full == 15


def test_rotated_files_are_numbered_after_the_first() -> None:
    first = Path("/r/session.mcap")
    assert [numbered_path(first, i).name for i in range(3)] == [
        "session.mcap",
        "session_001.mcap",
        "session_002.mcap",
    ]


def test_example_config_loads_and_matches_the_defaults() -> None:
    shipped = load_toml(RecorderConfig, ROOT / "services" / "recorder" / "record.toml")
    assert shipped == load_toml(RecorderConfig, None)


def write_recording(path: Path, messages: list[tuple[str, int, bytes]], root: str) -> Path:
    """A recording as the recorder writes it (robot attachments, metadata), from
    ``(topic, log time [ns], payload)`` triples."""
    robot = ROOT / "common" / "robots" / "astro" / "astro.toml"
    static = build_static_info(root, "astro", "recorder/test", robot, path.with_suffix(".none"))
    f = SessionFile(path, static)
    for topic, t_ns, payload in messages:
        p = parse(payload)
        cid = f.message_channel(topic, p.msg_type if p else None)
        f.write(cid, t_ns, p.stamp_ns if p else t_ns, payload, p.seq if p else 0)
    f.finish({})
    return path
