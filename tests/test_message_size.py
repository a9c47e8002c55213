"""Oversize messages from outside clients stop in Zenoh, before they take memory or reach Python.

Real sessions on loopback: a router and a receiving peer with the project's session config, and
a sender with Zenoh's default config (what an outside client runs: shared memory on, a 1 GiB
cap). The sender puts a message twice the cap on a key the receiver's :class:`Inbox` reads,
then a legit one: the legit one arrives, the oversize one never reached the subscriber (not
even to be counted as malformed). Control cases show the same scenario delivers the oversize
message without the cap, so these tests can fail.

Shared memory is the other way in: a router (a real ``astro-teleop router`` process) that
accepts it maps a local sender's 16 MiB pool while it forwards that sender's large message,
whatever the cap, and keeps it mapped. With the project's config it maps none.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh
from netutil import free_port

from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import (
    MAX_MESSAGE_BYTES,
    DropCounter,
    JointState,
    SequenceCounter,
    encode,
)
from astro_teleop.common.runtime import Inbox
from astro_teleop.common.zenoh_session import (
    DEFAULT_MAX_MESSAGE_BYTES,
    ZenohConfig,
    build_zenoh_config,
    open_session,
)

KEY = Keys().joint_state
OVERSIZE_B = 2 * DEFAULT_MAX_MESSAGE_BYTES  # [bytes]
LEGIT_LARGE_B = MAX_MESSAGE_BYTES // 2  # fragmented by Zenoh, accepted by decode() [bytes]
TIMEOUT_S = 10.0  # generous: a busy machine


def _state(seq: SequenceCounter, size_b: int = 0) -> JointState:
    """A valid joint state; with ``size_b``, padded (a long joint name) to about that size."""
    return JointState(
        header=seq.next(),
        names=["a" * max(1, size_b), "b"],
        position_rad=[0.0, 1.0],
        velocity_rad_s=[0.0, 0.0],
    )


def _outside_config(endpoint: str, mode: str) -> zenoh.Config:
    """An outside client: Zenoh's defaults, our router, no multicast, loopback only."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if mode == "peer":
        conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    return conf


