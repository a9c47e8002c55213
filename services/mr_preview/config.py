"""Typed configuration of the mixed-reality preview (``astro-teleop preview --config ...``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from astro_teleop.common.config import ConfigError, require_positive
from astro_teleop.common.runtime import ServiceBase

TRACKER_NAMES = ("head", "left", "right", "waist")

EnvironmentMap = Literal[
    "none",
    "apartment",
    "city",
    "dawn",
    "forest",
    "lobby",
    "night",
    "park",
    "studio",
    "sunset",
    "warehouse",
]


@dataclass
class PreviewConfig(ServiceBase):
    """Preview settings.

    Attributes:
        host: address the viser web server binds to (``0.0.0.0`` to serve the LAN).
        port: viser web server port.
        robot_config: robot TOML path or built-in robot name ("": the built-in robot named
            ``[network] robot_id``, else Astro). The virtual trackers start at its tracker
            frames and the first-person camera rides on its ``teleop.first_person_frame``.
        render_rate_hz: scene updates pushed to the browsers at most this often [Hz] (1..60).
        near_contact_m: collision pairs of the IK preview closer than this are highlighted [m].
        ghost_opacity: opacity of the IK-solution ghost, 0 (invisible) .. 1 (opaque) [1].
        ghost_rgb: colour of the ghost [0..255 per channel].
        highlight_rgb: colour of collision shapes near contact [0..255 per channel].
        solid_rgb: colour of the measured robot; empty: the URDF materials [0..255 per channel].
        sphere_subdivisions: icosphere subdivisions of drawn spheres (0: 20 triangles,
            1: 80, 2: 320); keep low for software WebGL.
        cylinder_sections: facets around drawn cylinders [count].
        virtual_rate_hz: rate of ``TrackerFrame`` messages while virtual trackers are on [Hz].
        diagnostics_rate_hz: rate of ``preview/diagnostics`` messages [Hz].
        status_rate_hz: refresh rate of the status panel [Hz].
        stale_after_ms: a measured state or preview older than this is marked stale [ms].
        tracker_frames: removed: derived from the robot TOML's tasks (a ConfigError says so).
        first_person_frame: removed: the robot TOML's ``teleop.first_person_frame``.
        environment_map: image-based lighting of the page (``none``: plain lights; much faster
            first frame on software WebGL, ~6 s less on SwiftShader).
    """

    host: str = "127.0.0.1"
    port: int = 8080
    robot_config: str = ""
    render_rate_hz: float = 30.0
    near_contact_m: float = 0.03
    ghost_opacity: float = 0.45
    ghost_rgb: list[int] = field(default_factory=lambda: [0, 120, 255])
    highlight_rgb: list[int] = field(default_factory=lambda: [255, 60, 0])
    solid_rgb: list[int] = field(default_factory=list)
    sphere_subdivisions: int = 2
    cylinder_sections: int = 12
    virtual_rate_hz: float = 90.0
    diagnostics_rate_hz: float = 2.0
    status_rate_hz: float = 4.0
    stale_after_ms: float = 500.0
    tracker_frames: dict[str, str] | None = None
    first_person_frame: str | None = None
    environment_map: EnvironmentMap = "warehouse"

    def __post_init__(self) -> None:
        if not 1 <= self.port <= 65535:
            raise ConfigError("port", f"must be within 1..65535, got {self.port}")
        if not 1.0 <= self.render_rate_hz <= 60.0:
            raise ConfigError(
                "render_rate_hz", f"must be within 1..60 Hz, got {self.render_rate_hz}"
            )
        require_positive(
            self, ("virtual_rate_hz", "diagnostics_rate_hz", "status_rate_hz", "stale_after_ms")
        )
        if self.near_contact_m < 0:
            raise ConfigError("near_contact_m", f"must be >= 0, got {self.near_contact_m}")
        if not 0.0 <= self.ghost_opacity <= 1.0:
            raise ConfigError("ghost_opacity", f"must be within 0..1, got {self.ghost_opacity}")
        for name in ("ghost_rgb", "highlight_rgb", "solid_rgb"):
            rgb = getattr(self, name)
            if name == "solid_rgb" and not rgb:
                continue
            if len(rgb) != 3 or any(not 0 <= c <= 255 for c in rgb):
                raise ConfigError(name, f"expected 3 integers within 0..255, got {rgb}")
        if not 0 <= self.sphere_subdivisions <= 3:
            raise ConfigError("sphere_subdivisions", "must be within 0..3")
        if not 3 <= self.cylinder_sections <= 64:
            raise ConfigError("cylinder_sections", "must be within 3..64")
        if self.tracker_frames is not None:
            raise ConfigError(
                "tracker_frames",
                "removed: each virtual tracker starts at its frame in the robot TOML (the frame "
                "of the first task it drives, tasks.<name>.tracker; see docs/ik.md); delete it",
            )
        if self.first_person_frame is not None:
            raise ConfigError(
                "first_person_frame",
                "moved to the robot TOML: [teleop] first_person_frame (see docs/ik.md); "
                "delete it here",
            )
