"""What every service's process needs: typed subscriptions, fixed-rate loops, latency stats,
clean shutdown, logging and the shared command-line flags.

Threading model: Zenoh delivers samples on its own threads; a :class:`Inbox` decodes there
(cheap), keeps only the latest valid message and wakes waiters with a ``threading.Event``.
Main loops run at a fixed rate with :class:`RateLoop`, which sleeps to the next deadline
(never busy-waits, so Zenoh's callback threads get the GIL).
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from collections import OrderedDict, deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import numpy as np
import zenoh

from astro_teleop.common.clock import WALL_CLOCK, Clock
from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import (
    MAX_MESSAGE_BYTES,
    DropCounter,
    MessageError,
    StageLatency,
    decode,
    encode,
    now_ns,
)
from astro_teleop.common.zenoh_session import ZenohConfig, add_zenoh_arguments, zenoh_overrides

M = TypeVar("M")
MAX_SEQ_JUMP = 10_000
"""Largest forward ``seq`` jump accepted within a run: 10 s of messages at 1 kHz."""
MAX_RUNS_KEPT = 64
"""Publisher runs an Inbox remembers (the oldest is forgotten first)."""
SECOND_PUBLISHER = "second_publisher_"
"""Diagnostics counter prefix: runs seen publishing a single-publisher key alongside another."""
log = logging.getLogger("astro_teleop")


@dataclass
class NetworkConfig:
    """Where a service sits on the network.

    Attributes:
        prefix: first segment(s) of every key.
        robot_id: which robot this service serves (second key segment).
        instance: name of this process in headers (``<service>/<instance>``).
    """

    prefix: str = "astro_teleop"
    robot_id: str = "astro"
    instance: str = "0"

    def keys(self) -> Keys:
        return Keys(prefix=self.prefix, robot=self.robot_id)


@dataclass
class Received(Generic[M]):
    """A decoded message with the time it arrived [ns]."""

    msg: M
    received_ns: int


Run = tuple[str, int]
"""A publisher run: ``(header.source, header.run_id)``."""


class PublisherTracker:
    """Tells a second live publisher of a key from a restarted one, and counts it.

    Some keys have exactly one legitimate publisher (``joint_state``: the bridge,
    ``joint_command``: the IK server). Two runs that keep publishing side by side, i.e. each
    publishes after the other's first message, mean a second process publishes on the key (two
    stacks merged, a stray client). A restarted publisher is not flagged: its old run stopped
    before the new one began. ``extra`` counts the runs found publishing alongside another one,
    beyond the first (monotonic). Runs silent for ``window_ns`` are forgotten, and at most
    ``max_runs`` are remembered, so a flood of made-up runs costs O(1) per message and bounded
    memory.
    """

    def __init__(
        self, key: str, window_ns: int = 1_000_000_000, max_runs: int = MAX_RUNS_KEPT
    ) -> None:
        self.key = key
        self.window_ns = window_ns
        self.max_runs = max_runs
        self._first_ns: dict[Run, int] = {}  # run -> its first message [ns]
        self._last_ns: OrderedDict[Run, int] = OrderedDict()  # run -> latest [ns], oldest first
        self._flagged: set[Run] = set()
        self.extra = 0  # runs seen publishing alongside another, beyond the first [count]

    def seen(self, run: Run, t_ns: int) -> None:
        """Record a message from publisher run ``run`` at ``t_ns`` (under the caller's lock)."""
        self._first_ns.setdefault(run, t_ns)
        self._last_ns[run] = t_ns
        self._last_ns.move_to_end(run)
        while self._last_ns:
            oldest, t = next(iter(self._last_ns.items()))
            if t_ns - t <= self.window_ns and len(self._last_ns) <= self.max_runs:
                break
            del self._last_ns[oldest], self._first_ns[oldest]  # stopped: restarted, or gone
            self._flagged.discard(oldest)
        if len(self._last_ns) < 2:
            return
        first = self._first_ns[run]
        others = {
            r
            for r, t in self._last_ns.items()
            if r != run and t > first and t_ns > self._first_ns[r]
        }
        new = ({run} | others) - self._flagged if others else set()
        if not new:
            return
        self.extra += len(new) - (0 if self._flagged or self.extra else 1)  # the first is legit
        self._flagged |= new
        log.warning(
            "%s has %d publishers at once (%s); only one process should publish it",
            self.key,
            len(others) + 1,
            ", ".join(f"{src} run {rid}" for src, rid in sorted({run} | others)),
        )


class LivelinessWatch:
    """Which services' liveliness tokens (``<root>/alive/<service>``) exist now.

    Use ``on_sample`` as the callback of a liveliness subscriber on ``keys.all_alive`` (with
    ``history=True``). Tokens of several processes on one key are counted.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._tokens: dict[str, int] = {}

    def on_sample(self, sample: zenoh.Sample) -> None:
        service = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            n = self._tokens.get(service, 0)
            self._tokens[service] = n + 1 if sample.kind == zenoh.SampleKind.PUT else max(0, n - 1)

    def alive(self, source: str) -> bool:
        """Does the service of publisher ``source`` (``<service>/<instance>``) hold a token?"""
        with self._lock:
            return self._tokens.get(source.split("/", 1)[0], 0) > 0


class Lease:
    """Exactly one publisher run may drive a key at a time: the holder.

    The first run heard while nobody holds the lease takes it. The holder loses it only when
    none of its messages has been accepted for ``expiry_ns`` (the consumer's own staleness
    rule: the bridge's watchdog, the IK's tracker timeout) **and**, when ``holder_alive`` is
    given, its service's liveliness token is gone: a holder that stalls (a busy machine, a
    frozen process) keeps the lease, and a process that died (its token vanishes within ms)
    or stopped frees it. The next run heard then takes it, so a restarted publisher (same
    source, new run_id) takes over only after its old run is gone, and no other process can
    drive the key while the holder lives. Refused messages are the caller's to count; the last
    refused run is kept to be named in diagnostics.
    """

    def __init__(
        self, key: str, expiry_ns: int, holder_alive: Callable[[str], bool] | None = None
    ) -> None:
        if expiry_ns <= 0:
            raise ValueError(f"lease expiry must be > 0 ns, got {expiry_ns}")
        self.key = key
        self.expiry_ns = expiry_ns
        self.holder_alive = holder_alive
        self.holder: Run | None = None
        self._holder_ns = 0  # when the holder's latest accepted message arrived [ns]
        self.refused: Run | None = None
        self._warned_ns = -(2**62)  # when a refusal was last logged [ns]
        self.takeovers = 0  # times the lease changed hands after expiring [count]

    def admits(self, run: Run, t_ns: int) -> bool:
        """May a message from ``run``, arriving at ``t_ns``, be considered? (under a lock)"""
        if run == self.holder:
            return True
        if self.holder is None or (
            t_ns - self._holder_ns > self.expiry_ns
            and not (self.holder_alive is not None and self.holder_alive(self.holder[0]))
        ):
            if self.holder is not None:
                self.takeovers += 1
                log.info("%s: %s run %d takes over from silent %s", self.key, *run, self.holder)
            self.holder, self._holder_ns = run, t_ns
            return True
        if run != self.refused and t_ns - self._warned_ns > 1_000_000_000:  # <= 1 line/s
            self._warned_ns = t_ns
            log.warning(
                "%s: refusing %s run %d: %s run %d holds the lease", self.key, *run, *self.holder
            )
        self.refused = run
        return False

    def accepted(self, t_ns: int) -> None:
        """The holder's message at ``t_ns`` was accepted: the lease is renewed."""
        self._holder_ns = t_ns

    def describe(self) -> str:
        """``"<source> run <id>"`` of the holder, and the last refused run, for status lines."""
        held = f"{self.holder[0]} run {self.holder[1]}" if self.holder else "nobody"
        if self.refused is None:
            return held
        return f"{held} (refused {self.refused[0]} run {self.refused[1]})"


