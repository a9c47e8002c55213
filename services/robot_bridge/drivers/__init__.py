"""Robot drivers, registered by name (importing this package registers the built-in ones)."""

from astro_teleop.services.robot_bridge.drivers import astro_hardware, sim_astro
from astro_teleop.services.robot_bridge.drivers.base import (
    DRIVERS,
    CameraImage,
    DriverCommand,
    DriverError,
    DriverState,
    DriverUnavailableError,
    RobotDriver,
    make_driver,
    parse_driver_options,
    register_driver,
)

__all__ = [
    "DRIVERS",
    "CameraImage",
    "DriverCommand",
    "DriverError",
    "DriverState",
    "DriverUnavailableError",
    "RobotDriver",
    "astro_hardware",
    "make_driver",
    "parse_driver_options",
    "register_driver",
    "sim_astro",
]
