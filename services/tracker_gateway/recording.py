"""Tracker recordings: a msgpack stream of :class:`RawTrackerSample` with a header record.

File layout (one msgpack object after another, no framing beyond msgpack's own)::

    {"format": "astro-teleop-trackers", "version": 1, "created_ns": int, "source": str}
    {"t": sensed_ns, "seq": int,
     "poses": {tracker: [px, py, pz, qx, qy, qz, qw]},           # z-up VR world frame [m]
     "controllers": {side: {"layout": str, "buttons": {name: bool}, "axes": {name: float}}}}
    ...

Samples are written as they are read from the source (before calibration), so a replay goes
through the same calibration and input mapping as the live session.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

import msgpack

from astro_teleop.common.messages import ControllerInput, Pose, now_ns
from astro_teleop.services.tracker_gateway.sources.base import RawTrackerSample

FORMAT = "astro-teleop-trackers"
VERSION = 1
TRACKER_NAMES = ("head", "left", "right", "waist")


class RecordingError(ValueError):
    """A recording file is not valid; ``index`` is the record number (0 = header)."""

    def __init__(self, path: str, index: int, reason: str) -> None:
        self.path = path
        self.index = index
        super().__init__(f"{path}: record {index}: {reason}")


def sample_to_record(sample: RawTrackerSample) -> dict[str, Any]:
    return {
        "t": sample.sensed_ns,
        "seq": sample.seq,
        "poses": {n: [*p.position_m, *p.orientation_xyzw] for n, p in sample.poses.items()},
        "controllers": {
            side: {"layout": c.layout, "buttons": dict(c.buttons), "axes": dict(c.axes)}
            for side, c in sample.controllers.items()
        },
    }


def record_to_sample(rec: Any) -> RawTrackerSample:
    """Inverse of :func:`sample_to_record`; raises ValueError on malformed records."""
    if not isinstance(rec, dict):
        raise ValueError(f"expected a map, got {type(rec).__name__}")
    t, seq = rec.get("t"), rec.get("seq")
    if not isinstance(t, int) or not isinstance(seq, int):
        raise ValueError("'t' and 'seq' must be integers")
    poses: dict[str, Pose] = {}
    for name, v in dict(rec.get("poses", {})).items():
        if name not in TRACKER_NAMES:
            raise ValueError(f"unknown tracker {name!r}; valid: {', '.join(TRACKER_NAMES)}")
        if (
            not isinstance(v, list)
            or len(v) != 7
            or not all(isinstance(x, int | float) and math.isfinite(x) for x in v)
        ):
            raise ValueError(f"pose of {name!r} must be 7 finite numbers")
        poses[name] = Pose(
            position_m=[float(x) for x in v[:3]], orientation_xyzw=[float(x) for x in v[3:]]
        )
    controllers: dict[str, ControllerInput] = {}
    for side, c in dict(rec.get("controllers", {})).items():
        if side not in ("left", "right") or not isinstance(c, dict):
            raise ValueError(f"bad controller entry {side!r}")
        buttons = {str(k): bool(v) for k, v in dict(c.get("buttons", {})).items()}
        axes = {str(k): float(v) for k, v in dict(c.get("axes", {})).items()}
        controllers[side] = ControllerInput(
            side=side, layout=str(c.get("layout", "scripted")), buttons=buttons, axes=axes
        )
    return RawTrackerSample(sensed_ns=t, poses=poses, controllers=controllers, seq=seq)  # type: ignore[arg-type]


class TrackerRecorder:
    """Appends samples to a new recording file; use as a context manager."""

    def __init__(self, path: str | Path, source: str = "") -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO | None = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        self._packer = msgpack.Packer(use_bin_type=True)
        self._file.write(
            self._packer.pack(
                {"format": FORMAT, "version": VERSION, "created_ns": now_ns(), "source": source}
            )
        )
        self.count = 0

    def write(self, sample: RawTrackerSample) -> None:
        if self._file is None:
            raise ValueError("recorder is closed")
        self._file.write(self._packer.pack(sample_to_record(sample)))
        self.count += 1

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> TrackerRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_recording(path: str | Path) -> tuple[dict[str, Any], Iterator[RawTrackerSample]]:
    """Open a recording: its header and an iterator over its samples.

    Raises:
        RecordingError: not a recording, wrong format version, or a malformed record.
    """
    name = str(path)
    f = open(path, "rb")  # noqa: SIM115 (closed by the generator)
    unpacker = msgpack.Unpacker(f, raw=False, strict_map_key=True)
    try:
        header = next(unpacker)
    except (StopIteration, ValueError, msgpack.UnpackException) as exc:
        f.close()
        raise RecordingError(name, 0, f"no header record ({exc or 'empty file'})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        f.close()
        raise RecordingError(name, 0, f"not an {FORMAT} recording")
    if header.get("version") != VERSION:
        f.close()
        raise RecordingError(name, 0, f"version {header.get('version')!r}, expected {VERSION}")

    def samples() -> Iterator[RawTrackerSample]:
        with f:
            index = 1
            try:
                for rec in unpacker:
                    try:
                        yield record_to_sample(rec)
                    except (ValueError, TypeError) as exc:
                        raise RecordingError(name, index, str(exc)) from None
                    index += 1
            except (ValueError, msgpack.UnpackException) as exc:
                if isinstance(exc, RecordingError):
                    raise
                raise RecordingError(name, index, f"corrupt msgpack: {exc}") from None

    return header, samples()
