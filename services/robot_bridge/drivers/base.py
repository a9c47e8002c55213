"""The one interface every robot driver implements (simulated Astro, Astro hardware, ...).

A driver moves the robot's actuated joints to position setpoints and reports the measured
state. Setpoints and states are in the order of the *active* joints (``RobotSpec.joint_names``,
the joints of ``joint_command`` and ``joint_state``); a robot whose config locks joints
(``joints.locked``) has more joints than that: the driver maps every setpoint onto the full
hardware vector with ``spec.to_hardware`` (locked joints at ``spec.locked_positions``, velocity
0) and every measured hardware state back with ``spec.from_hardware``.

The bridge owns safety (validation, watchdog, rate limiting): a driver receives
setpoints that are already within position, velocity and acceleration limits, and it must
additionally bring the robot to rest and hold on :meth:`RobotDriver.hold`.

Cameras: a driver may also have cameras (:meth:`RobotDriver.camera_names`,
:meth:`RobotDriver.capture`); the bridge's camera thread captures from them at its own rate,
draws the capture stamp into the image, encodes it and publishes it
(:mod:`astro_teleop.services.robot_bridge.camera`), never in the control loop.

Drivers are chosen by name from :data:`DRIVERS`, each with its own typed config dataclass
(the ``[driver.options]`` table), never by ``if/elif`` on names::

    @register_driver("sim_astro", SimAstroConfig)
    class SimAstro(RobotDriver): ...
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import numpy as np

from astro_teleop.common.config import ConfigError, from_mapping
from astro_teleop.common.messages import GraspIntent, GraspState
from astro_teleop.services.robot_bridge.spec import RobotSpec


class DriverError(RuntimeError):
    """A driver cannot do what was asked (not connected, communication lost, fault)."""


class DriverUnavailableError(DriverError):
    """A driver cannot connect here; the message says what is missing and what to configure."""


@dataclass
class DriverState:
    """Measured robot state.

    Attributes:
        q: joint positions [rad], active-joint (``RobotSpec.joint_names``) order.
        qd: joint velocities [rad/s].
        grasps: measured state of each hand.
        stamp_ns: when it was sensed [ns since the UNIX epoch].
    """

    q: np.ndarray
    qd: np.ndarray
    grasps: list[GraspState] = field(default_factory=list)
    stamp_ns: int = 0


@dataclass
class DriverCommand:
    """One setpoint for the driver.

    Attributes:
        q: position setpoint [rad], active-joint order, within limits.
        qd: velocity of the setpoint trajectory [rad/s], within limits.
        grasps: grasp targets per hand; None keeps the current grasp targets.
        stamp_ns: the time the setpoint is for, the bridge's tick time [ns since the UNIX
            epoch]: consecutive setpoints are samples ``q(t), qd(t)`` of one reference
            trajectory, so a driver that interpolates should use these times (0: now).
    """

    q: np.ndarray
    qd: np.ndarray
    grasps: list[GraspIntent] | None = None
    stamp_ns: int = 0


@dataclass
class CameraImage:
    """One image of a robot camera, as captured.

    Attributes:
        rgb: pixels ``(H, W, 3)`` uint8, row 0 at the top, writable (the bridge draws the
            capture stamp into it).
        stamp_ns: when it was captured (the exposure, or the state a simulator rendered)
            [ns since the UNIX epoch].
    """

    rgb: np.ndarray
    stamp_ns: int


class RobotDriver(abc.ABC):
    """A connection to one robot. Used as a context manager: ``with driver: ...``.

    Subclasses take ``(config, spec)``: their registered config dataclass and the robot spec.
    """

    name: ClassVar[str] = ""

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the connection; raise :class:`DriverUnavailableError` saying what is missing."""

    @property
    @abc.abstractmethod
    def is_connected(self) -> bool:
        """True between a successful :meth:`connect` and :meth:`disconnect`."""

    @abc.abstractmethod
    def read_state(self) -> DriverState:
        """The latest measured state; raise :class:`DriverError` if it cannot be read."""

    @abc.abstractmethod
    def send_command(self, command: DriverCommand) -> None:
        """Send one setpoint (non-blocking); raise :class:`DriverError` if it cannot."""

    @abc.abstractmethod
    def hold(self) -> None:
        """Stop following setpoints: come to rest within the robot's limits and hold there.

        Grasps keep their current closure. The next :meth:`send_command` resumes following.
        """

    @abc.abstractmethod
    def disconnect(self) -> None:
        """Hold and release the connection; idempotent."""

    def status(self) -> dict[str, float]:
        """Driver-specific readings for diagnostics (latency, temperatures, ...)."""
        return {}

    def camera_names(self) -> tuple[str, ...]:
        """The cameras :meth:`capture` can read (``head``, ...); none by default."""
        return ()

    def capture(self, camera: str, width_px: int, height_px: int) -> CameraImage:
        """One image of ``camera``, at ``width_px`` x ``height_px`` if the camera can (the
        bridge resizes any other size).

        Called from the bridge's camera thread, never from its control loop: it may take tens
        of milliseconds, but must not hold anything :meth:`read_state` or
        :meth:`send_command` wait for while it renders, decodes or copies pixels. A hardware
        driver returns the camera's latest frame (each frame once: block until a new one
        arrives, for at most about one frame period) with its exposure time on the wall clock.

        Raises:
            DriverError: no such camera, or it cannot deliver a frame now.
        """
        raise DriverError(
            f"driver {self.name} has no camera {camera!r} "
            f"(its cameras: {', '.join(self.camera_names()) or 'none'})"
        )

    def __enter__(self) -> RobotDriver:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()


D = TypeVar("D", bound=type[RobotDriver])


@dataclass(frozen=True)
class DriverEntry:
    """A registered driver: its options dataclass and its class."""

    config_cls: type
    driver_cls: Callable[[Any, RobotSpec], RobotDriver]


DRIVERS: dict[str, DriverEntry] = {}
"""Driver name -> its options dataclass and class."""


def register_driver(name: str, config_cls: type) -> Callable[[D], D]:
    """Class decorator: register a :class:`RobotDriver` under ``name`` with its config class."""

    def deco(cls: D) -> D:
        if name in DRIVERS:
            raise ValueError(f"robot driver {name!r} registered twice")
        cls.name = name
        DRIVERS[name] = DriverEntry(config_cls, cls)
        return cls

    return deco


def driver_entry(name: str, key: str = "driver.type") -> DriverEntry:
    """The registered driver ``name``; ConfigError naming ``key`` and the valid choices."""
    entry = DRIVERS.get(name)
    if entry is None:
        valid = ", ".join(repr(n) for n in sorted(DRIVERS))
        raise ConfigError(key, f"unknown driver {name!r}; registered drivers: {valid}")
    return entry


def parse_driver_options(name: str, options: Mapping[str, Any], prefix: str) -> Any:
    """Build driver ``name``'s typed config from an options table (errors name ``prefix.key``)."""
    return from_mapping(driver_entry(name).config_cls, options, prefix)


def make_driver(name: str, config: Any, spec: RobotSpec) -> RobotDriver:
    """Instantiate driver ``name`` with its typed ``config`` for the robot ``spec``."""
    return driver_entry(name).driver_cls(config, spec)
