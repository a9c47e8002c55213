"""A scripted operator: smooth, reproducible motion from a seed plus a scripted input timeline.

For demos (the robot moves on its own) and tests (exact poses and inputs can be injected).

Body model, in the z-up VR world frame of a standing operator of height ``H`` facing
``heading_deg`` at ``origin_m`` (all trackers' local frames: x forward, y left, z up at the
neutral pose). The neutral pose is the calibration pose documented in ``calibration.py``:
upright, looking ahead, upper arms hanging, elbows bent so the forearms point forward::

    headset      (0,             0,          0.932 H)   eye height
    left / right (0.20 H,   +/- 0.126 H,     0.63 H)    controllers in front of the belly
    waist        (0.07 H,        0,          0.57 H)    tracker on the belt buckle

Motion: each coordinate and each roll/pitch/yaw angle of each tracker is the neutral value plus
a sum of three sinusoids with frequencies in ``[0.05, 0.35]`` Hz, random phases and amplitudes
summing to the tracker's range (hands +/-0.12 m, +/-0.35 rad; head +/-0.03 m, yaw +/-0.5 rad,
pitch +/-0.25 rad; waist +/-0.02 m, yaw +/-0.25 rad), all drawn from ``seed``. The motion fades in
with a smoothstep over ``ramp_s`` after ``motion_start_s`` so the calibration press sees the exact
neutral pose. Speed is bounded by ``sum A 2 pi f + A 1.5 / ramp_s`` (< 0.4 m/s for the hands).

Inputs (layout ``scripted``: buttons ``enable``, ``calibrate``, ``clutch``, ``select_head``,
``select_torso``, ``hand_lock``; axes ``trigger``, ``thumbstick_x``), timeline ``demo``:
calibrate pressed 0.5-0.7 s; enable held from 1.0 s on; each trigger 0 -> 1 -> 0 with a 6 s
period (right from 3 s on, left from 6 s on); a grasp-type flick of the right stick every 8 s
(at 5 s, 13 s, ...) and of the left every 10 s (at 7 s, ...); the right arm clutched out
14-15 s of every 20 s; hand lock toggled on at 22 s and off at 27 s of every 30 s.
Timeline ``calibrate_only``: the calibrate press and the enable hold only. ``none``: no input.

Sample ``k`` is ``sample_at(k / rate_hz)``: content depends only on the seed, the options and the
sample time. :meth:`ScriptedSource.override` injects exact poses or inputs (sticky until
:meth:`ScriptedSource.clear_overrides`).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from astro_teleop.common.clock import WALL_CLOCK, Clock
from astro_teleop.common.config import ConfigError
from astro_teleop.common.messages import ControllerInput, Pose, TrackerName, now_ns
from astro_teleop.common.rotations import rot_z, rpy_matrix, rt_to_pose
from astro_teleop.services.tracker_gateway.sources.base import (
    RawTrackerSample,
    TrackerSource,
    register_source,
)

TRACKERS: tuple[TrackerName, ...] = ("head", "left", "right", "waist")

NEUTRAL_FRACTIONS: dict[str, tuple[float, float, float]] = {
    "head": (0.0, 0.0, 0.932),
    "left": (0.20, 0.126, 0.63),
    "right": (0.20, -0.126, 0.63),
    "waist": (0.07, 0.0, 0.57),
}
"""Neutral tracker positions as fractions of the operator's height (x, y, z) [1]."""

# Motion range per tracker: (x, y, z) [m], (roll, pitch, yaw) [rad].
_RANGES: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "head": ((0.03, 0.03, 0.02), (0.1, 0.25, 0.5)),
    "left": ((0.12, 0.10, 0.12), (0.35, 0.35, 0.35)),
    "right": ((0.12, 0.10, 0.12), (0.35, 0.35, 0.35)),
    "waist": ((0.02, 0.02, 0.01), (0.03, 0.03, 0.25)),
}
_FREQ_RANGE_HZ = (0.05, 0.35)
_N_SINES = 3
MAX_CATCH_UP = 4
"""Most sample periods a late reader catches up on at once; beyond, samples are skipped."""

InputScript = Literal["demo", "calibrate_only", "none"]


