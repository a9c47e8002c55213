"""The one interface every tracker source implements (scripted, replay, WebXR, OpenXR, ...).

A source delivers :class:`RawTrackerSample` in the **VR world frame, converted to z-up**:
x forward (the direction the operator faced at calibration is found by calibration, not
assumed), y left, z up, metres, quaternions ``[x, y, z, w]``. Each source converts from its
runtime's native convention (WebXR and OpenXR are y-up: ``x_z_up = -z_xr``, ``y_z_up = -x_xr``,
``z_z_up = y_xr``) so the gateway's calibration and input mapping are source-independent.

Sources are chosen by name from :data:`SOURCES` (``@register_source("scripted")``), each with
its own typed config dataclass, never by ``if/elif`` on names.
"""

from __future__ import annotations

import abc
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from astro_teleop.common.messages import ControllerInput, Pose, TrackerName


@dataclass
class RawTrackerSample:
    """One sample of all trackers, in the z-up VR world frame.

    Attributes:
        sensed_ns: when the runtime sampled the poses [ns since epoch, ``time.time_ns()``].
        poses: tracker name -> pose; a tracker that is not tracked right now is absent.
        controllers: ``left``/``right`` -> raw buttons and axes, named by the layout.
        seq: the source's own sample counter.
    """

    sensed_ns: int
    poses: dict[TrackerName, Pose]
    controllers: dict[str, ControllerInput] = field(default_factory=dict)
    seq: int = 0


class ViewStream(Protocol):
    """One display connection's feed of the robot (``headset_view.ViewStream``): binary
    frames, each new since the previous call, never queued (newest wins)."""

    def geometry_frame(self) -> bytes:
        """The robot's drawable shapes (sent once per connection)."""
        ...

    def robot_frame(self) -> bytes | None:
        """The latest placements of the measured robot and the IK ghost, or None if unchanged."""
        ...

    def camera_frames(self) -> list[bytes]:
        """The newest image of each camera not sent yet."""
        ...

    def clamp_rate(self, rate_hz: float) -> float:
        """The robot update rate [Hz] for a display that reports ``rate_hz``."""
        ...

    @property
    def robot_rate_hz(self) -> float:
        """Robot updates per second until the display reports its rate [Hz]."""
        ...

    @property
    def camera_period_s(self) -> float:
        """Shortest time between two images of one camera [s]."""
        ...


class ViewFeed(Protocol):
    """The robot and its cameras as a display shows them (``headset_view.HeadsetFeed``)."""

    def open_stream(self) -> ViewStream: ...

    def status(self) -> dict[str, int]: ...


class TrackerSource(abc.ABC):
    """A stream of tracker samples. Used as a context manager: ``with source: ...``."""

    shows_view: bool = False
    """Whether the source has a display that draws the robot (:meth:`attach_view`)."""

    @abc.abstractmethod
    def open(self) -> None:
        """Acquire the device/runtime/server; raise :class:`TrackerSourceError` with what is
        missing if it cannot (e.g. no OpenXR runtime)."""

    @abc.abstractmethod
    def read(self, timeout_s: float) -> RawTrackerSample | None:
        """The next sample, blocking up to ``timeout_s`` [s]; None if none arrived in time."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release everything; idempotent."""

    def status(self) -> dict[str, Any]:
        """Source-specific status for diagnostics (connected clients, rate, ...)."""
        return {}

    def set_status(self, status: dict[str, Any]) -> None:  # noqa: B027 (optional hook)
        """Operator feedback from the gateway (enabled, clutch, grasps, robot mode, latency),
        for sources that can show it to the operator (the WebXR page); others ignore it."""

    def attach_view(self, feed: ViewFeed) -> None:  # noqa: B027 (optional hook)
        """The robot, the IK ghost and the cameras to show the operator, for sources with a
        display (``shows_view``: the WebXR page); others ignore it. Called before ``open``."""

    def __enter__(self) -> TrackerSource:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LatestSample:
    """Hand-over of the newest sample from a producer thread (a VR runtime loop, a WebSocket
    server) to the gateway's :meth:`TrackerSource.read`: the reader gets each sample at most
    once and never an older one; a sample not read before the next arrives is superseded."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._latest: RawTrackerSample | None = None
        self._read_seq = -1
        self.superseded = 0

    def put(self, sample: RawTrackerSample) -> None:
        with self._cond:
            if self._latest is not None and self._latest.seq > self._read_seq:
                self.superseded += 1
            self._latest = sample
            self._cond.notify_all()

    def read(self, timeout_s: float) -> RawTrackerSample | None:
        """The newest sample not read yet, waiting up to ``timeout_s`` [s]; None if none."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._latest is None or self._latest.seq <= self._read_seq:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self._cond.wait(remaining):
                    return None
            self._read_seq = self._latest.seq
            return self._latest


class TrackerSourceError(RuntimeError):
    """A tracker source cannot run; the message says what is missing and how to fix it."""


SourceFactory = Callable[[Any], TrackerSource]
SOURCES: dict[str, tuple[type, SourceFactory]] = {}
"""Source name -> (config dataclass, factory taking that config)."""


def register_source(name: str, config_cls: type) -> Callable[[SourceFactory], SourceFactory]:
    """Register a tracker source under ``name`` with its config dataclass."""

    def deco(factory: SourceFactory) -> SourceFactory:
        if name in SOURCES:
            raise ValueError(f"tracker source {name!r} registered twice")
        SOURCES[name] = (config_cls, factory)
        return factory

    return deco
