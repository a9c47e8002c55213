"""The gateway's typed configuration (``gateway.toml``; every key documented there)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from astro_teleop.common.config import ConfigError
from astro_teleop.common.runtime import ServiceBase
from astro_teleop.services.tracker_gateway.input_mapping import JOINT_SETS
from astro_teleop.services.tracker_gateway.sources import KNOWN_SOURCES


@dataclass
class SourceConfig:
    """Which tracker source runs (``[source]``) and its options (``[source.options]``)."""

    type: str = "scripted"
    """One of ``scripted``, ``replay``, ``webxr``, ``openxr``."""
    options: dict[str, Any] = field(default_factory=dict)
    """Options of that source (checked against its own config dataclass)."""
    read_timeout_s: float = 0.1
    """Longest wait for one sample; bounds the shutdown delay [s]."""

    def __post_init__(self) -> None:
        if self.type not in KNOWN_SOURCES:
            raise ConfigError(
                "type",
                f"unknown tracker source {self.type!r}; valid choices: {', '.join(KNOWN_SOURCES)}",
            )
        if not 0.0 < self.read_timeout_s <= 1.0:
            raise ConfigError("read_timeout_s", f"must be in (0, 1], got {self.read_timeout_s}")


@dataclass
class InputConfig:
    """Controller input mapping (``[input]``)."""

    layout: str = ""
    """Layout of ``layouts_file`` to use; "" = the layout each controller reports."""
    layouts_file: str = ""
    """Layouts table (TOML); "" = the shipped ``layouts.toml``."""
    debounce_s: float = 0.03
    """Lock-out time after an accepted button change [s] (deadman release is never delayed)."""
    selected_sets: list[str] = field(default_factory=lambda: list(JOINT_SETS))
    """Joint sets the trackers command at start (``select_<set>`` toggles them)."""
    grasp_types: list[str] = field(default_factory=list)
    """Grasp types to cycle through; empty = the robot config's ``grasp_types``."""

    def __post_init__(self) -> None:
        for i, s in enumerate(self.selected_sets):
            if s not in JOINT_SETS:
                raise ConfigError(
                    f"selected_sets[{i}]",
                    f"unknown joint set {s!r}; valid choices: {', '.join(JOINT_SETS)}",
                )
        if not 0.0 <= self.debounce_s <= 0.5:
            raise ConfigError("debounce_s", f"must be in [0, 0.5], got {self.debounce_s}")


@dataclass
class CalibrationConfig:
    """Calibration (``[calibration]``)."""

    file: str = ""
    """Where calibrations are stored and reloaded.

    "" = ``~/.astro-teleop/calibration-<robot>.json``."""
    load_on_start: bool = True
    """Reload the stored calibration at start (the frames say ``calibrated`` at once)."""
    save: bool = True
    """Store every new calibration."""
    use_robot_model: bool = True
    """FK of the robot model (needs Pinocchio); False = the built-in Astro numbers (Astro
    only)."""
    robot_config: str | None = None
    """Removed: the robot is the top-level ``robot_config`` (a ConfigError names it)."""
    base_height_m: float | None = None
    """Removed: the robot TOML's ``teleop.base_height_m`` (a ConfigError names it)."""

    def __post_init__(self) -> None:
        if self.robot_config is not None:
            raise ConfigError(
                "robot_config",
                "moved: set the top-level robot_config (next to [network] robot_id), the one "
                "robot key of every service; delete calibration.robot_config",
            )
        if self.base_height_m is not None:
            raise ConfigError(
                "base_height_m",
                "moved to the robot TOML: [teleop] base_height_m (see docs/ik.md); delete "
                "calibration.base_height_m",
            )


@dataclass
class ScalingConfig:
    """Motion scaling per joint set: the factor on displacements from the neutral [1]."""

    left_arm: float = 1.0
    right_arm: float = 1.0
    head: float = 1.0
    torso: float = 1.0

    def __post_init__(self) -> None:
        for name in JOINT_SETS:
            v = getattr(self, name)
            if not 0.0 < v <= 5.0:
                raise ConfigError(name, f"must be in (0, 5], got {v}")


@dataclass
class WorkspaceConfig:
    """Whether the hand targets are clamped into the robot's workspace boxes (the robot TOML's
    ``[teleop.workspace]``)."""

    enabled: bool = True
    left: Any = None
    """Removed: the robot TOML's ``teleop.workspace.left`` (a ConfigError names it)."""
    right: Any = None
    """Removed: the robot TOML's ``teleop.workspace.right`` (a ConfigError names it)."""

    def __post_init__(self) -> None:
        for side in ("left", "right"):
            if getattr(self, side) is not None:
                raise ConfigError(
                    side,
                    f"moved to the robot TOML: [teleop.workspace] {side} = {{min_m, max_m}} "
                    f"(see docs/ik.md); delete workspace.{side}",
                )


@dataclass
class GatewayConfig(ServiceBase):
    """The tracker gateway."""

    robot_config: str = ""
    """Robot TOML path or built-in robot name; "" = the built-in robot named
    ``[network] robot_id`` (else Astro). Its tracker frames, neutral posture, grasp types,
    base height and workspace boxes are what the operator is mapped onto."""
    source: SourceConfig = field(default_factory=SourceConfig)
    input: InputConfig = field(default_factory=InputConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    scaling: ScalingConfig = field(default_factory=ScalingConfig)
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    diagnostics_hz: float = 2.0
    """Diagnostics rate [Hz]."""
    record: str = ""
    """Record every raw sample to this file ("" = off); ``--record FILE``."""

    def __post_init__(self) -> None:
        if not 0.1 <= self.diagnostics_hz <= 50.0:
            raise ConfigError("diagnostics_hz", f"must be in [0.1, 50], got {self.diagnostics_hz}")
