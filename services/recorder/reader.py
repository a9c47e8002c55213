"""Reading a recording with the ``mcap`` package, also one that a killed recorder left.

A finalised file (footer, summary, index) is read through the index, in log-time order. A
file without a footer (the recorder was killed) is read record by record from the start up to
the last complete record: every chunk written before the kill, nothing of the one being
filled. :func:`recover` writes such a file again, finalised.
"""

from __future__ import annotations

import io
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from astro_teleop.services.recorder.schemas import MESSAGE_ENCODING


class RecordingError(RuntimeError):
    """A file that is not a readable recording (says which file and why)."""


@dataclass(frozen=True)
class Recorded:
    """One message of a recording.

    Attributes:
        topic: the channel's topic (the Zenoh key for raw channels).
        log_time_ns: when the recorder received it [ns].
        publish_time_ns: the message's ``header.stamp_ns`` (raw channels) [ns].
        data: the payload, as received.
        encoding: the channel's message encoding (``msgpack``, ``json``).
        schema: the schema name (``astro_teleop.JointState.v1``...).
    """

    topic: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    encoding: str
    schema: str
    sequence: int = 0

    @property
    def is_message(self) -> bool:
        """A raw astro-teleop message (msgpack), not a derived or liveliness record."""
        return self.encoding == MESSAGE_ENCODING and self.schema.startswith("astro_teleop.")


def _records_until_truncation(f: io.BufferedReader) -> Iterator[object]:
    """Every complete record from the start; stops quietly at a truncated end."""
    it = iter(StreamReader(f, validate_crcs=True).records)
    while True:
        try:
            yield next(it)
        except StopIteration:
            return
        except McapError:  # EndOfFile inside a partial record: the kill's cut
            return