@dataclass
class Receiver:
    """What reached the receiving session's Python: payload sizes, and what an Inbox kept."""

    drops: DropCounter = field(default_factory=DropCounter)
    sizes_b: list[int] = field(default_factory=list)
    cond: threading.Condition = field(default_factory=threading.Condition)
    inbox: Inbox[JointState] = field(init=False)

    def __post_init__(self) -> None:
        self.inbox = Inbox(JointState, self.drops)

    def on_sample(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.sizes_b.append(len(sample.payload))
        self.inbox.on_sample(sample)
        with self.cond:
            self.cond.notify_all()

    def wait(self, pred, timeout_s: float = TIMEOUT_S) -> bool:  # type: ignore[no-untyped-def]
        with self.cond:
            return bool(self.cond.wait_for(pred, timeout_s))

    def latest_seq(self) -> int:
        rec = self.inbox.latest()
        return -1 if rec is None else rec.msg.header.seq


@contextmanager
def _network(cfg: ZenohConfig, sender_mode: str) -> Iterator[tuple[zenoh.Session, Receiver]]:
    """Router and receiver with ``cfg``; yields an outside sender linked to them, and what the
    receiver got. A peer sender has its direct link to the receiver before this yields."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router_cfg = ZenohConfig(
        mode="router",
        connect=[],
        listen=[endpoint],
        max_message_bytes=cfg.max_message_bytes,
        shared_memory=cfg.shared_memory,
    )
    receiver_cfg = ZenohConfig(
        mode="peer",
        connect=[endpoint],
        listen=["tcp/127.0.0.1:0"],
        max_message_bytes=cfg.max_message_bytes,
        shared_memory=cfg.shared_memory,
    )
    got = Receiver()
    with (
        open_session(router_cfg),
        open_session(receiver_cfg) as receiver,
        zenoh.open(_outside_config(endpoint, sender_mode)) as sender,
    ):
        sub = receiver.declare_subscriber(KEY, got.on_sample)
        if sender_mode == "peer":
            zid = str(receiver.zid())
            tick = threading.Event()
            for _ in range(int(TIMEOUT_S / 0.05)):
                if zid in {str(z) for z in sender.info.peers_zid()}:
                    break
                tick.wait(0.05)
            else:
                pytest.fail("the outside peer never linked to the receiver")
        seq = SequenceCounter("bridge/0")
        probe = _state(seq)
        for _ in range(int(TIMEOUT_S / 0.1)):  # until the subscription reached the sender
            sender.put(KEY, encode(probe), congestion_control=zenoh.CongestionControl.BLOCK)
            if got.wait(lambda: got.latest_seq() >= 0, 0.1):
                break
        else:
            pytest.fail("the probe never arrived")
        try:
            yield sender, got
        finally:
            sub.undeclare()


def _put_oversize_then_legit(sender: zenoh.Session, got: Receiver) -> JointState:
    """One oversize valid message, then a legit one; wait for the legit one and return it."""
    seq = SequenceCounter("bridge/1")
    block = zenoh.CongestionControl.BLOCK
    big = encode(_state(seq, OVERSIZE_B))
    assert len(big) > OVERSIZE_B
    sender.put(KEY, big, congestion_control=block)
    legit = _state(seq)
    sender.put(KEY, encode(legit), congestion_control=block)
    return legit


@pytest.mark.parametrize("sender_mode", ["peer", "client"])
def test_oversize_message_is_dropped_and_a_legit_one_after_it_arrives(sender_mode: str) -> None:
    with _network(ZenohConfig(), sender_mode) as (sender, got):
        legit = _put_oversize_then_legit(sender, got)
        assert got.wait(lambda: got.latest_seq() == legit.header.seq), "legit message lost"
        # Same publisher, reliable, in order: had the oversize one been delivered, it would
        # have come first. A second legit message checks the session still works.
        again = SequenceCounter("bridge/2")
        follow = _state(again)
        sender.put(KEY, encode(follow), congestion_control=zenoh.CongestionControl.BLOCK)
        assert got.wait(lambda: got.inbox.latest().msg.header.source == "bridge/2")
        with got.cond:
            sizes = list(got.sizes_b)
        assert max(sizes) < DEFAULT_MAX_MESSAGE_BYTES, f"delivered sizes {sorted(set(sizes))}"
        assert got.drops.total == 0, got.drops.counts  # never even reached decode()


def test_legit_large_message_under_the_cap_arrives() -> None:
    """A fragmented message below the cap (half of decode()'s limit) is delivered and kept."""
    with _network(ZenohConfig(), "client") as (sender, got):
        msg = _state(SequenceCounter("bridge/1"), LEGIT_LARGE_B)
        sender.put(KEY, encode(msg), congestion_control=zenoh.CongestionControl.BLOCK)
        assert got.wait(lambda: got.inbox.latest().msg.header.source == "bridge/1")
        assert got.drops.total == 0, got.drops.counts


@pytest.mark.parametrize(
    ("cfg", "why"),
    [
        (ZenohConfig(max_message_bytes=1 << 30, shared_memory=True), "Zenoh's defaults"),
        (ZenohConfig(max_message_bytes=1 << 30), "no cap"),
    ],
)
def test_control_without_our_settings_the_oversize_message_arrives(
    cfg: ZenohConfig, why: str
) -> None:
    """Proves the scenario above detects a missing cap: here the oversize message does
    reach Python (and only decode()'s own size check rejects it)."""
    with _network(cfg, "peer") as (sender, got):
        legit = _put_oversize_then_legit(sender, got)
        assert got.wait(lambda: got.latest_seq() == legit.header.seq), "legit message lost"
        assert got.wait(lambda: max(got.sizes_b) > DEFAULT_MAX_MESSAGE_BYTES), why
        assert got.wait(lambda: got.drops.counts.get("malformed_joint_state", 0) == 1)


def test_session_config_caps_messages_and_disables_shared_memory() -> None:
    conf = build_zenoh_config(ZenohConfig())
    assert json.loads(conf.get_json("transport/link/rx/max_message_size")) == (
        DEFAULT_MAX_MESSAGE_BYTES
    )
    assert json.loads(conf.get_json("transport/shared_memory/enabled")) is False
    assert DEFAULT_MAX_MESSAGE_BYTES > MAX_MESSAGE_BYTES  # every payload decode() accepts fits


def _shm_mappings(pid: int) -> set[str]:
    """Zenoh shared-memory segments mapped into process ``pid``."""
    with open(f"/proc/{pid}/maps") as f:
        return {line.split()[-1] for line in f if "/dev/shm/" in line}


@pytest.mark.parametrize("control", [False, True], ids=["project_config", "control_shm_on"])
def test_router_maps_no_shared_memory_of_outside_senders(control: bool, tmp_path: Path) -> None:
    """An outside local peer's large message, forwarded by a real router process to a
    shared-memory-capable subscriber: with the project's default config the router maps none
    of the sender's segments; the control (``shared_memory = true``) shows that it would."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cmd = [
        sys.executable,
        "-m",
        "astro_teleop.services.cli",
        "router",
        "--listen",
        endpoint,
        "--log-level",
        "WARNING",
    ]
    if control:
        config = tmp_path / "router.toml"
        config.write_text("[zenoh]\nshared_memory = true\n")
        cmd += ["--config", str(config)]
    router = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert "router listening" in (router.stdout.readline() if router.stdout else "")
        before = _shm_mappings(router.pid)
        got = Receiver()
        with (
            zenoh.open(_outside_config(endpoint, "peer")) as outsider,
            zenoh.open(_outside_config(endpoint, "peer")) as sender,
        ):
            sub = outsider.declare_subscriber(KEY, got.on_sample)
            payload = os.urandom(LEGIT_LARGE_B)
            for _ in range(int(TIMEOUT_S / 0.2)):  # until the subscription reached the sender
                sender.put(KEY, payload, congestion_control=zenoh.CongestionControl.BLOCK)
                if got.wait(lambda: bool(got.sizes_b), 0.2):
                    break
            else:
                pytest.fail("the large message never arrived")
            mapped = _shm_mappings(router.pid) - before
            sub.undeclare()
    finally:
        router.terminate()
        router.wait(10)
    if control:
        assert mapped, "control: with shared memory on, the router maps the sender's pool"
    else:
        assert not mapped, f"router mapped outside shared memory: {sorted(mapped)}"
