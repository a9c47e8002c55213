"""The gateway's typed configuration (``gateway.toml``; every key documented there)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, Literal

from astro_teleop.common.config import ConfigError, require_positive
from astro_teleop.common.realtime import RealtimeConfig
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


ViewName = Literal["third_person", "first_person"]
VIEWS: tuple[ViewName, ...] = ("third_person", "first_person")
"""The views ``cycle_view`` steps through, in order."""
_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")


@dataclass
class HeadsetViewConfig:
    """``[headset_view]``: the robot drawn in the operator's headset (WebXR page).

    Attributes:
        enabled: relay the robot and the cameras to the page (sources with a display only).
        geometry: ``visual``, ``collision``, or ``auto``: the visual geometry unless its
            meshes have more than ``max_triangles`` triangles, then the collision geometry.
        max_triangles: triangle budget of ``auto`` (a headset browser draws it twice per
            frame, once per copy) [count].
        solid_rgb: colour of the measured robot; empty: the URDF materials [0..255].
        ghost_rgb: colour of the IK ghost [0..255].
        ghost_opacity: opacity of the ghost [0..1].
        highlight_rgb: colour of the ghost's geometries near contact [0..255].
        near_contact_m: IK pairs closer than this are highlighted [m].
        sphere_subdivisions: icosphere subdivisions of the unit sphere (1: 80, 2: 320
            triangles; each sphere is drawn up to three times a frame: solid, ghost, near).
        cylinder_sections: facets around the unit cylinder [count].
        default_rate_hz: robot updates per second until the page reports its frame rate [Hz].
        max_rate_hz: cap on the rate the page may ask for [Hz].
        cameras: camera names relayed (key ``<root>/camera/<name>``); the first is the panel
            in third person and the background in first person.
        camera_rate_hz: at most this many images per second per camera [Hz].
        camera_hfov_deg: the camera's horizontal field of view, which sizes the first-person
            background [deg].
        initial_view: the view the page starts in.
        third_person_distance_m: the robot stands this far in front of the operator [m].
        third_person_scale: its drawn size in third person (1: life size) [1].
        third_person_yaw_deg: its heading relative to the operator's (180: facing them) [deg].
        hide_near_eye_m: in first person, shapes whose centre is closer than this to the
            eye are not drawn (the inside of the robot's own head) [m].
    """

    enabled: bool = True
    geometry: Literal["auto", "visual", "collision"] = "auto"
    max_triangles: int = 30_000
    solid_rgb: list[int] = field(default_factory=list)
    ghost_rgb: list[int] = field(default_factory=lambda: [0, 120, 255])
    ghost_opacity: float = 0.45
    highlight_rgb: list[int] = field(default_factory=lambda: [255, 60, 0])
    near_contact_m: float = 0.03
    sphere_subdivisions: int = 1
    cylinder_sections: int = 12
    default_rate_hz: float = 72.0
    max_rate_hz: float = 120.0
    cameras: list[str] = field(default_factory=lambda: ["head"])
    camera_rate_hz: float = 30.0
    camera_hfov_deg: float = 90.0
    initial_view: ViewName = "third_person"
    third_person_distance_m: float = 1.6
    third_person_scale: float = 1.0
    third_person_yaw_deg: float = 180.0
    hide_near_eye_m: float = 0.15

    def __post_init__(self) -> None:
        for name in ("solid_rgb", "ghost_rgb", "highlight_rgb"):
            rgb = getattr(self, name)
            if name == "solid_rgb" and not rgb:
                continue
            if len(rgb) != 3 or any(not 0 <= c <= 255 for c in rgb):
                raise ConfigError(name, f"expected 3 integers within 0..255, got {rgb}")
        if not 0.0 <= self.ghost_opacity <= 1.0:
            raise ConfigError("ghost_opacity", f"must be within 0..1, got {self.ghost_opacity}")
        require_positive(
            self,
            (
                "max_triangles",
                "default_rate_hz",
                "max_rate_hz",
                "camera_rate_hz",
                "third_person_distance_m",
                "third_person_scale",
            ),
        )
        if self.default_rate_hz > self.max_rate_hz:
            raise ConfigError("default_rate_hz", f"must be <= max_rate_hz ({self.max_rate_hz})")
        if not 0 <= self.sphere_subdivisions <= 3:
            raise ConfigError("sphere_subdivisions", "must be within 0..3")
        if not 3 <= self.cylinder_sections <= 64:
            raise ConfigError("cylinder_sections", "must be within 3..64")
        if not 10.0 <= self.camera_hfov_deg <= 170.0:
            raise ConfigError("camera_hfov_deg", "must be within 10..170 [deg]")
        if self.near_contact_m < 0 or self.hide_near_eye_m < 0:
            raise ConfigError("near_contact_m", "near_contact_m and hide_near_eye_m must be >= 0")
        for i, name in enumerate(self.cameras):
            if not _NAME.match(name):
                raise ConfigError(
                    f"cameras[{i}]", f"{name!r}: use letters, digits, '_' or '-' (a key segment)"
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
    headset_view: HeadsetViewConfig = field(default_factory=HeadsetViewConfig)
    """The robot, the IK ghost and the cameras drawn in the headset (WebXR source only)."""
    diagnostics_hz: float = 2.0
    """Diagnostics rate [Hz]."""
    record: str = ""
    """Record every raw sample to this file ("" = off); ``--record FILE``."""
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    """What the sample loop asks of Linux (CPU affinity, SCHED_FIFO, gc.freeze;
    :mod:`astro_teleop.common.realtime`)."""

    def __post_init__(self) -> None:
        if not 0.1 <= self.diagnostics_hz <= 50.0:
            raise ConfigError("diagnostics_hz", f"must be in [0.1, 50], got {self.diagnostics_hz}")
