"""One MCAP file of a recording: header, attachments, metadata, channels, timed chunks, summary.

Written with the ``mcap`` package's :class:`mcap.writer.Writer`, through an unbuffered file, so
every chunk is in the operating system's hands as soon as it is written: a recorder killed
with SIGKILL leaves a file whose every complete chunk reads back (the summary and index are
written only by :meth:`SessionFile.finish`). A chunk is closed when it holds
``chunk_size_bytes`` or when its first message is ``chunk_duration_s`` old, whichever first.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from mcap.writer import CompressionType, Writer

from astro_teleop.services.recorder import schemas

COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}
PROFILE = "astro_teleop"
"""The MCAP header's profile: messages follow astro-teleop's schemas (docs/recording.md)."""
UNPARSED_SCHEMA = "astro_teleop.unparsed"
"""Schema of a channel holding payloads that are not astro-teleop messages (kept as they came)."""


@dataclass
class Attachment:
    """A file stored in the recording (the URDF, the robot config)."""

    name: str
    media_type: str
    data: bytes
    create_time_ns: int = 0


@dataclass
class StaticInfo:
    """What every file of a recording starts with, so each file is self-contained.

    Attributes:
        attachments: files to attach.
        metadata: MCAP metadata records, name -> (key -> value).
        library: the MCAP header's library string.
    """

    attachments: list[Attachment] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    library: str = "astro-teleop"


class _Direct:
    """Forwards ``write``/``tell``/``flush`` to an unbuffered OS file (mcap would wrap a
    ``RawIOBase`` in a ``BufferedWriter``, whose buffer a SIGKILL loses)."""

    def __init__(self, path: Path) -> None:
        self._f = open(path, "wb", buffering=0)  # noqa: SIM115 (closed by close())

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = self._f.write(view)
            view = view[n:]
        return len(data)

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self._f.close()


class SessionFile:
    """One open MCAP file.

    Args:
        path: where to write (parents are made).
        static: attachments and metadata written at the start.
        compression: ``zstd``, ``lz4`` or ``none``.
        chunk_size_bytes: close a chunk once it holds this much [bytes].
        chunk_duration_s: ... or once its first message is this old [s].
    """

    def __init__(
        self,
        path: Path,
        static: StaticInfo,
        compression: str = "zstd",
        chunk_size_bytes: int = 1_000_000,
        chunk_duration_s: float = 1.0,
    ) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = _Direct(path)
        self._writer = Writer(
            self._file,  # type: ignore[arg-type]
            chunk_size=chunk_size_bytes,
            compression=COMPRESSION[compression],
        )
        self._chunk_duration_s = chunk_duration_s
        self._chunk_opened_s: float | None = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self.messages = 0
        self.opened_s = time.monotonic()
        self._writer.start(profile=PROFILE, library=static.library)
        for a in static.attachments:
            self._writer.add_attachment(
                create_time=a.create_time_ns,
                log_time=time.time_ns(),
                name=a.name,
                media_type=a.media_type,
                data=a.data,
            )
        for name, data in static.metadata.items():
            self._writer.add_metadata(name, data)
        self._file_flush()

    def _file_flush(self) -> None:
        self._writer.flush()
        self._chunk_opened_s = None

    def _schema_id(self, name: str, encoding: str, data: bytes) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._writer.register_schema(name=name, encoding=encoding, data=data)
            self._schemas[name] = sid
        return sid

    def message_channel(self, topic: str, msg_type: str | None) -> int:
        """The channel of ``topic`` for msgpack messages of ``msg_type`` (None: unparsed)."""
        kind = msg_type or ""
        cid = self._channels.get((topic, kind))
        if cid is not None:
            return cid
        if msg_type is None:
            sid = self._schema_id(UNPARSED_SCHEMA, "", b"")
            meta = {"key": topic, "message_type": "", "note": "payloads that did not parse"}
        else:
            sid = self._schema_id(
                schemas.schema_name(msg_type),
                schemas.SCHEMA_ENCODING,
                schemas.schema_bytes(msg_type),
            )
            meta = {
                "key": topic,
                "message_type": msg_type,
                "schema_version": str(schemas.SCHEMA_VERSION),
            }
        cid = self._writer.register_channel(topic, schemas.MESSAGE_ENCODING, sid, meta)
        self._channels[(topic, kind)] = cid
        return cid

    def json_channel(self, topic: str, schema_name: str, schema: dict) -> int:
        """A JSON channel (message encoding ``json``) with a JSON Schema."""
        cid = self._channels.get((topic, schema_name))
        if cid is None:
            sid = self._schema_id(schema_name, "jsonschema", json.dumps(schema).encode())
            cid = self._writer.register_channel(topic, "json", sid, {})
            self._channels[(topic, schema_name)] = cid
        return cid

    def write(
        self,
        channel_id: int,
        log_time_ns: int,
        publish_time_ns: int,
        data: bytes,
        sequence: int = 0,
    ) -> None:
        """Add one message (``sequence`` is kept modulo 2^32, MCAP's field width)."""
        if self._chunk_opened_s is None:
            self._chunk_opened_s = time.monotonic()
        self._writer.add_message(
            channel_id=channel_id,
            log_time=log_time_ns,
            data=data,
            publish_time=publish_time_ns,
            sequence=sequence & 0xFFFFFFFF,
        )
        self.messages += 1

    def tick(self, now_s: float) -> None:
        """Close the open chunk if it is older than the chunk duration."""
        if self._chunk_opened_s is not None and now_s - self._chunk_opened_s >= (
            self._chunk_duration_s
        ):
            self._file_flush()

    @property
    def size_bytes(self) -> int:
        return self._file.tell()

    def finish(self, metadata: dict[str, dict[str, str]]) -> None:
        """Write ``metadata`` (gaps, counts), then the summary and index; close the file."""
        for name, data in metadata.items():
            self._writer.add_metadata(name, data)
        self._writer.finish()
        self._file.close()
