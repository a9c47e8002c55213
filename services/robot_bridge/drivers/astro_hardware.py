"""The place for the real Astro driver (Apptronik's SDK over the robot's network).

This module is deliberately **not** a simulation: there is no Apptronik SDK and no robot on
the machines this project is developed and tested on, so :meth:`AstroHardware.connect` raises
:class:`DriverUnavailableError` explaining what is missing and what to configure. Everything above
the driver (validation, watchdog, rate limiting, Zenoh) is the same for the simulator and the
hardware, so wiring the SDK in means implementing the five methods here:

- ``connect``: open the SDK session to ``address`` within ``connect_timeout_ms``, check the
  robot reports the joint names of the robot config, switch to position (or impedance) mode.
- ``read_state``: the latest measured joint positions/velocities and hand states, mapped to
  the robot config's active joints (``spec.from_hardware`` of the vector in
  ``spec.hardware_joint_names`` order), stamped with the SDK's sensing time on the wall clock.
- ``send_command``: stream the setpoint (position + velocity feed-forward, already rate
  limited by the bridge) as the full hardware vector: ``spec.to_hardware(q)`` holds the
  locked joints at their locked positions, ``spec.to_hardware(qd, locked_value=0.0)``; must
  not block the bridge's loop.
- ``hold``: the controller's own hold/brake mode (decelerate and hold position).
- ``disconnect``: hold, then release the SDK session.

Cameras plug in through two more methods (:class:`~.base.RobotDriver`), which the bridge's
camera thread calls, never its control loop:

- ``camera_names``: the robot's cameras as the bridge's ``[camera] name`` will call them
  (``head``, and e.g. ``left_wrist``), each published on ``camera/<name>``. None today: the
  bridge warns that ``[camera]`` has no camera to read and runs without one.
- ``capture(camera, width_px, height_px)``: the camera's newest frame, each frame once (wait
  at most about one frame period for the next), decoded to RGB ``(H, W, 3)`` uint8 (an SDK
  that delivers JPEG or H.264 decodes here; the bridge re-encodes after drawing the stamp),
  stamped with the *exposure* time converted to the wall clock (not the arrival time: the
  glass-to-glass figure starts there). Another size than asked is fine (the bridge resizes).
  Keep the SDK's image stream on its own thread or callback so that ``capture`` only copies
  the latest frame and never holds what ``read_state``/``send_command`` need.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from typing import Literal

from astro_teleop.common.config import ConfigError
from astro_teleop.services.robot_bridge.drivers.base import (
    CameraImage,
    DriverCommand,
    DriverError,
    DriverState,
    DriverUnavailableError,
    RobotDriver,
    register_driver,
)
from astro_teleop.services.robot_bridge.spec import RobotSpec


@dataclass
class AstroHardwareConfig:
    """Options of the Astro hardware driver (``[driver.options]`` with ``type = "astro_hardware"``).

    Attributes:
        address: the robot controller's address on the robot network (host or IP; no default,
            ask the robot's network setup).
        port: the controller's SDK port (0: the SDK's default).
        sdk_module: Python module name of Apptronik's SDK, once installed.
        control_mode: joint control mode requested from the controller.
        connect_timeout_ms: how long to wait for the controller [ms].
    """

    address: str = ""
    port: int = 0
    sdk_module: str = ""
    control_mode: Literal["position", "impedance"] = "position"
    connect_timeout_ms: int = 2000

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ConfigError("port", f"must be in 0..65535, got {self.port}")
        if self.connect_timeout_ms <= 0:
            raise ConfigError("connect_timeout_ms", "must be > 0")


@register_driver("astro_hardware", AstroHardwareConfig)
class AstroHardware(RobotDriver):
    """The real Astro. Not available here: :meth:`connect` says what is missing."""

    def __init__(self, config: AstroHardwareConfig, spec: RobotSpec) -> None:
        self.config = config
        self.spec = spec

    def connect(self) -> None:
        cfg = self.config
        missing = []
        if not cfg.sdk_module:
            missing.append(
                "Apptronik's Astro SDK is not configured: install it from Apptronik and set "
                '[driver.options] sdk_module = "<its Python module>"'
            )
        elif importlib.util.find_spec(cfg.sdk_module) is None:
            missing.append(
                f"the SDK module {cfg.sdk_module!r} is not installed in this Python environment"
            )
        if not cfg.address:
            missing.append(
                "no robot controller address: set [driver.options] address (and port) to the "
                "Astro controller on the robot network"
            )
        if not missing:
            missing.append(
                "the SDK calls are not wired in yet: implement connect/read_state/"
                "send_command/hold/disconnect in services/robot_bridge/drivers/astro_hardware.py"
            )
        raise DriverUnavailableError(
            "Astro hardware driver cannot connect: "
            + "; ".join(missing)
            + '. To run without the robot, use [driver] type = "sim_astro" (the default).'
        )

    @property
    def is_connected(self) -> bool:
        return False

    def read_state(self) -> DriverState:
        raise DriverError("astro_hardware is not connected")

    def send_command(self, command: DriverCommand) -> None:
        raise DriverError("astro_hardware is not connected")

    def camera_names(self) -> tuple[str, ...]:
        """The robot's cameras, once the SDK's image streams are wired in (see the module
        doc); none until then."""
        return ()

    def capture(self, camera: str, width_px: int, height_px: int) -> CameraImage:
        """The newest frame of ``camera`` with its exposure stamp (see the module doc); not
        wired in: raises :class:`DriverError`."""
        raise DriverError(
            f"astro_hardware camera {camera!r}: the SDK's image streams are not wired in "
            "(services/robot_bridge/drivers/astro_hardware.py, capture())"
        )

    def hold(self) -> None:
        """Nothing to hold while not connected."""

    def disconnect(self) -> None:
        """Nothing to release while not connected."""
