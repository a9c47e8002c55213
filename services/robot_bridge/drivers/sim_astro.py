"""A simulated Astro: per-joint position servos with limits, command latency and hands.

Model, per joint, integrated over the real elapsed time between calls (sub-steps of at most
``max_substep_ms``, semi-implicit Euler):

- **Command latency**: a setpoint for time ``t`` (its ``stamp_ns``, at the latest when it is
  sent) reaches the servo at ``t + command_latency_ms`` (a delay line, like the robot's
  network and controller cycle).
- **Setpoint interpolation**: the servo's setpoint moves linearly from one setpoint to the
  next (the delay line knows the next one in advance), taking at most
  ``max_interpolation_ms``; with no next one yet it extrapolates ``q_k + v_k (t - t_k)`` for
  at most ``max_extrapolation_ms`` and then stays there (a stalled setpoint stream stops the
  robot).
- **Servo**: a critically damped position loop, natural frequency ``w = 2 pi bandwidth``:
  ``a = w^2 (x - q) - 2 w qd``, clipped to ``±motor_accel_limit_rad_s2``; ``qd`` clipped to
  the robot's ``v_max``; ``q`` stops hard at the position limits (a joint end stop).
  Its impulse response is non-negative with unit area, so it does not overshoot: a setpoint
  within limits, velocity and acceleration bounds gives a motion within the same bounds, with
  a lag of ``2 / w`` for ramps (~13 ms at 25 Hz).
- **Locked joints**: the simulation runs on the robot's full joint vector
  (``RobotSpec.hardware_joint_names``), as hardware would: commands are mapped onto it with
  :meth:`RobotSpec.to_hardware` (locked joints at their locked positions, with zero velocity
  and zero-width limits, so they never move) and the state is mapped back to the active joints
  with :meth:`RobotSpec.from_hardware`.
- **Camera** ``head``: a software rendering of what the robot's ``first_person_frame`` sees
  (its own arms, a floor, a table with a box: :mod:`.sim_camera`), at the configuration the
  simulation had at capture time, which is the image's stamp. Only with a spec made from a
  loaded robot model (it needs the geometry); rendered in a process of its own
  (:class:`~.sim_camera.RenderProcess`, started at the first capture), outside the
  simulation's lock and the bridge's GIL.
- **Hands**: closure moves towards the commanded closure at ``closure_rate_per_s``; a new grasp
  type is taken only once the hand is open (closure <= ``grasp_open_threshold``): the hand
  opens first, switches, then closes to the new target.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from astro_teleop.common.config import ConfigError, require_positive
from astro_teleop.common.messages import GraspIntent, GraspState, Side
from astro_teleop.services.robot_bridge.drivers.base import (
    CameraImage,
    DriverCommand,
    DriverError,
    DriverState,
    RobotDriver,
    register_driver,
)
from astro_teleop.services.robot_bridge.spec import RobotSpec

SIDES: tuple[Side, ...] = ("left", "right")
SIM_CAMERA = "head"
"""The simulated camera's name (on the robot's first-person frame)."""
MAX_SUBSTEPS = 200
"""Sub-steps per integration call; a longer gap uses longer sub-steps (stable up to w*h < 2)."""


@dataclass
class SimAstroConfig:
    """Options of the simulated Astro (``[driver.options]`` with ``type = "sim_astro"``).

    Attributes:
        command_latency_ms: delay from ``send_command`` to the servo acting on it [ms].
        servo_bandwidth_hz: natural frequency of each joint's position servo [Hz].
        motor_accel_limit_rad_s2: the motors' acceleration capability [rad/s^2] (the bridge's
            own limit is lower, so its setpoints are what bounds the motion).
        max_extrapolation_ms: how long a setpoint is extrapolated along its velocity [ms].
        max_interpolation_ms: longest time the servo's setpoint takes to move from one
            setpoint to the next (after a longer gap it waits, then moves in this time) [ms].
        max_substep_ms: longest integration sub-step [ms].
        closure_rate_per_s: hand closure rate [1/s] (0 -> 1 in ``1 / rate`` seconds).
        grasp_open_threshold: closure below which the grasp type may change [1].
        initial_position_rad: start position of named joints [rad]; others start at neutral.
        camera_fov_x_deg: the simulated head camera's horizontal field of view [deg].
        camera_pitch_down_deg: its mount's pitch below the first-person frame's x axis
            [deg] (positive: looks down, at the hands and the table).
    """

    command_latency_ms: float = 8.0
    servo_bandwidth_hz: float = 25.0
    motor_accel_limit_rad_s2: float = 40.0
    max_extrapolation_ms: float = 25.0
    max_interpolation_ms: float = 10.0
    max_substep_ms: float = 1.0
    closure_rate_per_s: float = 2.0
    grasp_open_threshold: float = 0.05
    initial_position_rad: dict[str, float] = field(default_factory=dict)
    camera_fov_x_deg: float = 90.0
    camera_pitch_down_deg: float = 30.0

    def __post_init__(self) -> None:
        require_positive(
            self,
            (
                "servo_bandwidth_hz",
                "motor_accel_limit_rad_s2",
                "max_substep_ms",
                "closure_rate_per_s",
            ),
        )
        require_positive(
            self,
            ("command_latency_ms", "max_extrapolation_ms", "max_interpolation_ms"),
            allow_zero=True,
        )
        if not 0.0 <= self.grasp_open_threshold < 1.0:
            raise ConfigError("grasp_open_threshold", "must be in [0, 1)")
        if not 10.0 < self.camera_fov_x_deg < 170.0:
            raise ConfigError(
                "camera_fov_x_deg", f"must be in (10, 170) deg, got {self.camera_fov_x_deg}"
            )
        if not -90.0 <= self.camera_pitch_down_deg <= 90.0:
            raise ConfigError(
                "camera_pitch_down_deg",
                f"must be in [-90, 90] deg, got {self.camera_pitch_down_deg}",
            )


@dataclass
class _Setpoint:
    effective_ns: int  # monotonic time the servo starts acting on it [ns]
    q: np.ndarray
    qd: np.ndarray


@register_driver("sim_astro", SimAstroConfig)
class SimAstro(RobotDriver):
    """The simulated Astro; thread-safe."""

    def __init__(self, config: SimAstroConfig, spec: RobotSpec) -> None:
        self.config = config
        self.spec = spec
        q0 = spec.q_neutral.copy()
        for joint, value in config.initial_position_rad.items():
            i = spec.index.get(joint)
            key = f"driver.options.initial_position_rad.{joint}"
            if i is None:
                raise ConfigError(
                    key, f"unknown joint; valid joints: {', '.join(spec.joint_names)}"
                )
            if not spec.q_lower[i] <= value <= spec.q_upper[i]:
                raise ConfigError(
                    key, f"{value} outside [{spec.q_lower[i]}, {spec.q_upper[i]}] rad"
                )
            q0[i] = value
        self._q0 = spec.to_hardware(q0)
        self._q_lower = spec.to_hardware(spec.q_lower)
        self._q_upper = spec.to_hardware(spec.q_upper)
        self._v_max = spec.to_hardware(spec.v_max, locked_value=0.0)
        self._lock = threading.Lock()
        self._connected = False
        self._w = 2.0 * math.pi * config.servo_bandwidth_hz
        self._latency_ns = int(config.command_latency_ms * 1e6)
        self._extrapolation_s = config.max_extrapolation_ms * 1e-3
        self._interpolation_ns = int(config.max_interpolation_ms * 1e6)
        self._substep_ns = max(1, int(config.max_substep_ms * 1e6))
        robot = spec.robot_model
        self._camera_robot = robot if hasattr(robot, "visual_model") else None
        self._renderers: dict[tuple[int, int], Any] = {}
        if self._camera_robot is not None:
            model = self._camera_robot.model
            idx_q = {model.names[j]: model.joints[j].idx_q for j in range(1, model.njoints)}
            self._camera_q_index = np.array([idx_q[n] for n in spec.joint_names], dtype=np.intp)
        self._reset_state()

    def _reset_state(self) -> None:
        # Integration runs on the monotonic clock; stamps convert it to the wall clock with
        # one offset, so a state's stamp is exactly the time it was integrated to.
        self._wall_offset_ns = time.time_ns() - time.monotonic_ns()
        self._q = self._q0.copy()
        self._qd = np.zeros(self.spec.n_hardware)
        self._t_ns = time.monotonic_ns()
        self._pending: deque[tuple[_Setpoint, list[GraspIntent] | None]] = deque()
        self._active = _Setpoint(self._t_ns, self._q.copy(), np.zeros(self.spec.n_hardware))
        default = self.spec.grasp_types[0]
        self._grasps = {s: GraspState(side=s, grasp_type=default, closure=0.0) for s in SIDES}
        self._grasp_targets = {s: GraspIntent(side=s, grasp_type=default) for s in SIDES}

    # ------------------------------------------------------------------ interface

    def connect(self) -> None:
        with self._lock:
            self._reset_state()
            self._connected = True

    @property
    def is_connected(self) -> bool:
        return self._connected

    def read_state(self) -> DriverState:
        with self._lock:
            self._require_connected()
            t = time.monotonic_ns()
            self._advance(t)
            return DriverState(
                q=self.spec.from_hardware(self._q),
                qd=self.spec.from_hardware(self._qd),
                grasps=[GraspState(g.side, g.grasp_type, g.closure) for g in self._grasps.values()],
                stamp_ns=t + self._wall_offset_ns,
            )

    def send_command(self, command: DriverCommand) -> None:
        q = np.asarray(command.q, dtype=float)
        qd = np.asarray(command.qd, dtype=float)
        if q.shape != (self.spec.n,) or qd.shape != (self.spec.n,):
            raise DriverError(f"setpoint of shape {q.shape}/{qd.shape}, expected ({self.spec.n},)")
        for g in command.grasps or []:
            if g.grasp_type not in self.spec.grasp_types:
                raise DriverError(
                    f"grasp type {g.grasp_type!r} not one of {list(self.spec.grasp_types)}"
                )
        with self._lock:
            self._require_connected()
            t = time.monotonic_ns()
            if command.stamp_ns > 0:
                t = min(t, command.stamp_ns - self._wall_offset_ns)
            effective = t + self._latency_ns
            last = self._pending[-1][0] if self._pending else self._active
            effective = max(effective, last.effective_ns + 1, self._t_ns + 1)
            if not self._pending:
                # The servo holds or extrapolates the active setpoint until the segment to the
                # new one starts, at most max_interpolation_ms before it takes effect.
                span = min(effective - last.effective_ns, self._interpolation_ns)
                start = max(self._t_ns, effective - span)
                self._active = _Setpoint(start, self._setpoint_at(start), self._active.qd.copy())
            grasps = None if command.grasps is None else list(command.grasps)
            setpoint = _Setpoint(
                effective, self.spec.to_hardware(q), self.spec.to_hardware(qd, locked_value=0.0)
            )
            self._pending.append((setpoint, grasps))

    def hold(self) -> None:
        with self._lock:
            if not self._connected:
                return
            t = time.monotonic_ns()
            self._advance(t)
            self._pending.clear()
            self._active = _Setpoint(t, self._q.copy(), np.zeros(self.spec.n_hardware))
            for side, g in self._grasps.items():
                self._grasp_targets[side] = GraspIntent(side, g.grasp_type, g.closure)

    def disconnect(self) -> None:
        self.hold()
        with self._lock:
            self._connected = False
        self._close_cameras()

    def hardware_positions(self) -> np.ndarray:
        """Simulated positions of the full joint vector (``spec.hardware_joint_names``) [rad]."""
        with self._lock:
            return self._q.copy()

    def camera_names(self) -> tuple[str, ...]:
        """``head`` when the spec carries the robot model (its geometry), else none."""
        return (SIM_CAMERA,) if self._camera_robot is not None else ()

    def capture(self, camera: str, width_px: int, height_px: int) -> CameraImage:
        """Render what the head camera sees at the simulation's current state (its stamp),
        in the render process (started at the first capture, and again after it died)."""
        if camera not in self.camera_names():
            return super().capture(camera, width_px, height_px)
        with self._lock:
            self._require_connected()
            q_hw = self._q.copy()
            stamp_ns = self._t_ns + self._wall_offset_ns
        robot = self._camera_robot
        q = np.asarray(robot.q_neutral, dtype=float).copy()
        q[self._camera_q_index] = self.spec.from_hardware(q_hw)
        try:
            worker = self._render_process(width_px, height_px)
            rgb = worker.render(q)
        except RuntimeError as exc:
            raise DriverError(f"sim_astro camera: {exc}") from None
        return CameraImage(rgb=rgb, stamp_ns=stamp_ns)

    def _render_process(self, width_px: int, height_px: int) -> Any:
        from astro_teleop.services.robot_bridge.drivers.sim_camera import RenderProcess

        key = (width_px, height_px)
        worker = self._renderers.get(key)
        if worker is not None and not worker.alive:
            worker.close()
            worker = None
        if worker is None:
            robot = self._camera_robot
            worker = RenderProcess(
                str(robot.config_path),
                int(robot.model.nq),
                width_px,
                height_px,
                self.config.camera_fov_x_deg,
                self.config.camera_pitch_down_deg,
            )
            self._renderers[key] = worker
        return worker

    def _close_cameras(self) -> None:
        for worker in self._renderers.values():
            worker.close()
        self._renderers.clear()

    def status(self) -> dict[str, float]:
        with self._lock:
            return {
                "sim_command_latency_ms": self.config.command_latency_ms,
                "sim_pending_setpoints": float(len(self._pending)),
            }

    # ------------------------------------------------------------------ simulation

    def _require_connected(self) -> None:
        if not self._connected:
            raise DriverError("sim_astro is not connected (call connect() first)")

    def _activate(self, t_ns: int) -> None:
        while self._pending and self._pending[0][0].effective_ns <= t_ns:
            setpoint, grasps = self._pending.popleft()
            self._active = setpoint
            for g in grasps or []:
                self._grasp_targets[g.side] = g

    def _setpoint_at(self, t_ns: int) -> np.ndarray:
        sp = self._active
        if self._pending:
            nxt = self._pending[0][0]
            span = nxt.effective_ns - sp.effective_ns
            frac = min(max((t_ns - sp.effective_ns) / span, 0.0), 1.0) if span > 0 else 1.0
            x = sp.q + (nxt.q - sp.q) * frac
        else:
            dt = min((t_ns - sp.effective_ns) * 1e-9, self._extrapolation_s)
            x = sp.q + sp.qd * max(dt, 0.0)
        return np.minimum(np.maximum(x, self._q_lower), self._q_upper)

    def _advance(self, t_ns: int) -> None:
        gap = t_ns - self._t_ns
        if gap <= 0:
            return
        n = min(MAX_SUBSTEPS, -(-gap // self._substep_ns))
        h_ns = gap / n
        w = self._w
        q_lower, q_upper, v_max = self._q_lower, self._q_upper, self._v_max
        a_mot = self.config.motor_accel_limit_rad_s2
        for k in range(1, n + 1):
            t = self._t_ns + round(k * h_ns)
            self._activate(t)
            x = self._setpoint_at(t)
            h = h_ns * 1e-9
            a = np.minimum(np.maximum(w * w * (x - self._q) - 2.0 * w * self._qd, -a_mot), a_mot)
            qd = np.minimum(np.maximum(self._qd + a * h, -v_max), v_max)
            q = self._q + qd * h
            at_stop = (q < q_lower) | (q > q_upper)
            if at_stop.any():
                q = np.minimum(np.maximum(q, q_lower), q_upper)
                qd = np.where(at_stop, 0.0, qd)
            self._q, self._qd = q, qd
            self._step_grasps(h)
        self._t_ns = t_ns

    def _step_grasps(self, h_s: float) -> None:
        dc = self.config.closure_rate_per_s * h_s
        for side, state in self._grasps.items():
            target = self._grasp_targets[side]
            goal = min(max(target.closure, 0.0), 1.0)
            if target.grasp_type != state.grasp_type:
                if state.closure <= self.config.grasp_open_threshold:
                    state.grasp_type = target.grasp_type
                else:
                    goal = 0.0
            state.closure = state.closure + min(max(goal - state.closure, -dc), dc)
