"""Real Zenoh sessions on loopback: the session config, the key layout and the Inbox."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest
import zenoh
from netutil import loopback_router, peer_config

from astro_teleop.common.clock import SteppedClock
from astro_teleop.common.config import ConfigError
from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import DropCounter, JointState, SequenceCounter, encode
from astro_teleop.common.node import ServiceNode
from astro_teleop.common.runtime import Inbox, Publisher, RateLoop
from astro_teleop.common.zenoh_session import ZenohConfig, build_zenoh_config, open_session


def _state(seq: SequenceCounter, n: int = 2) -> JointState:
    return JointState(
        header=seq.next(),
        names=["a", "b"][:n],
        position_rad=[0.0, 1.0][:n],
        velocity_rad_s=[0.0, 0.0][:n],
    )


def _wait(pred, timeout_s: float = 3.0) -> bool:
    ev = threading.Event()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        ev.wait(0.02)
    return pred()


def test_keys_are_namespaced_and_validated() -> None:
    k = Keys(prefix="lab/teleop", robot="astro-2")
    assert k.joint_command == "lab/teleop/astro-2/joint_command"
    assert k.ik_preview == "lab/teleop/astro-2/ik/preview"
    assert k.diagnostics("bridge") == "lab/teleop/astro-2/bridge/diagnostics"
    assert k.alive("ik") == "lab/teleop/astro-2/alive/ik"
    for bad in ("a*", "", "a b", "$x"):
        with pytest.raises(ValueError, match="invalid key segment"):
            Keys(robot=bad)


def test_session_config_has_no_multicast_and_explicit_endpoints(tmp_path: Path) -> None:
    conf = build_zenoh_config(ZenohConfig(mode="client", connect=["tcp/127.0.0.1:9"]))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9"]
    assert json.loads(conf.get_json("mode")) == "client"
    # A JSON5 file is the base (security settings live there); typed fields win over it.
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "router", transport: { link: { tx: { batch_size: 8192 } } } }')
    conf = build_zenoh_config(ZenohConfig(mode="peer", config_file=str(f)))
    assert json.loads(conf.get_json("transport/link/tx/batch_size")) == 8192
    assert json.loads(conf.get_json("mode")) == "peer"


def test_every_priority_queues_tx_queue_batches_and_a_bad_length_names_the_key() -> None:
    # Zenoh's default of 2 batches dropped 1.4 % of the IK's commands, for every subscriber,
    # whenever its sending thread was starved for a millisecond (a core busy).
    default = json.loads(zenoh.Config().get_json("transport/link/tx/queue/size"))
    assert set(default.values()) == {2}
    sizes = json.loads(build_zenoh_config(ZenohConfig()).get_json("transport/link/tx/queue/size"))
    assert sizes == dict.fromkeys(default, 16)
    sizes = json.loads(
        build_zenoh_config(ZenohConfig(tx_queue_batches=4)).get_json("transport/link/tx/queue/size")
    )
    assert set(sizes.values()) == {4}
    with pytest.raises(ConfigError, match=r"tx_queue_batches.*1\.\.64, got 0"):
        ZenohConfig(tx_queue_batches=0)


def test_inbox_keeps_latest_and_drops_malformed_and_out_of_order() -> None:
    keys = Keys()
    drops = DropCounter()
    inbox: Inbox[JointState] = Inbox(JointState, drops)
    with (
        loopback_router() as (_, ep),
        open_session(peer_config(ep)) as a,
        open_session(peer_config(ep)) as b,
    ):
        sub = b.declare_subscriber(keys.joint_state, inbox.on_sample)
        pub = Publisher(a, keys.joint_state)
        seq = SequenceCounter("bridge/0")
        first = _state(seq)
        assert _wait(lambda: (pub.put(first), inbox.latest() is not None)[1])
        later = _state(seq)
        a.put(keys.joint_state, b"\x00garbage")
        a.put(keys.joint_state, encode(_state(seq, n=1))[:-3])  # truncated
        pub.put(later)
        pub.put(first)  # replayed, out of order
        assert _wait(lambda: drops.total >= 3)
        rec = inbox.latest()
        assert rec is not None and rec.msg.header.seq == later.header.seq
        assert drops.counts.get("out_of_order", 0) >= 1
        assert drops.counts.get("malformed_joint_state", 0) == 2
        sub.undeclare()


def test_a_newest_only_subscription_decodes_just_the_newest_sample_when_read() -> None:
    keys = Keys()
    drops = DropCounter()
    inbox: Inbox[JointState] = Inbox(JointState, drops)
    decoded: list[int] = []
    inbox.on_message = lambda rec: decoded.append(rec.msg.header.seq)
    with (
        loopback_router() as (_, ep),
        open_session(peer_config(ep)) as a,
        open_session(peer_config(ep)) as b,
        ServiceNode(b, keys, "gateway", 2.0) as node,
    ):
        node.subscribe(keys.joint_state, inbox, newest_only=True)
        pub = Publisher(a, keys.joint_state)
        seq = SequenceCounter("bridge/0")
        assert _wait(lambda: (pub.put(_state(seq)), inbox.latest() is not None)[1])
        decoded.clear()
        sent = [_state(seq) for _ in range(200)]
        for msg in sent:
            pub.put(msg)
        newest = sent[-1].header.seq
        reads = 0

        def read_newest() -> bool:
            nonlocal reads
            reads += 1
            rec = inbox.latest()
            return rec is not None and rec.msg.header.seq == newest

        assert _wait(read_newest)
        # Each read decodes at most the one sample Zenoh kept: never the 199 in between.
        assert decoded[-1] == newest and len(decoded) <= reads < 200, (decoded, reads)
        assert decoded == sorted(decoded)
        # The newest is still checked: a malformed one is dropped and counted when read.
        a.put(keys.joint_state, b"\x00garbage")
        assert _wait(lambda: (inbox.latest(), drops.counts.get("malformed_joint_state", 0))[1])
        assert inbox.latest().msg.header.seq == newest  # type: ignore[union-attr]
    # Read after its service stopped (the subscription undeclared): the last one, no error.
    assert inbox.latest().msg.header.seq == newest  # type: ignore[union-attr]


def test_peer_opens_before_its_router_and_connects_when_it_appears() -> None:
    from netutil import free_port

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    got: list[int] = []
    with open_session(peer_config(ep)) as early:  # noqa: SIM117 (opened before the router)
        with loopback_router(port), open_session(peer_config(ep)) as late:
            late.declare_subscriber("t/x", lambda s: got.append(1))
            assert _wait(lambda: (early.put("t/x", b"1"), bool(got))[1], timeout_s=5.0)


def test_rate_loop_keeps_rate_without_burst() -> None:
    clock = SteppedClock(overshoot_s=0.001)  # every wake-up 1 ms late
    stop = threading.Event()
    loop = RateLoop(200.0, stop, clock)
    t0 = clock.now_s()
    assert [loop.tick() for _ in range(100)] == [0] * 100
    assert clock.now_s() - t0 == pytest.approx(0.5 + 0.001), "late wake-ups do not accumulate"
    assert loop.rate.hz == pytest.approx(200.0, rel=0.01)
    clock.advance(0.0565)  # an overrun past 10 deadlines: skipped, not caught up in a burst
    assert loop.tick() == 10
    before = clock.waits
    loop.tick()
    assert clock.waits == before + 1, "the next tick waits again for its deadline"
    # The wall clock, loosely: 20 ticks at 200 Hz take at least 19 periods.
    wall = RateLoop(200.0, threading.Event())
    t0 = time.perf_counter()
    for _ in range(20):
        wall.tick()
    assert time.perf_counter() - t0 >= 0.095
    stop.set()
    t0 = time.perf_counter()
    loop.tick()
    assert time.perf_counter() - t0 < 0.05  # a set stop event never blocks


def test_inbox_accepts_a_restarted_publisher_but_not_a_replay() -> None:
    keys = Keys()
    drops = DropCounter()
    inbox: Inbox[JointState] = Inbox(JointState, drops)
    with (
        loopback_router() as (_, ep),
        open_session(peer_config(ep)) as a,
        open_session(peer_config(ep)) as b,
    ):
        b.declare_subscriber(keys.joint_state, inbox.on_sample)
        pub = Publisher(a, keys.joint_state)
        first_run = SequenceCounter("bridge/0")
        old = [_state(first_run) for _ in range(3)]
        assert _wait(lambda: (pub.put(old[-1]), inbox.latest() is not None)[1])
        pub.put(old[0])  # a replay of an old message: older seq and older stamp
        restarted = SequenceCounter("bridge/0")  # same source, seq from 0 again, newer stamps
        fresh = _state(restarted)
        assert _wait(lambda: (pub.put(fresh), inbox.latest().msg.header.seq == 0)[1])
        assert inbox.source_restarts == 1
        assert drops.counts.get("out_of_order", 0) >= 1


def _outside_peer(endpoint: str) -> zenoh.Config:
    """An outside client: Zenoh's defaults, our router, no multicast, loopback only."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


