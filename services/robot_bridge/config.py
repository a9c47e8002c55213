"""Typed configuration of the robot bridge (``bridge.toml``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from astro_teleop.common.config import ConfigError
from astro_teleop.common.frame_stamp import LAYOUT as STAMP_LAYOUT
from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import MAX_IMAGE_SIDE_PX
from astro_teleop.common.realtime import RealtimeConfig
from astro_teleop.common.runtime import ServiceBase
from astro_teleop.services.robot_bridge.drivers import parse_driver_options


@dataclass
class DriverConfig:
    """Which driver runs the robot, and its options.

    Attributes:
        type: a registered driver name (``sim_astro``, ``astro_hardware``).
        options: the driver's own options, checked against its config dataclass.
        parsed: the typed options (built from ``options``; not a TOML key).
    """

    type: str = "sim_astro"
    options: dict[str, Any] = field(default_factory=dict)
    parsed: Any = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.parsed = parse_driver_options(self.type, self.options, "options")


@dataclass
class CameraConfig:
    """The robot camera the bridge publishes (``[camera]``) on ``camera/<name>``.

    Attributes:
        enabled: publish it (the driver must have a camera ``name``; if it has none, the
            bridge warns and runs without).
        name: the driver's camera (the simulator's is ``head``) and the key's last segment.
        width_px / height_px: image size [px]; at least the capture stamp's patch
            (384 x 32 px, drawn in the top-left corner).
        rate_hz: capture rate [Hz]; the camera thread never delays the control loop, and a
            frame that takes longer skips the next slot rather than bursting.
        jpeg_quality: Pillow's JPEG quality, 1..95 (80: ~20-60 kB for 640 x 480).
        only_when_subscribed: capture and encode only while a subscriber matches the key
            (the operator's page, the preview, a recorder), as a hardware camera's stream
            would be paused: saves the CPU of the robot-side computer.
    """

    enabled: bool = True
    name: str = "head"
    width_px: int = 640
    height_px: int = 480
    rate_hz: float = 20.0
    jpeg_quality: int = 80
    only_when_subscribed: bool = True

    def __post_init__(self) -> None:
        try:
            Keys().camera(self.name)
        except ValueError as exc:
            raise ConfigError("name", str(exc)) from None
        for name, least in (
            ("width_px", STAMP_LAYOUT.x0 + STAMP_LAYOUT.width_px),
            ("height_px", STAMP_LAYOUT.y0 + STAMP_LAYOUT.height_px),
        ):
            v = getattr(self, name)
            if not least <= v <= MAX_IMAGE_SIDE_PX:
                raise ConfigError(
                    name,
                    f"must be in {least}..{MAX_IMAGE_SIDE_PX} px (the capture stamp needs "
                    f"{STAMP_LAYOUT.width_px} x {STAMP_LAYOUT.height_px} px), got {v}",
                )
        if not 0.0 < self.rate_hz <= 120.0:
            raise ConfigError("rate_hz", f"must be in (0, 120] Hz, got {self.rate_hz}")
        if not 1 <= self.jpeg_quality <= 95:
            raise ConfigError("jpeg_quality", f"must be in 1..95, got {self.jpeg_quality}")


@dataclass
class BridgeConfig(ServiceBase):
    """The robot bridge service.

    Attributes:
        robot_config: robot TOML path or built-in robot name ("": the built-in robot named
            ``[network] robot_id``, else Astro).
        rate_hz: control loop and ``joint_state`` publication rate [Hz].
        watchdog_timeout_ms: no valid joint command for this long -> brake to a hold [ms].
        max_command_age_ms: commands older than this at arrival are rejected as stale [ms].
        position_tolerance_rad: commands this far outside a position limit are still accepted
            (clipped to it) for numerical round-off; beyond, rejected [rad].
        grasp_timeout_ms: a grasp command older than this is not applied; hands keep their
            closure [ms].
        diagnostics_rate_hz: rate of the ``bridge/diagnostics`` message [Hz].
        collision_floor_m: the collision guard's floor [m]: a next reference whose smallest
            signed distance over the robot's checked pairs is below it is not sent; the bridge
            brakes to a hold and reports ``fault: collision_guard`` (see
            ``collision_guard.py``). 0 turns the guard off (logged as a warning). The
            reference may still come ``sum_j R_j v_j^2 / (2 a_j)`` closer while braking.
        collision_release_m: a tripped guard releases once the reference's clearance is back
            at this distance or more [m], > ``collision_floor_m``; until then the bridge
            follows only commands that do not decrease the clearance (pulling out).
        driver: the ``[driver]`` table.
        camera: the ``[camera]`` table.
        realtime: what the control loop asks of Linux (``[realtime]``: CPU affinity,
            SCHED_FIFO, gc.freeze; :mod:`astro_teleop.common.realtime`).
    """

    robot_config: str = ""
    rate_hz: float = 500.0
    watchdog_timeout_ms: float = 100.0
    max_command_age_ms: float = 50.0
    position_tolerance_rad: float = 1e-6
    grasp_timeout_ms: float = 500.0
    diagnostics_rate_hz: float = 2.0
    collision_floor_m: float = 0.005
    collision_release_m: float = 0.010
    driver: DriverConfig = field(default_factory=DriverConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)

    def __post_init__(self) -> None:
        for name in (
            "rate_hz",
            "watchdog_timeout_ms",
            "max_command_age_ms",
            "grasp_timeout_ms",
            "diagnostics_rate_hz",
        ):
            if not getattr(self, name) > 0:
                raise ConfigError(name, f"must be > 0, got {getattr(self, name)}")
        if not self.position_tolerance_rad >= 0:
            raise ConfigError("position_tolerance_rad", "must be >= 0")
        if not 0.0 <= self.collision_floor_m < float("inf"):
            raise ConfigError(
                "collision_floor_m", f"must be >= 0 (0: guard off), got {self.collision_floor_m}"
            )
        if self.collision_floor_m > 0.0 and not (
            self.collision_floor_m < self.collision_release_m < float("inf")
        ):
            raise ConfigError(
                "collision_release_m",
                f"must exceed collision_floor_m ({self.collision_floor_m} m), "
                f"got {self.collision_release_m}",
            )
        if self.watchdog_timeout_ms < 2000.0 / self.rate_hz:
            raise ConfigError(
                "watchdog_timeout_ms",
                f"{self.watchdog_timeout_ms} ms is shorter than two loop periods at "
                f"rate_hz = {self.rate_hz}",
            )
