"""``astro-teleop replay FILE.mcap``: republish recorded keys with their recorded timing.

Messages go out at their recorded receive times (log time), scaled by ``--rate``, for a time
range (``--start-s``/``--end-s``, seconds from the file's first message) and a set of keys
(``--keys trackers``, names relative to the robot's key root; default: every recorded message
key but diagnostics). They are published on this network's keys (``--robot-id`` and
``--key-prefix`` may differ from the recording's).

**Headers.** Receivers order messages per (source, run_id, seq), lease each key to one
publisher run and reject stale stamps, so by default every message is re-stamped as a new
publisher run: source ``replay/<instance>``, a new ``run_id`` per key, ``seq`` from 0, every
timestamp (``stamp_ns``, ``origin_ns``, ``sensed_ns``...) shifted by the same offset, so
relative timing and latencies are kept. The IK follows one operator by lease: replayed
tracker frames drive it only while no live gateway holds its lease (a living gateway keeps it:
they are refused as ``dropped_not_holder``), and the bridge likewise follows only one IK run.
``--original-headers`` republishes the recorded headers unchanged (for passive consumers: a
live IK or bridge rejects such stale stamps).

**Real hardware.** ``joint_command`` and ``grasp_command`` are published only when no bridge
on the network drives real hardware (:mod:`.hardware_guard`), unless ``--allow-hardware``.

Module-level imports stay light: the CLI imports this module to build ``--help``.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from astro_teleop.common.runtime import add_common_arguments, common_overrides

log = logging.getLogger("astro_teleop.replay")
SERVICE = "replay"
COMMAND_KEYS = ("joint_command", "grasp_command")
EXIT_REFUSED = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser)
    parser.add_argument("file", metavar="FILE.mcap", help="a recording (astro-teleop record)")
    g = parser.add_argument_group("replay")
    g.add_argument("--rate", type=float, default=1.0, help="speed factor (0.5: half speed)")
    g.add_argument("--start-s", type=float, default=0.0, help="from this time in the file [s]")
    g.add_argument("--end-s", type=float, help="up to this time in the file [s] (default: end)")
    g.add_argument(
        "--keys",
        metavar="KEY[,KEY...]",
        help="keys to replay, relative to the robot's root (trackers, joint_state, "
        "joint_command, grasp_command, ik/preview, <service>/diagnostics); "
        "default: all but diagnostics",
    )
    g.add_argument(
        "--allow-hardware",
        action="store_true",
        help="publish commands even if a bridge may drive real hardware",
    )
    g.add_argument(
        "--original-headers",
        action="store_true",
        help="keep the recorded headers (source, run, seq, stamps) instead of re-stamping",
    )


def shift_stamps(obj: Any, offset_ns: int) -> Any:
    """A copy of message ``obj`` with every ``*_ns`` integer field shifted by ``offset_ns``
    (the header's included), nested records and lists too."""
    if dataclasses.is_dataclass(obj):
        changes = {}
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if f.name.endswith("_ns") and type(value) is int:
                changes[f.name] = value + offset_ns
            elif dataclasses.is_dataclass(value) or isinstance(value, list):
                changes[f.name] = shift_stamps(value, offset_ns)
        return dataclasses.replace(obj, **changes)
    if isinstance(obj, list):
        return [shift_stamps(v, offset_ns) for v in obj]
    return obj


@dataclass
class ReplayCounts:
    published: dict[str, int] = field(default_factory=dict)
    invalid: int = 0
    late_ms_max: float = 0.0


class Replayer:
    """Publishes a recording's messages on schedule through a ServiceNode.

    Args:
        messages: the recorded messages to publish, in log-time order (``Recorded``).
        recorded_root / root: the recording's key root and this network's.
        rate: speed factor.
        restamp: re-stamp as a new publisher run (see the module docstring).
        guard: judges whether commands may go out (None: always).
    """

    def __init__(
        self,
        messages: Any,
        recorded_root: str,
        root: str,
        source: str,
        rate: float,
        restamp: bool,
        guard: Any = None,
    ) -> None:
        self.messages = messages
        self.recorded_root = recorded_root
        self.root = root
        self.source = source
        self.rate = rate
        self.restamp = restamp
        self.guard = guard
        self.counts = ReplayCounts()
        self.refused: str = ""
        self._outputs: dict[str, Any] = {}
        self._diag_seq: Any = None
        self.position_s = 0.0

    def _output(self, node: Any, key: str) -> Any:
        from astro_teleop.common.messages import SequenceCounter
        from astro_teleop.common.node import Output

        out = self._outputs.get(key)
        if out is None:
            out = Output(node.publisher(key), SequenceCounter(self.source))
            self._outputs[key] = out
        return out

    def run(self, node: Any, stop: threading.Event) -> bool:
        """Publish everything on schedule; False if stopped (by ``stop`` or the guard)."""
        from astro_teleop.common.messages import MessageError, decode

        t0_wall = time.monotonic()
        t0_log: int | None = None
        for rec in self.messages:
            if t0_log is None:
                t0_log = rec.log_time_ns
            self.position_s = (rec.log_time_ns - t0_log) * 1e-9
            due = t0_wall + self.position_s / self.rate
            delay = due - time.monotonic()
            if delay > 0 and stop.wait(delay):
                return False
            if stop.is_set():
                return False
            self.counts.late_ms_max = max(self.counts.late_ms_max, -delay * 1e3)
            rel = rec.topic.removeprefix(f"{self.recorded_root}/")
            if rel in COMMAND_KEYS and self.guard is not None:
                verdict = self.guard.verdict()
                if not verdict.allowed:
                    self.refused = verdict.reason
                    return False
            try:
                msg = decode(rec.data)
            except MessageError as exc:
                self.counts.invalid += 1
                log.debug("not replayed (%s): %s", rec.topic, exc)
                continue
            out = self._output(node, f"{self.root}/{rel}")
            if self.restamp:
                header = out.seq.next()
                shifted = shift_stamps(msg, header.stamp_ns - msg.header.stamp_ns)
                header.origin_ns = shifted.header.origin_ns
                msg = dataclasses.replace(shifted, header=header)
            out.pub.put(msg)
            self.counts.published[rel] = self.counts.published.get(rel, 0) + 1
            if node.diagnostics_due():
                node.diagnostics.put(self.diagnostics())
        return True

    def diagnostics(self) -> Any:
        from astro_teleop.common.messages import Diagnostics, SequenceCounter

        if self._diag_seq is None:
            self._diag_seq = SequenceCounter(self.source)
        counters = {f"published_{k.replace('/', '_')}": v for k, v in self.counts.published.items()}
        counters["invalid"] = self.counts.invalid
        return Diagnostics(
            header=self._diag_seq.next(),
            service=SERVICE,
            rate_hz=0.0,
            latencies=[],
            counters=counters,
            values={"position_s": self.position_s, "late_ms_max": self.counts.late_ms_max},
            status=f"replaying at {self.rate:g}x: {self.position_s:.1f} s",
            leases={},
        )


def is_message_schema(name: str) -> bool:
    """A raw channel's schema (``astro_teleop.JointState.v1``), not a derived one."""
    from astro_teleop.common.messages import MESSAGE_TYPES
    from astro_teleop.services.recorder.schemas import schema_name

    return name in {schema_name(t) for t in MESSAGE_TYPES}


def select_topics(topics: dict[str, str], recorded_root: str, keys: str | None) -> list[str]:
    """Recorded message topics to replay: ``keys`` (relative names), or all but diagnostics.

    Raises ConfigError naming the recorded keys when a requested key is not in the file."""
    from astro_teleop.common.config import ConfigError

    prefix = f"{recorded_root}/"
    recorded = {
        t.removeprefix(prefix): t
        for t, schema in topics.items()
        if t.startswith(prefix) and is_message_schema(schema)
    }
    if keys is None:
        return sorted(t for rel, t in recorded.items() if not rel.endswith("diagnostics"))
    wanted = [k.strip().strip("/") for k in keys.split(",") if k.strip()]
    missing = [k for k in wanted if k not in recorded]
    if missing:
        raise ConfigError(
            "--keys",
            f"{', '.join(missing)} not in the recording; recorded: {', '.join(sorted(recorded))}",
        )
    return [recorded[k] for k in wanted]


def run(args: argparse.Namespace) -> int:
    """Replay, then exit. Exit codes: 0 done, 1 unreadable file, 2 bad arguments, 3 commands
    refused (a bridge may drive real hardware)."""
    from astro_teleop.common.config import ConfigError, load_toml
    from astro_teleop.common.messages import Diagnostics, DropCounter
    from astro_teleop.common.node import ServiceNode
    from astro_teleop.common.runtime import Inbox, setup_logging, shutdown_event
    from astro_teleop.common.zenoh_session import open_session
    from astro_teleop.services.recorder.config import ReplayConfig
    from astro_teleop.services.recorder.hardware_guard import HardwareGuard
    from astro_teleop.services.recorder.reader import (
        RecordingError,
        RecordingFile,
        check_schema,
    )
    from astro_teleop.services.recorder.static_info import META_RECORDING

    setup_logging(args.log_level)
    if not args.rate > 0:
        raise ConfigError("--rate", f"must be > 0, got {args.rate}")
    config = load_toml(ReplayConfig, args.config, common_overrides(args))
    try:
        recording = RecordingFile(args.file)
        all_meta = recording.metadata()
        check_schema(args.file, all_meta)
        meta = all_meta.get(META_RECORDING, {})
        topics = recording.topics()
    except RecordingError as exc:
        log.error("%s", exc)
        return 1
    recorded_root = meta.get("key_root") or config.network.keys().root
    selected = select_topics(topics, recorded_root, args.keys)
    first = next(iter(recording.messages()), None)
    if first is None:
        log.error("%s holds no message", args.file)
        return 1
    start_ns = first.log_time_ns + int(args.start_s * 1e9)
    end_ns = None if args.end_s is None else first.log_time_ns + int(args.end_s * 1e9)
    keys = config.network.keys()
    source = f"{SERVICE}/{config.network.instance}"
    sends_commands = any(t.removeprefix(f"{recorded_root}/") in COMMAND_KEYS for t in selected)
    with (
        shutdown_event() as stop,
        open_session(config.zenoh) as session,
        ServiceNode(
            session, keys, SERVICE, config.diagnostics_rate_hz, tls=config.zenoh.tls
        ) as node,
    ):
        guard = None
        if sends_commands and not args.allow_hardware:
            guard = HardwareGuard(config.simulated_drivers, node.alive.alive)
            node.subscribe(
                keys.diagnostics("bridge"),
                Inbox(Diagnostics, DropCounter(), on_message=guard.on_diagnostics),
            )
            stop.wait(config.hardware_check_s)
            verdict = guard.verdict()
            if not verdict.allowed:
                print(
                    f"astro-teleop replay: refusing to publish commands: {verdict.reason}; "
                    "--allow-hardware overrides",
                    flush=True,
                )
                return EXIT_REFUSED
            log.info("commands allowed: %s", verdict.reason)
        if any(t.endswith("/trackers") for t in selected) and node.alive.alive("gateway/"):
            log.warning(
                "a live gateway is up: the IK keeps following it (its lease) and refuses "
                "the replayed tracker frames while it lives"
            )
        node.announce()
        replayer = Replayer(
            recording.messages(selected, start_ns, end_ns),
            recorded_root,
            keys.root,
            source,
            args.rate,
            restamp=not args.original_headers,
            guard=guard,
        )
        done = replayer.run(node, stop)
    c = replayer.counts
    if replayer.refused:
        print(f"astro-teleop replay: stopped publishing commands: {replayer.refused}", flush=True)
        return EXIT_REFUSED
    total = sum(c.published.values())
    per_key = ", ".join(f"{k} {v}" for k, v in sorted(c.published.items()))
    print(
        f"replayed {total} messages ({per_key})"
        f"{'' if done else ', stopped early'}; {c.invalid} invalid not replayed; "
        f"latest {c.late_ms_max:.1f} ms behind schedule",
        flush=True,
    )
    return 0
