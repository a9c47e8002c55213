"""Typed configuration of `astro-teleop record` (record.toml) and `replay` (replay.toml)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from astro_teleop.common.config import ConfigError, require_positive
from astro_teleop.common.runtime import ServiceBase
from astro_teleop.common.zenoh_session import ZenohConfig

Compression = Literal["zstd", "lz4", "none"]


@dataclass
class RotationConfig:
    """When the recorder closes a file and opens the next one (0 turns a rule off).

    Attributes:
        max_size_mb: a file reaching this size is finalised and the next one opened [MB, 1e6 B].
        max_duration_s: a file this old is finalised and the next one opened [s].
    """

    max_size_mb: float = 0.0
    max_duration_s: float = 0.0

    def __post_init__(self) -> None:
        require_positive(self, ("max_size_mb", "max_duration_s"), allow_zero=True)


@dataclass
class FoxgloveConfig:
    """Extra channels, JSON with a JSON Schema, that Foxglove shows without plugins.

    Attributes:
        enabled: write them (``/foxglove/...`` topics) beside the raw channels.
        joint_state_rate_hz: joint positions/velocities are written at most this often
            (the raw ``joint_state`` channel keeps every message) [Hz].
        transforms_rate_hz: ``foxglove.FrameTransforms`` of every link, measured and of the
            IK's solution, at most this often (forward kinematics of the recorded robot;
            0: none) [Hz].
    """

    enabled: bool = True
    joint_state_rate_hz: float = 100.0
    transforms_rate_hz: float = 30.0

    def __post_init__(self) -> None:
        require_positive(self, ("joint_state_rate_hz",))
        require_positive(self, ("transforms_rate_hz",), allow_zero=True)


@dataclass
class RecorderConfig(ServiceBase):
    """The recorder service.

    Attributes:
        output: the first file's path (``.mcap``); later files after rotation get ``_001``,
            ``_002``... before the suffix. Empty: ``recordings/<robot>-<UTC time>.mcap``.
        robot_config: robot config TOML attached to the file with its URDF (empty: the
            built-in config named like the robot id, else Astro's).
        calibration_file: the gateway's calibration file stored as metadata (empty: the
            gateway's default, ``~/.astro-teleop/calibration-<robot>.json`` with ``<robot>``
            the robot config's ``name``, on this machine).
        compression: chunk compression.
        chunk_size_kb: a chunk is written when it holds this much [kB, 1000 B].
        chunk_duration_ms: ... or when its first message is this old, so a killed recorder
            loses at most about this much [ms].
        queue_size: messages the writer thread may fall behind by; beyond, new ones are
            dropped and counted (``dropped_queue_full``) [count].
        queue_max_mb: ... and bytes it may hold [MB, 1e6 B] (memory stays bounded under a
            flood of large messages).
        diagnostics_rate_hz: rate of ``recorder/diagnostics`` [Hz].
        niceness: added to the process's nice value at start (0..19): on a machine shared
            with the control loop the recorder yields the CPU to it, and its queue absorbs
            the delay [1].
        rotation: the ``[rotation]`` table.
        foxglove: the ``[foxglove]`` table.
        zenoh: as every service's, except that Zenoh's ingress rate limit is off by default
            (``ingress_max_rate_hz = {}``): it drops the second of two messages that arrive
            closer than ``1 / rate`` (a burst after a stall), and a recording keeps what the
            network carried; the bounded queue keeps memory bounded instead.
    """

    zenoh: ZenohConfig = field(default_factory=lambda: ZenohConfig(ingress_max_rate_hz={}))

    output: str = ""
    robot_config: str = ""
    calibration_file: str = ""
    compression: Compression = "zstd"
    chunk_size_kb: float = 1024.0
    chunk_duration_ms: float = 1000.0
    queue_size: int = 20_000
    queue_max_mb: float = 256.0
    diagnostics_rate_hz: float = 2.0
    niceness: int = 10
    rotation: RotationConfig = field(default_factory=RotationConfig)
    foxglove: FoxgloveConfig = field(default_factory=FoxgloveConfig)

    def __post_init__(self) -> None:
        require_positive(
            self, ("chunk_size_kb", "chunk_duration_ms", "diagnostics_rate_hz", "queue_max_mb")
        )
        if not 0 <= self.niceness <= 19:
            raise ConfigError("niceness", f"must be within 0..19, got {self.niceness}")
        if self.queue_size < 1:
            raise ConfigError("queue_size", f"must be >= 1, got {self.queue_size}")


@dataclass
class ReplayConfig(ServiceBase):
    """The replay command.

    Attributes:
        simulated_drivers: bridge drivers known to be simulators; a bridge that names any
            other driver (``astro_hardware``...) counts as real hardware.
        hardware_check_s: before publishing commands, listen this long for the bridges'
            diagnostics (they name their driver while following) [s].
        diagnostics_rate_hz: rate of ``replay/diagnostics`` [Hz].
    """

    simulated_drivers: list[str] = field(default_factory=lambda: ["sim_astro"])
    hardware_check_s: float = 1.5
    diagnostics_rate_hz: float = 2.0

    def __post_init__(self) -> None:
        require_positive(self, ("hardware_check_s", "diagnostics_rate_hz"))
