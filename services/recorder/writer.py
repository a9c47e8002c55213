"""The recorder's writer thread: a bounded queue in, MCAP files out, rotated by size or age.

Zenoh's callback threads only copy the payload, stamp the receive time and
:meth:`RecordingWriter.submit` it (never blocking: a full queue drops the sample and counts it,
``dropped_queue_full``). This thread parses each payload's type, schema and header (not the
whole body: the recorder keeps what was on the wire, a reader decodes strictly), accounts for
the publisher's sequence (:mod:`.gaps`), writes the original bytes, derives the Foxglove
channels and closes chunks on time, so the file writing never holds a Zenoh thread.

It also writes the operator's episode marks (:mod:`.episodes`, from the tracker frames'
``operator.episode``) on the ``/astro_teleop/episodes`` channel, Foxglove channels on or off.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack

from astro_teleop.common.messages import (
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    MessageError,
    TrackerFrame,
    decode,
    now_ns,
)
from astro_teleop.common.runtime import LatencyStats, RateMeter
from astro_teleop.services.recorder.config import RecorderConfig
from astro_teleop.services.recorder.episodes import (
    EVENT_SCHEMA,
    EVENT_SCHEMA_NAME,
    EVENTS_TOPIC,
    EpisodeEvent,
    EpisodeMarker,
)
from astro_teleop.services.recorder.foxglove import INFO, FoxgloveDeriver
from astro_teleop.services.recorder.foxglove import log as fox_log
from astro_teleop.services.recorder.gaps import GapCounter
from astro_teleop.services.recorder.session_file import SessionFile, StaticInfo
from astro_teleop.services.recorder.static_info import META_GAPS, META_RECORDER

log = logging.getLogger("astro_teleop.recorder")

LIVELINESS_SCHEMA_NAME = "astro_teleop.Liveliness"
LIVELINESS_SCHEMA = {
    "title": LIVELINESS_SCHEMA_NAME,
    "description": "A liveliness token appeared (alive) or went away",
    "type": "object",
    "properties": {"key": {"type": "string"}, "alive": {"type": "boolean"}},
    "required": ["key", "alive"],
}
_STOP = object()
WRITER_BATCH_S = 0.01
"""The writer thread sleeps this long after each batch, so samples arrive in batches [s]."""


@dataclass(frozen=True)
class Item:
    """One received sample: a message payload, or a liveliness change (``alive`` set)."""

    topic: str
    t_ns: int
    payload: bytes = b""
    alive: bool | None = None


@dataclass
class Parsed:
    """What the recorder reads of a payload: its type and header (None: not a message)."""

    msg_type: str
    body: dict[str, Any]
    seq: int
    stamp_ns: int
    source: str
    run_id: int


def parse(payload: bytes) -> Parsed | None:
    """Type tag, schema version and header of an astro-teleop message, or None."""
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception:  # msgpack raises several unrelated types; the caller counts None
        return None
    if not isinstance(body, dict):
        return None
    tag, schema, h = body.get("type"), body.get("schema"), body.get("header")
    if tag not in MESSAGE_TYPES or type(schema) is not int or schema != SCHEMA_VERSION:
        return None
    if not isinstance(h, dict):
        return None
    seq, stamp, source, run_id = (h.get(k) for k in ("seq", "stamp_ns", "source", "run_id"))
    if not (type(seq) is int and type(stamp) is int and type(run_id) is int):
        return None
    if not isinstance(source, str):
        return None
    return Parsed(tag, body, seq, stamp, source, run_id)


def numbered_path(first: Path, index: int) -> Path:
    """``session.mcap`` for index 0, then ``session_001.mcap``, ``session_002.mcap``..."""
    if index == 0:
        return first
    return first.with_name(f"{first.stem}_{index:03d}{first.suffix or '.mcap'}")


@dataclass
class WriterCounts:
    """Monotonic counters of the writer (read by the diagnostics without a lock: ints)."""

    received: int = 0
    written: int = 0
    dropped_queue_full: int = 0
    unparsed: int = 0
    liveliness: int = 0
    foxglove_written: int = 0
    foxglove_skipped: int = 0
    files: int = 0
    missing: int = 0
    gaps: int = 0
    out_of_order: int = 0
    max_queue_depth: int = 0
    write_errors: int = 0
    episode_events: int = 0
    by_topic: dict[str, int] = field(default_factory=dict)


class RecordingWriter:
    """The bounded queue and the thread that writes it to MCAP files.

    Args:
        config: the recorder config (chunking, compression, rotation, Foxglove channels).
        first_path: the first file; rotated files are numbered after it.
        static: attachments and metadata every file starts with.
        transforms: a :class:`~.transforms.LinkTransforms` for the FrameTransforms channels
            (None: none).
    """

    def __init__(
        self,
        config: RecorderConfig,
        first_path: Path,
        static: StaticInfo,
        transforms: Any = None,
    ) -> None:
        self.config = config
        self.first_path = first_path
        self.static = static
        self.counts = WriterCounts()
        self.paths: list[Path] = []
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=config.queue_size)
        self._drop_lock = threading.Lock()
        self._queued_bytes = 0
        self._max_queued_bytes = int(config.queue_max_mb * 1e6)
        self._gaps = GapCounter()
        self._file: SessionFile | None = None
        self._episodes = EpisodeMarker()
        self._fox = (
            FoxgloveDeriver(config.foxglove.joint_state_rate_hz)
            if config.foxglove.enabled
            else None
        )
        self._transforms = transforms if self._fox is not None else None
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self.latency = LatencyStats()
        self.rate = RateMeter(window=500)
        self.error: BaseException | None = None
        self.opened = threading.Event()

    # ------------------------------------------------------------------ producer side
    def submit(self, item: Item) -> bool:
        """Queue one sample (Zenoh's threads): never blocks; False if dropped (queue full, by
        count or by bytes)."""
        size = len(item.payload)
        with self._drop_lock:
            if self._queued_bytes + size > self._max_queued_bytes:
                self.counts.dropped_queue_full += 1
                return False
            self._queued_bytes += size
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            with self._drop_lock:
                self._queued_bytes -= size
                self.counts.dropped_queue_full += 1
            return False
        return True

    @property
    def queue_depth(self) -> int:
        return self._queue.qsize()

    @property
    def current_path(self) -> Path | None:
        f = self._file
        return f.path if f is not None else None

    @property
    def current_size_bytes(self) -> int:
        f = self._file
        return f.size_bytes if f is not None else 0

    def start(self) -> None:
        self._thread.start()

    def close(self, timeout_s: float = 30.0) -> None:
        """Write what is queued, finalise the file (summary, index) and stop the thread."""
        if self._thread.is_alive():
            self._queue.put(_STOP)
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.error("the MCAP writer did not finish within %.0f s", timeout_s)

    # ------------------------------------------------------------------ writer thread
    def _run(self) -> None:
        try:
            self._open(0)
            self.opened.set()
            tick_s = min(0.1, self.config.chunk_duration_ms * 1e-3 / 4)
            pause = threading.Event()  # never set: a plain, interruptible-free sleep
            stopping = False
            while not stopping:
                try:
                    batch = [self._queue.get(timeout=tick_s)]
                except queue.Empty:
                    batch = []
                while True:  # what accumulated meanwhile, in one go
                    try:
                        batch.append(self._queue.get_nowait())
                    except queue.Empty:
                        break
                depth = len(batch)
                if depth > self.counts.max_queue_depth:
                    self.counts.max_queue_depth = depth
                for item in batch:
                    if item is _STOP:
                        stopping = True
                        break
                    with self._drop_lock:
                        self._queued_bytes -= len(item.payload)
                    self._write(item)
                self._maintain()
                if batch and not stopping:
                    # Let samples accumulate: one wake-up per batch, not per message, costs
                    # the Zenoh threads and this one far fewer GIL hand-overs.
                    pause.wait(WRITER_BATCH_S)
            self._finish("stopped")
        except BaseException as exc:  # the service reports it and stops; never silent
            self.error = exc
            self.counts.write_errors += 1
            log.exception("MCAP writer failed")
            self.opened.set()

    def _open(self, index: int) -> None:
        path = numbered_path(self.first_path, index)
        self._file = SessionFile(
            path,
            self.static,
            compression=self.config.compression,
            chunk_size_bytes=int(self.config.chunk_size_kb * 1000),
            chunk_duration_s=self.config.chunk_duration_ms * 1e-3,
        )
        self._episodes = EpisodeMarker()  # each file tells its own episodes, as export reads it
        self.paths.append(path)
        self.counts.files = len(self.paths)
        log.info("recording to %s", path)

    def _finish(self, reason: str) -> None:
        f = self._file
        if f is None:
            return
        c = self.counts
        f.finish(
            {
                META_GAPS: self._gaps.metadata(),
                META_RECORDER: {
                    "closed": reason,
                    "closed_ns": str(now_ns()),
                    "file_index": str(len(self.paths) - 1),
                    "messages_in_file": str(f.messages),
                    "received_total": str(c.received),
                    "dropped_queue_full_total": str(c.dropped_queue_full),
                    "unparsed_total": str(c.unparsed),
                },
            }
        )
        self._file = None
        log.info("finalised %s (%d messages, %s)", f.path, f.messages, reason)

    def _maintain(self) -> None:
        f = self._file
        if f is None:
            return
        now = time.monotonic()
        f.tick(now)
        rot = self.config.rotation
        too_big = rot.max_size_mb > 0 and f.size_bytes >= rot.max_size_mb * 1e6
        too_old = rot.max_duration_s > 0 and now - f.opened_s >= rot.max_duration_s
        if too_big or too_old:
            self._finish("rotated")
            self._gaps = self._gaps.carry_over()
            self._open(len(self.paths))

    def _write(self, item: Item) -> None:
        f = self._file
        if f is None:
            return
        c = self.counts
        c.received += 1
        c.by_topic[item.topic] = c.by_topic.get(item.topic, 0) + 1
        if item.alive is not None:
            c.liveliness += 1
            cid = f.json_channel(item.topic, LIVELINESS_SCHEMA_NAME, LIVELINESS_SCHEMA)
            data = json.dumps({"key": item.topic, "alive": item.alive}).encode()
            f.write(cid, item.t_ns, item.t_ns, data)
            if self._fox is not None:
                self._write_derived(
                    f, FoxgloveDeriver.liveliness(item.topic, item.alive, item.t_ns), item.t_ns
                )
            return
        p = parse(item.payload)
        if p is None:
            c.unparsed += 1
            f.write(f.message_channel(item.topic, None), item.t_ns, item.t_ns, item.payload)
            return
        g = self._gaps
        before = (g.missing_total, g.gaps_total, g.out_of_order_total)
        lost = g.seen(item.topic, p.source, p.run_id, p.seq)
        c.missing += g.missing_total - before[0]
        c.gaps += g.gaps_total - before[1]
        c.out_of_order += g.out_of_order_total - before[2]
        f.write(
            f.message_channel(item.topic, p.msg_type), item.t_ns, p.stamp_ns, item.payload, p.seq
        )
        c.written += 1
        self.rate.tick()
        self.latency.add_ns("received->written", item.t_ns, now_ns())
        if p.msg_type == "trackers":
            self._write_episode_events(f, self._episode_events(item, p))
        if self._fox is None:
            return
        derived = []
        if lost:
            derived += FoxgloveDeriver.gap(item.topic, p.source, p.run_id, lost, item.t_ns)
        try:
            derived += self._fox.derive(p.msg_type, p.body, item.t_ns)
            if self._transforms is not None:
                derived += self._transforms.derive(p.msg_type, p.body, item.t_ns)
        except (KeyError, TypeError, ValueError, AttributeError):
            c.foxglove_skipped += 1  # a body that is not what its type says: raw copy kept
        self._write_derived(f, derived, item.t_ns)

    def _episode_events(self, item: Item, p: Parsed) -> list[EpisodeEvent]:
        """The episode starts and ends this tracker frame makes: a frame whose raw episode
        differs from its run's current one is decoded strictly, and counts only if valid."""
        op = p.body.get("operator")
        raw = op.get("episode") if isinstance(op, dict) else None
        if not self._episodes.changes(p.source, p.run_id, raw):
            self._episodes.last_ns[(p.source, p.run_id)] = item.t_ns
            return []
        try:
            frame = decode(item.payload, TrackerFrame)
        except MessageError:
            return []
        return self._episodes.update(item.t_ns, p.source, p.run_id, p.seq, frame.operator.episode)

    def _write_episode_events(self, f: SessionFile, events: list[EpisodeEvent]) -> None:
        for e in events:
            cid = f.json_channel(EVENTS_TOPIC, EVENT_SCHEMA_NAME, EVENT_SCHEMA)
            f.write(cid, e.t_ns, e.t_ns, json.dumps(e.to_json()).encode())
            self.counts.episode_events += 1
            log.info("%s", e.text())
            if self._fox is not None:
                self._write_derived(f, [fox_log(e.t_ns, INFO, "operator", e.text())], e.t_ns)

    def _write_derived(self, f: SessionFile, derived: list, t_ns: int) -> None:
        for topic, name, schema, msg in derived:
            cid = f.json_channel(topic, name, schema)
            f.write(cid, t_ns, t_ns, json.dumps(msg).encode())
            self.counts.foxglove_written += 1