@dataclass
class ScriptedSourceConfig:
    """Options of the scripted source (``[source.options]``)."""

    seed: int = 0
    """Seed of the motion (same seed, same motion)."""
    rate_hz: float = 90.0
    """Sample rate [Hz]."""
    operator_height_m: float = 1.75
    """Height of the simulated operator [m]."""
    heading_deg: float = 0.0
    """Direction the operator faces in the VR world, about z from +x [deg]."""
    origin_m: list[float] = field(default_factory=lambda: [0.0, 0.0])
    """Where the operator stands on the VR floor (x, y) [m]."""
    motion: bool = True
    """Move (False: hold the neutral pose)."""
    motion_scale: float = 1.0
    """Multiplies every motion range [1]."""
    motion_start_s: float = 1.0
    """Motion fades in from this time after open [s]."""
    ramp_s: float = 2.0
    """Duration of the fade-in [s]."""
    inputs: InputScript = "demo"
    """Input timeline: ``demo``, ``calibrate_only`` or ``none``."""

    def __post_init__(self) -> None:
        if self.rate_hz <= 0.0:
            raise ConfigError("rate_hz", f"must be > 0, got {self.rate_hz}")
        if not 0.5 <= self.operator_height_m <= 2.5:
            raise ConfigError(
                "operator_height_m", f"must be in [0.5, 2.5], got {self.operator_height_m}"
            )
        if len(self.origin_m) != 2:
            raise ConfigError("origin_m", f"expected [x, y], got {self.origin_m}")
        if self.ramp_s <= 0.0:
            raise ConfigError("ramp_s", f"must be > 0, got {self.ramp_s}")


@dataclass
class _Sines:
    amp: np.ndarray  # (6, N) [m or rad]
    freq_hz: np.ndarray  # (6, N)
    phase_rad: np.ndarray  # (6, N)

    def value(self, t_s: float) -> np.ndarray:
        return np.sum(
            self.amp * np.sin(2.0 * math.pi * self.freq_hz * t_s + self.phase_rad), axis=1
        )


def _smoothstep(u: float) -> float:
    u = min(1.0, max(0.0, u))
    return u * u * (3.0 - 2.0 * u)


def _window(t: float, start: float, length: float, period: float | None = None) -> bool:
    if period is not None:
        if t < start:
            return False
        t = start + (t - start) % period
    return start <= t < start + length


class ScriptedMotion:
    """The pure function ``t_s -> RawTrackerSample`` behind :class:`ScriptedSource`."""

    def __init__(self, config: ScriptedSourceConfig) -> None:
        self.config = config
        rng = np.random.default_rng(config.seed)
        self._sines: dict[str, _Sines] = {}
        for name in TRACKERS:
            pos_range, rot_range = _RANGES[name]
            ranges = np.array([*pos_range, *rot_range]) * config.motion_scale
            weights = rng.dirichlet(np.ones(_N_SINES), size=6)
            self._sines[name] = _Sines(
                amp=weights * ranges[:, None],
                freq_hz=rng.uniform(*_FREQ_RANGE_HZ, size=(6, _N_SINES)),
                phase_rad=rng.uniform(0.0, 2.0 * math.pi, size=(6, _N_SINES)),
            )
        self.R_world = rot_z(math.radians(config.heading_deg))
        self.origin = np.array([*config.origin_m, 0.0])

    def neutral_body(self) -> dict[str, np.ndarray]:
        """Neutral tracker positions in the operator's own frame (facing +x) [m]."""
        h = self.config.operator_height_m
        return {n: np.array(NEUTRAL_FRACTIONS[n]) * h for n in TRACKERS}

    def envelope(self, t_s: float) -> float:
        if not self.config.motion:
            return 0.0
        return _smoothstep((t_s - self.config.motion_start_s) / self.config.ramp_s)

    def poses_at(self, t_s: float) -> dict[TrackerName, Pose]:
        env = self.envelope(t_s)
        out: dict[TrackerName, Pose] = {}
        for name, p0 in self.neutral_body().items():
            d = self._sines[name].value(t_s) * env if env > 0.0 else np.zeros(6)
            p = self.origin + self.R_world @ (p0 + d[:3])
            R = self.R_world @ rpy_matrix(d[3], d[4], d[5])
            out[name] = rt_to_pose(p, R)
        return out

    def inputs_at(self, t_s: float) -> dict[str, ControllerInput]:
        script = self.config.inputs
        left = ControllerInput(side="left", layout="scripted")
        right = ControllerInput(side="right", layout="scripted")
        for c in (left, right):
            c.buttons = {
                "enable": False,
                "calibrate": False,
                "clutch": False,
                "select_head": False,
                "select_torso": False,
                "hand_lock": False,
            }
            c.axes = {"trigger": 0.0, "thumbstick_x": 0.0}
        if script == "none":
            return {"left": left, "right": right}
        left.buttons["calibrate"] = _window(t_s, 0.5, 0.2)
        enable = t_s >= 1.0
        left.buttons["enable"] = right.buttons["enable"] = enable
        if script == "demo":
            for c, start in ((left, 6.0), (right, 3.0)):
                if t_s >= start:
                    c.axes["trigger"] = 0.5 - 0.5 * math.cos(2.0 * math.pi * (t_s - start) / 6.0)
            right.axes["thumbstick_x"] = 1.0 if _window(t_s, 5.0, 0.25, 8.0) else 0.0
            left.axes["thumbstick_x"] = -1.0 if _window(t_s, 7.0, 0.25, 10.0) else 0.0
            right.buttons["clutch"] = _window(t_s, 14.0, 1.0, 20.0)
            right.buttons["hand_lock"] = _window(t_s, 22.0, 0.1, 30.0) or _window(
                t_s, 27.0, 0.1, 30.0
            )
        return {"left": left, "right": right}

    def sample_at(self, t_s: float, seq: int = 0, sensed_ns: int = 0) -> RawTrackerSample:
        return RawTrackerSample(
            sensed_ns=sensed_ns,
            poses=self.poses_at(t_s),
            controllers=self.inputs_at(t_s),
            seq=seq,
        )