@pytest.mark.parametrize("caps", ["default", "none"])
def test_an_outside_flood_is_cut_per_link_and_the_legit_publisher_keeps_its_rate(
    caps: str,
) -> None:
    """Diagnostics (capped at 50 Hz per link by default): an outside peer's bursts reach the
    receiver's Python at most at that rate, the legit 5 Hz publisher loses nothing. The control
    (no caps) shows the flood would arrive whole."""
    key = Keys().diagnostics("ik")
    limits = None if caps == "default" else {}
    got = {"legit": 0, "junk": 0, "probe": 0}
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        data = sample.payload.to_bytes()
        kind = "legit" if data == b"legit" else "junk" if data == b"junk" else "probe"
        with lock:
            got[kind] += 1

    with loopback_router() as (_, ep):
        receiver_cfg = peer_config(ep)
        if limits is not None:
            receiver_cfg.ingress_max_rate_hz = limits
        with (
            open_session(receiver_cfg) as receiver,
            open_session(peer_config(ep)) as legit,
            zenoh.open(_outside_peer(ep)) as outsider,
        ):
            receiver.declare_subscriber(key, on_sample)
            peers = {str(legit.zid()), str(outsider.zid())}
            assert _wait(lambda: peers <= {str(z) for z in receiver.info.peers_zid()}, 10.0)
            # Probes (not counted below) until both subscriptions have reached their senders.
            assert _wait(lambda: (outsider.put(key, b"probe"), got["probe"] > 0)[1], 10.0)
            n = got["probe"]
            assert _wait(lambda: (legit.put(key, b"probe"), got["probe"] > n)[1], 10.0)
            tick = threading.Event()
            tick.wait(0.2)  # the legit probes' rate stays under the cap (50 Hz)
            with lock:
                got.update(legit=0, junk=0)  # late probes count as probes
            block = zenoh.CongestionControl.BLOCK
            t0 = time.monotonic()
            for i in range(80):  # 1.6 s: a burst of 20 every 20 ms, a legit message every 200 ms
                for _ in range(20):
                    outsider.put(key, b"junk", congestion_control=block)
                if i % 10 == 0:
                    legit.put(key, b"legit", congestion_control=block)
                tick.wait(max(0.0, t0 + 0.02 * (i + 1) - time.monotonic()))
            assert _wait(lambda: got["legit"] == 8, 5.0), got
            tick.wait(0.3)  # the rest of the flood, if it is delivered
    if caps == "default":
        # At most 50 per second over ~1.6 s (+ the first of each link), however fast it comes.
        assert got["junk"] <= 120, got
    else:
        assert got["junk"] >= 1000, got


