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
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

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


class TrackerSource(abc.ABC):
    """A stream of tracker samples. Used as a context manager: ``with source: ...``."""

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

    def __enter__(self) -> TrackerSource:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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