class ScriptedSource(TrackerSource):
    """Emits :class:`ScriptedMotion` samples at ``rate_hz`` on the wall clock.

    A reader late by up to :data:`MAX_CATCH_UP` periods (sleep overshoot) gets the missed
    samples at once, so the average rate holds; later than that, samples are skipped rather
    than burst. Sample ``k`` is always the motion at ``k / rate_hz`` after open.
    """

    def __init__(self, config: ScriptedSourceConfig, clock: Clock = WALL_CLOCK) -> None:
        self._clock = clock
        self.config = config
        self.motion = ScriptedMotion(config)
        self._closed = threading.Event()
        self._lock = threading.Lock()
        self._t0: float | None = None
        self._next_seq = 0
        self._pose_overrides: dict[TrackerName, Pose | None] = {}
        self._input_overrides: dict[str, dict[str, Any]] = {}
        self.emitted = 0
        self.skipped = 0

    def open(self) -> None:
        self._closed.clear()
        self._t0 = self._clock.now_s()
        self._next_seq = 0

    def close(self) -> None:
        self._closed.set()

    def override(
        self,
        poses: dict[TrackerName, Pose | None] | None = None,
        buttons: dict[str, dict[str, bool]] | None = None,
        axes: dict[str, dict[str, float]] | None = None,
    ) -> None:
        """Replace generated values from the next sample on, until :meth:`clear_overrides`.

        Args:
            poses: tracker -> pose in the VR world frame, or None to make it untracked.
            buttons: side -> button name -> pressed.
            axes: side -> axis name -> value.
        """
        with self._lock:
            if poses:
                self._pose_overrides.update(poses)
            for side, values in (buttons or {}).items():
                self._input_overrides.setdefault(side, {}).setdefault("buttons", {}).update(values)
            for side, values in (axes or {}).items():
                self._input_overrides.setdefault(side, {}).setdefault("axes", {}).update(values)

    def clear_overrides(self) -> None:
        with self._lock:
            self._pose_overrides.clear()
            self._input_overrides.clear()

    def read(self, timeout_s: float) -> RawTrackerSample | None:
        if self._t0 is None:
            raise RuntimeError("ScriptedSource.read() before open()")
        period = 1.0 / self.config.rate_hz
        now = self._clock.now_s()
        due = self._t0 + self._next_seq * period
        if due > now:
            if due - now > timeout_s:
                self._clock.wait(self._closed, timeout_s)
                return None
            if self._clock.wait(self._closed, due - now):
                return None
        elif self._closed.is_set():
            return None
        current = int((self._clock.now_s() - self._t0) / period)
        if current - self._next_seq > MAX_CATCH_UP:
            self.skipped += current - self._next_seq
            self._next_seq = current
        seq = self._next_seq
        self._next_seq += 1
        sample = self.motion.sample_at(seq * period, seq=seq)
        # A runtime's sample is sensed when its poses exist: making up the script's poses is
        # this source's sensor, not the pipeline the latency figures measure.
        sample.sensed_ns = now_ns()
        self._apply_overrides(sample)
        self.emitted += 1
        return sample

    def _apply_overrides(self, sample: RawTrackerSample) -> None:
        with self._lock:
            for name, pose in self._pose_overrides.items():
                if pose is None:
                    sample.poses.pop(name, None)
                else:
                    sample.poses[name] = Pose(list(pose.position_m), list(pose.orientation_xyzw))
            for side, values in self._input_overrides.items():
                c = sample.controllers.setdefault(side, ControllerInput(side=side))  # type: ignore[arg-type]
                c.buttons.update(values.get("buttons", {}))
                c.axes.update(values.get("axes", {}))

    def status(self) -> dict[str, Any]:
        return {"emitted": self.emitted, "skipped": self.skipped, "rate_hz": self.config.rate_hz}


@register_source("scripted", ScriptedSourceConfig)
def _make(config: ScriptedSourceConfig) -> TrackerSource:
    return ScriptedSource(config)
