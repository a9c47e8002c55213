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
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import numpy as np
import zenoh

from astro_teleop.common.clock import WALL_CLOCK, Clock
from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import (
    DropCounter,
    MessageError,
    StageLatency,
    decode,
    encode,
    now_ns,
)
from astro_teleop.common.zenoh_session import ZenohConfig, add_zenoh_arguments, zenoh_overrides

M = TypeVar("M")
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


class PublisherTracker:
    """Tells a second live publisher of a key from a restarted one, and counts it.

    Some keys have exactly one legitimate publisher (``joint_state``: the bridge,
    ``joint_command``: the IK server). Two runs that keep publishing side by side, i.e. a
    message from a run that was already seen arrives after another run has published within
    ``window_ns``, mean a second process publishes on the key (two stacks merged, a stray
    client). A restarted publisher is not flagged: its old run never sends again. ``extra`` is
    the number of runs found publishing concurrently with another one (a monotonic counter).
    """

    def __init__(self, key: str, window_ns: int = 1_000_000_000) -> None:
        self.key = key
        self.window_ns = window_ns
        self._first_ns: dict[tuple[str, int], int] = {}  # run -> its first message [ns]
        self._last_ns: dict[tuple[str, int], int] = {}  # run -> its latest message [ns]
        self._flagged: set[tuple[str, int]] = set()
        self.extra = 0  # runs seen publishing alongside another, beyond the first [count]

    def seen(self, run: tuple[str, int], t_ns: int) -> None:
        """Record a message from publisher run ``(source, run_id)`` at ``t_ns`` (under a lock)."""
        self._first_ns.setdefault(run, t_ns)
        self._last_ns[run] = t_ns
        if len(self._last_ns) < 2:
            return
        for r in [r for r, t in self._last_ns.items() if t_ns - t > self.window_ns]:
            del self._last_ns[r], self._first_ns[r]  # stopped publishing: restarted, or gone
        # Two runs overlap when each has published after the other's first message; a
        # restarted publisher's old run stopped before its new run began.
        first = self._first_ns[run]
        runs = {run} | {
            r
            for r, t in self._last_ns.items()
            if r != run and t > first and t_ns > self._first_ns[r]
        }
        if len(runs) < 2 or runs <= self._flagged:
            return
        self._flagged |= runs
        self.extra = len(self._flagged) - 1
        log.warning(
            "%s has %d publishers at once (%s); only one process should publish it",
            self.key,
            len(runs),
            ", ".join(f"{src} run {rid}" for src, rid in sorted(runs)),
        )

    def active(self, t_ns: int) -> int:
        """Runs that published within the window before ``t_ns``."""
        return sum(t_ns - t <= self.window_ns for t in self._last_ns.values())


class Inbox(Generic[M]):
    """Latest valid message of one type from one key; malformed payloads are dropped, counted.

    Use as the callback of ``session.declare_subscriber(key, inbox.on_sample)``.
    Payloads that do not decode are counted as ``malformed_<type>``; ``validate`` may raise
    :class:`MessageError` for messages that decode but do not fit (wrong joint names...): they
    are counted as ``invalid_<type>``. Per publisher run (``header.source`` and
    ``header.run_id``), a ``seq`` not greater than the last accepted one is dropped as
    ``out_of_order``; a restarted publisher has a new ``run_id`` and is accepted from seq 0.
    With ``exclusive`` (a key only one process may publish), ``publishers`` tells a second
    concurrent publisher from a restart and :meth:`counters` reports it.
    """

    def __init__(
        self,
        msg_type: type[M],
        drops: DropCounter,
        validate: Callable[[M], None] | None = None,
        on_message: Callable[[Received[M]], None] | None = None,
        exclusive: bool = False,
    ) -> None:
        self.msg_type = msg_type
        tag = getattr(msg_type, "TYPE", "message")
        self.publishers = PublisherTracker(tag) if exclusive else None
        self.drops = drops
        self.validate = validate
        self.on_message = on_message
        self._lock = threading.Lock()
        self._latest: Received[M] | None = None
        self._last_seq: dict[tuple[str, int], int] = {}  # (source, run_id) -> last seq
        self.source_restarts = 0
        self.event = threading.Event()
        self.count = 0

    def on_sample(self, sample: zenoh.Sample) -> None:
        t = now_ns()
        tag = getattr(self.msg_type, "TYPE", "message")
        try:
            msg = decode(sample.payload.to_bytes(), self.msg_type)
        except MessageError as exc:
            self.drops.drop(f"malformed_{tag}", exc)
            log.debug("dropped message on %s: %s", sample.key_expr, exc)
            return
        if self.validate is not None:
            try:
                self.validate(msg)
            except MessageError as exc:
                self.drops.drop(f"invalid_{tag}", exc)
                log.debug("dropped message on %s: %s", sample.key_expr, exc)
                return
        header = msg.header  # type: ignore[attr-defined]
        with self._lock:
            run = (header.source, header.run_id)
            if self.publishers is not None:
                self.publishers.seen(run, t)
            last = self._last_seq.get(run)
            if last is not None and header.seq <= last:
                self.drops.drop("out_of_order")
                return
            if last is None and any(src == header.source for src, _ in self._last_seq):
                self.source_restarts += 1
                log.info("%s restarted (new run %d)", header.source, header.run_id)
            self._last_seq[run] = header.seq
            rec = Received(msg, t)
            self._latest = rec
            self.count += 1
        if self.on_message is not None:
            self.on_message(rec)
        self.event.set()

    def latest(self) -> Received[M] | None:
        with self._lock:
            return self._latest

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
    """

    def __init__(self, rate_hz: float, stop: threading.Event, clock: Clock = WALL_CLOCK) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.period_s = 1.0 / rate_hz
        self.stop = stop
        self.clock = clock
        self._next = clock.now_s() + self.period_s
        self.rate = RateMeter(clock=clock)

    def tick(self) -> int:
        now = self.clock.now_s()
        missed = 0
        delay = self._next - now
        if delay > 0:
            self.clock.wait(self.stop, delay)
        else:
            missed = int(-delay / self.period_s)
        self._next += (missed + 1) * self.period_s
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
    """A Zenoh publisher that encodes message dataclasses."""

    def __init__(self, session: zenoh.Session, key: str, express: bool = True) -> None:
        self._pub = session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME if express else zenoh.Priority.DATA,
            express=express,
        )
        self.key = key

    def put(self, msg: Any) -> None:
        self._pub.put(encode(msg))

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