def _diagnostics_received(receiver_conf: zenoh.Config, endpoint: str) -> dict[str, int]:
    """The bridge's and the IK's diagnostics keys, each put 10 times, the IK's 5 ms after the
    bridge's (two 2 Hz timers in phase), by a client of the router at ``endpoint``; how many of
    each a client subscribed to ``*/diagnostics`` through the same router received."""
    keys = Keys()
    names = {keys.diagnostics("bridge"): "bridge", keys.diagnostics("ik"): "ik"}
    got = dict.fromkeys(names.values(), 0)
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            got[names[str(sample.key_expr)]] += 1

    client = ZenohConfig(mode="client", connect=[endpoint])
    with zenoh.open(receiver_conf) as receiver, open_session(client) as sender:
        receiver.declare_subscriber(keys.all_diagnostics, on_sample)
        bridge = sender.declare_publisher(keys.diagnostics("bridge"))
        ik = sender.declare_publisher(keys.diagnostics("ik"))
        assert _wait(lambda: (bridge.put(b"probe"), got["bridge"] > 0)[1], 10.0)
        tick = threading.Event()
        tick.wait(0.1)
        with lock:
            got.update(bridge=0, ik=0)
        for _ in range(10):
            bridge.put(b"bridge")
            tick.wait(0.005)
            ik.put(b"ik")
            tick.wait(0.2)
        _wait(lambda: got["bridge"] == 10, 2.0)
        tick.wait(0.1)  # the IK's last one, 5 ms later, if it comes
    return got


def test_through_a_router_every_service_s_diagnostics_arrive_under_the_rate_limit() -> None:
    """Through a router all publishers share one link, and Zenoh's rate limit keeps one budget
    per rule and link: the default rules are one per key, so the IK's diagnostics, 5 ms after
    the bridge's, all arrive. The control, one ``**/diagnostics`` rule (the earlier default),
    drops them all: that is how a secure stack's recorder lost the IK for a whole run."""
    with loopback_router() as (_, endpoint):
        client = ZenohConfig(mode="client", connect=[endpoint])
        assert _diagnostics_received(build_zenoh_config(client), endpoint) == {
            "bridge": 10,
            "ik": 10,
        }
        shared = build_zenoh_config(
            ZenohConfig(mode="client", connect=[endpoint], ingress_max_rate_hz={})
        )
        rule = {"key_expr": "**/diagnostics", "freq": 50.0}
        shared.insert_json5(
            "downsampling",
            json.dumps([{"flows": ["ingress"], "messages": ["put"], "rules": [rule]}]),
        )
        got = _diagnostics_received(shared, endpoint)
    assert got["bridge"] == 10 and got["ik"] <= 1, got


def test_a_rate_limit_rule_matching_several_keys_is_refused_with_one_rule_per_key() -> None:
    with pytest.raises(ConfigError, match=r"ingress_max_rate_hz\.\*\*/diagnostics: matches 6 keys"):
        ZenohConfig(ingress_max_rate_hz={"**/diagnostics": 50.0})
    with pytest.raises(ConfigError, match=r"one rule per key, e\.g\. '\*\*/camera/a'"):
        ZenohConfig(ingress_max_rate_hz={"**/camera/*": 50.0})
    assert ZenohConfig(ingress_max_rate_hz={"**/camera/head": 30.0}).ingress_max_rate_hz
