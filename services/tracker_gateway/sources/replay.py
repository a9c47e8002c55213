"""Replay a tracker recording (see ``recording.py``) at its recorded timing.

Sample ``k`` is emitted at ``open time + (t_k - t_0) / rate_scale`` (looped recordings start
again one mean sample period after their last sample). With ``restamp`` (default) each sample's
``sensed_ns`` is the emission time, so downstream latency figures stay meaningful; without it the
recorded stamps are kept.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

from astro_teleop.common.clock import WALL_CLOCK, Clock
from astro_teleop.common.config import ConfigError
from astro_teleop.common.messages import now_ns
from astro_teleop.services.tracker_gateway.recording import RecordingError, read_recording
from astro_teleop.services.tracker_gateway.sources.base import (
    RawTrackerSample,
    TrackerSource,
    TrackerSourceError,
    register_source,
)


@dataclass
class ReplaySourceConfig:
    """Options of the replay source (``[source.options]``)."""

    path: str = ""
    """Recording file (written by ``astro-teleop gateway --record FILE``)."""
    rate_scale: float = 1.0
    """Playback speed: 2.0 plays twice as fast [1]."""
    loop: bool = False
    """Start again at the end."""
    restamp: bool = True
    """Replace ``sensed_ns`` by the emission time (False: keep the recorded stamps)."""

    def __post_init__(self) -> None:
        if self.rate_scale <= 0.0:
            raise ConfigError("rate_scale", f"must be > 0, got {self.rate_scale}")


class ReplaySource(TrackerSource):
    """Emits the samples of a recording at their recorded timing."""

    def __init__(self, config: ReplaySourceConfig, clock: Clock = WALL_CLOCK) -> None:
        self._clock = clock
        self.config = config
        self.samples: list[RawTrackerSample] = []
        self.header: dict[str, Any] = {}
        self._closed = threading.Event()
        self._t0 = 0.0
        self._index = 0
        self._loop_offset_s = 0.0
        self._duration_s = 0.0
        self.loops = 0
        self.finished = False

    def open(self) -> None:
        if not self.config.path:
            raise TrackerSourceError("replay source needs source.options.path (a recording file)")
        try:
            self.header, it = read_recording(self.config.path)
            self.samples = list(it)
        except FileNotFoundError:
            raise TrackerSourceError(f"recording not found: {self.config.path}") from None
        except RecordingError as exc:
            raise TrackerSourceError(str(exc)) from None
        if not self.samples:
            raise TrackerSourceError(f"recording {self.config.path} has no samples")
        t0 = self.samples[0].sensed_ns
        self._offsets_s = [(s.sensed_ns - t0) * 1e-9 for s in self.samples]
        n = len(self.samples)
        mean_period = self._offsets_s[-1] / (n - 1) if n > 1 else 0.0
        self._duration_s = self._offsets_s[-1] + mean_period
        self._closed.clear()
        self._t0 = self._clock.now_s()
        self._index = 0
        self._loop_offset_s = 0.0

    def close(self) -> None:
        self._closed.set()

    def read(self, timeout_s: float) -> RawTrackerSample | None:
        if self._index >= len(self.samples):
            if not self.config.loop or self._duration_s <= 0.0:
                self.finished = True
                self._clock.wait(self._closed, timeout_s)
                return None
            self._index = 0
            self._loop_offset_s += self._duration_s
            self.loops += 1
        due = (
            self._t0 + (self._loop_offset_s + self._offsets_s[self._index]) / self.config.rate_scale
        )
        delay = due - self._clock.now_s()
        if delay > timeout_s:
            self._clock.wait(self._closed, timeout_s)
            return None
        if delay > 0.0 and self._clock.wait(self._closed, delay):
            return None
        if self._closed.is_set():
            return None
        rec = self.samples[self._index]
        self._index += 1
        return RawTrackerSample(
            sensed_ns=now_ns() if self.config.restamp else rec.sensed_ns,
            poses=dict(rec.poses),
            controllers=dict(rec.controllers),
            seq=rec.seq,
        )

    def status(self) -> dict[str, Any]:
        return {
            "samples": len(self.samples),
            "index": self._index,
            "loops": self.loops,
            "finished": self.finished,
        }


@register_source("replay", ReplaySourceConfig)
def _make(config: ReplaySourceConfig) -> TrackerSource:
    return ReplaySource(config)