class RecordingFile:
    """One MCAP file of a recording, open for reading.

    Attributes:
        path: the file.
        complete: it has its footer and summary (finalised); False for a killed recorder's.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise RecordingError(f"{self.path}: no such file")
        self.complete = self._has_summary()

    def _has_summary(self) -> bool:
        with open(self.path, "rb") as f:
            try:
                reader = SeekingReader(f)
                return reader.get_summary() is not None
            except (McapError, OSError, ValueError) as exc:
                if f.tell() == 0 and "magic" in str(exc).lower():
                    raise RecordingError(f"{self.path}: not an MCAP file ({exc})") from None
                return False

    def _stream(self) -> Iterator[object]:
        with open(self.path, "rb") as f:
            yield from _records_until_truncation(f)

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (a later record of the same name wins)."""
        out: dict[str, dict[str, str]] = {}
        if self.complete:
            with open(self.path, "rb") as f:
                for m in SeekingReader(f).iter_metadata():
                    out[m.name] = dict(m.metadata)
            return out
        for r in self._stream():
            if isinstance(r, Metadata):
                out[r.name] = dict(r.metadata)
        return out

    def attachments(self) -> dict[str, bytes]:
        """Attachments by name."""
        out: dict[str, bytes] = {}
        if self.complete:
            with open(self.path, "rb") as f:
                for a in SeekingReader(f).iter_attachments():
                    out[a.name] = a.data
            return out
        for r in self._stream():
            if isinstance(r, Attachment):
                out[r.name] = r.data
        return out

    def messages(
        self,
        topics: Iterable[str] | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[Recorded]:
        """Messages with ``start_ns <= log time < end_ns`` on ``topics`` (None: all), in log
        time order (a killed recorder's file: in file order, which is arrival order)."""
        wanted = set(topics) if topics is not None else None
        if self.complete:
            with open(self.path, "rb") as f:
                for schema, channel, msg in SeekingReader(f).iter_messages(
                    topics=list(wanted) if wanted is not None else None,
                    start_time=start_ns,
                    end_time=None if end_ns is None else end_ns - 1,
                    log_time_order=True,
                ):
                    yield _recorded(schema, channel, msg)
            return
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for r in self._stream():
            if isinstance(r, Schema):
                schemas[r.id] = r
            elif isinstance(r, Channel):
                channels[r.id] = r
            elif isinstance(r, Message):
                ch = channels[r.channel_id]
                if wanted is not None and ch.topic not in wanted:
                    continue
                if start_ns is not None and r.log_time < start_ns:
                    continue
                if end_ns is not None and r.log_time >= end_ns:
                    continue
                yield _recorded(schemas.get(ch.schema_id), ch, r)

    def topics(self) -> dict[str, str]:
        """Topic -> schema name of every channel (from the summary, or by reading)."""
        out: dict[str, str] = {}
        if self.complete:
            with open(self.path, "rb") as f:
                summary = SeekingReader(f).get_summary()
            if summary is None:
                raise RecordingError(f"{self.path}: the summary went away while reading")
            for ch in summary.channels.values():
                sch = summary.schemas.get(ch.schema_id)
                out.setdefault(ch.topic, sch.name if sch else "")
            return out
        schemas: dict[int, str] = {}
        for r in self._stream():
            if isinstance(r, Schema):
                schemas[r.id] = r.name
            elif isinstance(r, Channel):
                out.setdefault(r.topic, schemas.get(r.schema_id, ""))
        return out


def _recorded(schema: Schema | None, channel: Channel, msg: Message) -> Recorded:
    return Recorded(
        topic=channel.topic,
        log_time_ns=msg.log_time,
        publish_time_ns=msg.publish_time,
        data=msg.data,
        encoding=channel.message_encoding,
        schema=schema.name if schema is not None else "",
        sequence=msg.sequence,
    )


def recover(src: str | Path, dst: str | Path) -> int:
    """Write the readable part of ``src`` (a killed recorder's file) to ``dst``, finalised
    (summary and index); returns the number of messages written."""
    n = 0
    with open(src, "rb") as f, open(dst, "wb") as out:
        w = Writer(out)
        w.start(profile="astro_teleop", library="astro-teleop recover")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for r in _records_until_truncation(f):
            if isinstance(r, Schema):
                schema_ids[r.id] = w.register_schema(r.name, r.encoding, r.data)
            elif isinstance(r, Channel):
                channel_ids[r.id] = w.register_channel(
                    r.topic, r.message_encoding, schema_ids.get(r.schema_id, 0), dict(r.metadata)
                )
            elif isinstance(r, Message):
                w.add_message(
                    channel_ids[r.channel_id], r.log_time, r.data, r.publish_time, r.sequence
                )
                n += 1
            elif isinstance(r, Attachment):
                w.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
            elif isinstance(r, Metadata):
                w.add_metadata(r.name, dict(r.metadata))
        w.add_metadata("astro_teleop.recovered", {"from": str(src), "messages": str(n)})
        w.finish()
    return n


def check_schema(path: Path | str, meta: dict[str, dict[str, str]]) -> None:
    """Raise :class:`RecordingError` when the recording at ``path``, whose metadata is ``meta``
    (:meth:`RecordingFile.metadata`), holds messages of another schema version than this
    install decodes (its ``astro_teleop.recording`` metadata names the version; a file without
    it is let through, and its messages tell when they are decoded)."""
    from astro_teleop.common.messages import SCHEMA_VERSION
    from astro_teleop.services.recorder.static_info import META_RECORDING, META_SOFTWARE

    recorded = meta.get(META_RECORDING, {}).get("schema_version")
    if recorded is None or recorded == str(SCHEMA_VERSION):
        return
    software = meta.get(META_SOFTWARE, {})
    made_by = ", ".join(
        f"{k} {software[k]}" for k in ("astro-teleop", "git_commit") if k in software
    )
    raise RecordingError(
        f"{path}: its messages follow schema {recorded}, this install decodes schema "
        f"{SCHEMA_VERSION} only (common/messages.py SCHEMA_VERSION); read it with the "
        f"astro-teleop that recorded it ({made_by or 'its version is not recorded'})"
    )