class Inbox(Generic[M]):
    """Latest valid message of one type from one key; malformed payloads are dropped, counted.

    Use as the callback of ``session.declare_subscriber(key, inbox.on_sample)``.
    Payloads that do not decode are counted as ``malformed_<type>``; ``validate`` may raise
    :class:`MessageError` for messages that decode but do not fit (wrong joint names...): they
    are counted as ``invalid_<type>``. Per publisher run (``header.source`` and
    ``header.run_id``), a ``seq`` not greater than the last accepted one is dropped as
    ``out_of_order``; a restarted publisher has a new ``run_id`` and is accepted from seq 0.
    With ``exclusive`` (a key only one process may publish), ``publishers`` tells a second
    concurrent publisher from a restart and :meth:`counters` reports it. With
    ``lease_expiry_ns`` only the :class:`Lease` holder's messages are accepted; the others are
    dropped as ``not_holder`` (``exclusive`` is implied); ``holder_alive`` (a
    :class:`LivelinessWatch`'s ``alive``) keeps the lease with a stalled but living holder.

    Sequence numbers cannot be weaponised: a forward jump of more than ``max_seq_jump`` within
    a run is dropped as ``seq_jump`` and not adopted, so one forged message cannot make the
    real publisher's next ones look old.
    """

    def __init__(
        self,
        msg_type: type[M],
        drops: DropCounter,
        validate: Callable[[M], None] | None = None,
        on_message: Callable[[Received[M]], None] | None = None,
        exclusive: bool = False,
        lease_expiry_ns: int | None = None,
        holder_alive: Callable[[str], bool] | None = None,
        max_seq_jump: int = MAX_SEQ_JUMP,
    ) -> None:
        self.msg_type = msg_type
        tag = getattr(msg_type, "TYPE", "message")
        exclusive = exclusive or lease_expiry_ns is not None
        self.publishers = PublisherTracker(tag) if exclusive else None
        self.lease = (
            Lease(tag, lease_expiry_ns, holder_alive) if lease_expiry_ns is not None else None
        )
        self.max_seq_jump = max_seq_jump
        self.drops = drops
        self.validate = validate
        self.on_message = on_message
        self._lock = threading.Lock()
        self._latest: Received[M] | None = None
        self._last_seq: OrderedDict[Run, int] = OrderedDict()  # run -> last seq, newest last
        self.source_restarts = 0
        self.event = threading.Event()
        self.count = 0
        self._ring: Any = None  # a newest-only subscription's ring (``pull_from``)

    def pull_from(self, ring: Any) -> None:
        """Take samples from ``ring`` (a Zenoh subscriber with a ring handler, ``try_recv``)
        when :meth:`latest` is called, instead of being called back on every sample."""
        self._ring = ring

    def on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh subscriber callback. An oversize payload is refused before it is copied."""
        size_b = len(sample.payload)  # no copy
        if size_b > MAX_MESSAGE_BYTES:
            tag = getattr(self.msg_type, "TYPE", "message")
            reason = f"payload of {size_b} bytes exceeds {MAX_MESSAGE_BYTES}"
            self.drops.drop(f"malformed_{tag}", MessageError("", reason, "too_large"))
            return
        self.receive(sample.payload.to_bytes(), now_ns(), str(sample.key_expr))

    def receive(self, payload: bytes, t_ns: int, where: str = "") -> Received[M] | None:
        """Take one payload that arrived at ``t_ns``; the accepted message, or None if dropped.

        Everything :meth:`on_sample` does, on a time the caller gives (tests step it)."""
        t = t_ns
        tag = getattr(self.msg_type, "TYPE", "message")
        try:
            msg = decode(payload, self.msg_type)
        except MessageError as exc:
            self.drops.drop(f"malformed_{tag}", exc)
            log.debug("dropped message on %s: %s", where, exc)
            return None
        if self.validate is not None:
            try:
                self.validate(msg)
            except MessageError as exc:
                self.drops.drop(f"invalid_{tag}", exc)
                log.debug("dropped message on %s: %s", where, exc)
                return None
        header = msg.header  # type: ignore[attr-defined]
        with self._lock:
            run = (header.source, header.run_id)
            if self.publishers is not None:
                self.publishers.seen(run, t)
            if self.lease is not None and not self.lease.admits(run, t):
                self.drops.drop("not_holder", f"{run[0]} run {run[1]} does not hold the lease")
                return None
            last = self._last_seq.get(run)
            if last is not None and header.seq <= last:
                self.drops.drop("out_of_order")
                return None
            if last is not None and header.seq - last > self.max_seq_jump:
                self.drops.drop("seq_jump", f"seq {header.seq} after {last} from {run[0]}")
                return None
            if last is None and any(src == header.source for src, _ in self._last_seq):
                self.source_restarts += 1
                log.info("%s restarted (new run %d)", header.source, header.run_id)
            self._last_seq[run] = header.seq
            self._last_seq.move_to_end(run)
            if len(self._last_seq) > MAX_RUNS_KEPT:
                self._last_seq.popitem(last=False)  # bounded memory under a flood of runs
            if self.lease is not None:
                self.lease.accepted(t)
            rec = Received(msg, t)
            self._latest = rec
            self.count += 1
        if self.on_message is not None:
            self.on_message(rec)
        self.event.set()
        return rec

    def latest(self) -> Received[M] | None:
        if self._ring is not None:
            try:
                sample = self._ring.try_recv()
            except zenoh.ZError:  # undeclared (the service is stopping): the last one stays
                sample = None
            if sample is not None:
                self.on_sample(sample)
        with self._lock:
            return self._latest

    def lease_status(self) -> str:
        """Who holds this inbox's lease (and whom it last refused), for status lines."""
        with self._lock:
            return self.lease.describe() if self.lease is not None else "no lease"

    def counters(self) -> dict[str, int]:
        """Diagnostics counters of this inbox beyond its drops (``second_publisher_<type>``)."""
        if self.publishers is None:
            return {}
        with self._lock:
            return {f"{SECOND_PUBLISHER}{self.publishers.key}": self.publishers.extra}

    def wait(self, timeout_s: float) -> Received[M] | None:
        """Block until a message has arrived (or the timeout) and return the latest."""
        self.event.wait(timeout_s)
        return self.latest()


class RateLoop:
    """Run at ``rate_hz`` by sleeping to absolute deadlines; overruns skip, never burst.

    ``tick()`` returns the number of periods missed since the previous tick (0 on time).
    ``tick(wake=event)`` also returns as soon as ``event`` is set (new input to act on), though
    never sooner than ``min_gap_s`` after the previous tick; the schedule then restarts one
    period after this tick, so input is acted on when it arrives, at most ``rate_hz`` plus the
    input's own rate, and with no fixed-tick wait. :attr:`last_dt_s` is the time between the
    last two ticks [s].
    """

    def __init__(self, rate_hz: float, stop: threading.Event, clock: Clock = WALL_CLOCK) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.period_s = 1.0 / rate_hz
        self.stop = stop
        self.clock = clock
        self._last = clock.now_s()
        self._next = self._last + self.period_s
        self.last_dt_s = self.period_s
        self.rate = RateMeter(clock=clock)

    def tick(self, wake: threading.Event | None = None, min_gap_s: float = 0.0) -> int:
        now = self.clock.now_s()
        missed = 0
        delay = self._next - now
        woken = False
        if delay > 0:
            if wake is None:
                self.clock.wait(self.stop, delay)
            else:
                gap = self._last + min_gap_s - now
                if gap > 0:
                    self.clock.wait(self.stop, min(gap, delay))
                    now = self.clock.now_s()
                woken = self.clock.wait(wake, self._next - now) and not self.stop.is_set()
        else:
            missed = int(-delay / self.period_s)
        now = self.clock.now_s()
        if woken:
            self._next = now + self.period_s
        else:
            self._next += (missed + 1) * self.period_s
        self.last_dt_s, self._last = now - self._last, now
        self.rate.tick()
        return missed


class RateMeter:
    """Achieved rate over a sliding window of ticks [Hz]."""

    def __init__(self, window: int = 200, clock: Clock = WALL_CLOCK) -> None:
        self._t: deque[float] = deque(maxlen=window)
        self._clock = clock

    def tick(self) -> None:
        self._t.append(self._clock.now_s())

    @property
    def hz(self) -> float:
        if len(self._t) < 2 or self._t[-1] <= self._t[0]:
            return 0.0
        return (len(self._t) - 1) / (self._t[-1] - self._t[0])


class LatencyStats:
    """Latency samples of named stages over a sliding window, summarised as p50/p99/max [ms]."""

    def __init__(self, window: int = 1000) -> None:
        self._lock = threading.Lock()
        self._samples: dict[str, deque[float]] = {}
        self._window = window

    def add(self, stage: str, value_ms: float) -> None:
        with self._lock:
            self._samples.setdefault(stage, deque(maxlen=self._window)).append(value_ms)

    def add_ns(self, stage: str, start_ns: int, end_ns: int) -> None:
        if start_ns > 0:
            self.add(stage, (end_ns - start_ns) * 1e-6)

    def summary(self) -> list[StageLatency]:
        with self._lock:
            items = [(k, np.asarray(v)) for k, v in self._samples.items() if v]
        return [
            StageLatency(
                stage=k,
                p50_ms=float(np.percentile(a, 50)),
                p99_ms=float(np.percentile(a, 99)),
                max_ms=float(a.max()),
                count=len(a),
            )
            for k, a in items
        ]


class Publisher:
    """A Zenoh publisher that encodes message dataclasses.

    ``allowed=False``: the router's access control refuses this key to this process's role
    (:class:`~astro_teleop.common.access.AccessGrant`); Zenoh would drop each put silently at
    the router, so puts are not sent but counted in :attr:`refused`.
    """

    def __init__(
        self, session: zenoh.Session, key: str, express: bool = True, allowed: bool = True
    ) -> None:
        self._pub = session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME if express else zenoh.Priority.DATA,
            express=express,
        )
        self.key = key
        self.allowed = allowed
        self.refused = 0

    def put(self, msg: Any) -> None:
        if not self.allowed:
            self.refused += 1
            return
        self._pub.put(encode(msg))

    @property
    def matching(self) -> bool:
        """Whether a subscriber on this key is known (Zenoh's matching status)."""
        return bool(self._pub.matching_status.matching)

    def undeclare(self) -> None:
        self._pub.undeclare()


@contextmanager
def shutdown_event() -> Iterator[threading.Event]:
    """An event set on SIGINT or SIGTERM (main thread only), restoring the handlers after."""
    stop = threading.Event()

    def _handler(signum: int, _frame: object) -> None:
        log.info("received %s, stopping", signal.Signals(signum).name)
        stop.set()

    old = {s: signal.signal(s, _handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def setup_logging(level: str = "INFO") -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags every service shares: config file, robot id, logging and the Zenoh flags."""
    parser.add_argument("--config", "-c", metavar="TOML", help="service config file (TOML)")
    parser.add_argument("--robot-id", help="robot id (second key segment), default: astro")
    parser.add_argument("--key-prefix", help="key prefix, default: astro_teleop")
    parser.add_argument(
        "--log-level",
        default="INFO",
        choices=["DEBUG", "INFO", "WARNING", "ERROR"],
        help="log level",
    )
    add_zenoh_arguments(parser)


def common_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The ``[network]`` and ``[zenoh]`` tables the shared flags override."""
    out: dict[str, Any] = {}
    net: dict[str, Any] = {}
    if getattr(args, "robot_id", None):
        net["robot_id"] = args.robot_id
    if getattr(args, "key_prefix", None):
        net["prefix"] = args.key_prefix
    if net:
        out["network"] = net
    z = zenoh_overrides(args)
    if z:
        out["zenoh"] = z
    return out


@dataclass
class ServiceBase:
    """Fields every service config starts with (embed as ``network`` and ``zenoh`` tables)."""

    network: NetworkConfig = field(default_factory=NetworkConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
