"""The robot bridge service: commands in, safety layer, driver, joint state out.

Per loop tick (``rate_hz``, default 500 Hz)::

    read driver state -> watchdog (latest valid command fresh?) -> motion limiter
        -> collision guard (next reference's clearance) -> driver.send_command(setpoint)
        -> publish JointState

The collision guard (:mod:`~astro_teleop.services.robot_bridge.collision_guard`) is on when the
bridge is given a loaded robot model (``astro-teleop bridge``) and ``collision_floor_m > 0``;
with a bare :class:`RobotSpec` (tests) it is off, and the log says so. While it is latched the
bridge reports mode ``fault`` and status ``fault: collision_guard: ...``.

Inbound ``joint_command`` / ``grasp_command`` samples are decoded and validated in Zenoh's
callback threads by an :class:`~astro_teleop.common.runtime.Inbox` with the bridge's
:class:`~astro_teleop.services.robot_bridge.safety.CommandValidator`; rejected ones are
counted by reason (malformed, invalid, stale, out_of_order). ``Diagnostics`` go out at
``diagnostics_rate_hz`` with the stage latencies ``command->apply`` (command ``stamp_ns`` to
the setpoint reaching the driver), ``receive->apply`` (arrival to the driver), ``end_to_end``
(command ``origin_ns``, i.e. tracker sensing, to the driver) and ``tick`` (loop work).

The robot's camera (``[camera]``, the driver's camera ``name``) is published on
``camera/<name>`` by its own thread (:mod:`~astro_teleop.services.robot_bridge.camera`),
started after the control loop's subscribers and stopped with it; its stages and counters
(``camera_*``) are in the same diagnostics.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np
import zenoh

from astro_teleop.common.messages import (
    BridgeMode,
    Diagnostics,
    GraspCommand,
    GraspIntent,
    GraspState,
    JointCommand,
    JointState,
    SequenceCounter,
    now_ns,
)
from astro_teleop.common.node import ServiceNode
from astro_teleop.common.runtime import (
    Inbox,
    LatencyStats,
    LivelinessWatch,
    Publisher,
    RateLoop,
    Received,
)
from astro_teleop.common.zenoh_session import open_session
from astro_teleop.services.robot_bridge.camera import CameraStream
from astro_teleop.services.robot_bridge.collision_guard import CollisionGuard
from astro_teleop.services.robot_bridge.config import BridgeConfig
from astro_teleop.services.robot_bridge.drivers import (
    DriverCommand,
    DriverError,
    DriverState,
    make_driver,
)
from astro_teleop.services.robot_bridge.limiter import MotionLimiter
from astro_teleop.services.robot_bridge.safety import (
    CommandRejectedError,
    CommandValidator,
    RejectionCounter,
    Watchdog,
)
from astro_teleop.services.robot_bridge.spec import RobotSpec

log = logging.getLogger("astro_teleop.bridge")

SERVICE = "bridge"
SWITCH_INTERVAL_S = 0.0005
"""GIL switch interval for a bridge process [s]: Python's default (5 ms) lets a busy Zenoh
callback thread delay a 2 ms loop by whole intervals."""
MAX_DT_PERIODS = 10
"""A late tick advances the setpoint by at most this many loop periods."""


class RobotBridge:
    """One robot's bridge. ``run(stop)`` blocks until ``stop`` is set, then brakes and holds.

    Args:
        config: the bridge config.
        robot_model: a loaded robot model (``load_robot``), which also gives the collision
            guard its collision model, or a ready :class:`RobotSpec` (no guard).
        session: an open Zenoh session to use; None opens one from ``config.zenoh``.

    Raises:
        ConfigError: the collision guard's distances do not suit the robot.
    """

    def __init__(
        self, config: BridgeConfig, robot_model: Any, session: zenoh.Session | None = None
    ) -> None:
        self.config = config
        self.spec = (
            robot_model
            if isinstance(robot_model, RobotSpec)
            else RobotSpec.from_robot_model(robot_model)
        )
        self.guard = _make_guard(config, robot_model)
        self.keys = config.network.keys()
        self.realtime: dict[str, str] = {}
        """What each real-time measure did at the process's start (``apply_realtime``)."""
        self._session = session
        self.validator = CommandValidator(
            self.spec, config.max_command_age_ms, config.position_tolerance_rad
        )
        self.command_drops = RejectionCounter()
        self.grasp_drops = RejectionCounter()
        # One commander: the IK run whose commands are being followed holds the lease until it
        # has been silent for the watchdog time; anyone else is refused and counted.
        # A stalled commander whose process lives keeps the lease (its liveliness token).
        lease_ns = int(config.watchdog_timeout_ms * 1e6)
        self.alive = LivelinessWatch()
        self.commands: Inbox[JointCommand] = Inbox(
            JointCommand,
            self.command_drops,
            validate=self.validator.joint_command,
            lease_expiry_ns=lease_ns,
            holder_alive=self.alive.alive,
        )
        self.grasp_commands: Inbox[GraspCommand] = Inbox(
            GraspCommand,
            self.grasp_drops,
            validate=self._grasp_from_commander,
            lease_expiry_ns=lease_ns,
            holder_alive=self.alive.alive,
        )
        self.watchdog = Watchdog(config.watchdog_timeout_ms)
        period_s = 1.0 / config.rate_hz
        self._dt_range_s = (0.1 * period_s, MAX_DT_PERIODS * period_s)
        self.limiter = MotionLimiter(self.spec, max_dt_s=self._dt_range_s[1])
        self.latency = LatencyStats()
        self.driver = make_driver(config.driver.type, config.driver.parsed, self.spec)
        self.header = SequenceCounter(f"{SERVICE}/{config.network.instance}")
        self.diag_header = SequenceCounter(f"{SERVICE}/{config.network.instance}")
        self.started = threading.Event()
        """Set once the loop runs (subscribers declared, first state published)."""
        self.mode: BridgeMode = "disconnected"
        self.counters: dict[str, int] = {
            "commands_applied": 0,
            "driver_errors": 0,
            "overruns": 0,
            "watchdog_trips": 0,
            "command_stale_at_apply": 0,
            "collision_guard_trips": 0,
            "collision_guard_refused": 0,
            "collision_guard_evaluations": 0,
        }
        self._state: DriverState | None = None
        self._applied: Received[JointCommand] | None = None
        self._stale: Received[JointCommand] | None = None
        self._applied_grasp: Received[GraspCommand] | None = None
        self._grasps_frozen = True
        self._command_latency_ms = -1.0
        self._end_to_end_ms = -1.0
        self._fault = ""
        self._driver_fault = False
        self._min_clearance_m = np.inf
        self._max_tracking_error_rad = 0.0
        self._names = list(self.spec.joint_names)
        self._last_tick_ns: int | None = None
        self._wall_offset_ns = 0
        self._node: ServiceNode | None = None
        self.camera: CameraStream | None = None

    # ------------------------------------------------------------------ running

    def run(self, stop: threading.Event) -> None:
        """Connect the driver, serve until ``stop`` is set, brake to rest, hold, disconnect.

        Raises:
            DriverUnavailableError: the driver cannot connect (the message says why).
        """
        with self.driver:  # first: a driver that cannot connect fails before any networking
            if self._session is not None:
                self._serve(self._session, stop)
            else:
                with open_session(self.config.zenoh) as session:
                    self._serve(session, stop)
        log.info("bridge stopped")

    def _serve(self, session: zenoh.Session, stop: threading.Event) -> None:
        keys = self.keys
        with ServiceNode(
            session,
            keys,
            SERVICE,
            self.config.diagnostics_rate_hz,
            alive=self.alive,
            tls=self.config.zenoh.tls,
        ) as node:
            self._node = node
            node.subscribe(keys.joint_command, self.commands)
            node.subscribe(keys.grasp_command, self.grasp_commands)
            state_pub = node.publisher(keys.joint_state)
            camera_stop = threading.Event()
            self.camera = self._make_camera(node, camera_stop)
            node.announce()
            log.info(
                "bridge up: driver %s, %d joints, %.0f Hz, watchdog %.0f ms, %s, on %s",
                self.driver.name,
                self.spec.n,
                self.config.rate_hz,
                self.config.watchdog_timeout_ms,
                "collision guard off" if self.guard is None else self.guard.summary(),
                keys.root,
            )
            if self.camera is not None:
                self.camera.start()
            try:
                self._loop(stop, state_pub, node)
            finally:
                camera_stop.set()
                if self.camera is not None:
                    self.camera.join()
            self._brake_to_rest(state_pub)
            self.driver.hold()
            self.mode = "disconnected"
            self._publish_state(state_pub)
            node.diagnostics.put(self.diagnostics())

    def _make_camera(self, node: ServiceNode, stop: threading.Event) -> CameraStream | None:
        """The camera thread (not started) when ``[camera]`` is on and the driver has it."""
        cam = self.config.camera
        if not cam.enabled:
            return None
        if cam.name not in self.driver.camera_names():
            log.warning(
                "camera %r: driver %s has no such camera (its cameras: %s); running without "
                "(set [camera] enabled = false to silence this)",
                cam.name,
                self.driver.name,
                ", ".join(self.driver.camera_names()) or "none",
            )
            return None
        pub = node.publisher(self.keys.camera(cam.name), express=False)
        log.info(
            "camera %s: %d x %d px at %.0f Hz, JPEG quality %d, on %s",
            cam.name,
            cam.width_px,
            cam.height_px,
            cam.rate_hz,
            cam.jpeg_quality,
            pub.key,
        )
        return CameraStream(cam, self.driver, pub, self.header.source, stop, self.latency)

    def _loop(self, stop: threading.Event, state_pub: Publisher, node: ServiceNode) -> None:
        loop = RateLoop(self.config.rate_hz, stop)
        self._rate = loop.rate
        while not stop.is_set():
            t0 = time.perf_counter()
            self.step(*self._clock())
            self._publish_state(state_pub)
            self.latency.add("tick", (time.perf_counter() - t0) * 1e3)
            self.started.set()
            if node.diagnostics_due():
                node.diagnostics.put(self.diagnostics())
            self.counters["overruns"] += loop.tick()

    def _brake_to_rest(self, state_pub: Publisher) -> None:
        """On shutdown: brake the setpoint to rest within the limits, publishing as usual."""
        if self._state is None or not self.limiter.initialised:
            return
        never = threading.Event()
        loop = RateLoop(self.config.rate_hz, never)
        horizon_s = float(np.max(self.spec.v_max / self.spec.a_max)) + 0.1
        deadline = time.perf_counter() + horizon_s
        while not self.limiter.at_rest and time.perf_counter() < deadline:
            self.step(*self._clock(), brake=True)
            self._publish_state(state_pub)
            loop.tick()

    # ------------------------------------------------------------------ one tick

    def _clock(self) -> tuple[float, int]:
        """This tick's time step [s] (clamped) and time [wall-clock ns, monotonic-derived]."""
        t_ns = time.monotonic_ns()
        if self._last_tick_ns is None:
            self._wall_offset_ns = now_ns() - t_ns
            self._last_tick_ns = t_ns - int(1e9 / self.config.rate_hz)
        lo, hi = self._dt_range_s
        dt_s = min(max((t_ns - self._last_tick_ns) * 1e-9, lo), hi)
        self._last_tick_ns = t_ns
        return dt_s, t_ns + self._wall_offset_ns

    def step(self, dt_s: float, t_tick_ns: int | None = None, brake: bool = False) -> None:
        """Read the state, run the safety layer and send one setpoint to the driver.

        Args:
            dt_s: time since the previous step [s].
            t_tick_ns: the time the setpoint is for, on the same clock as ``dt_s``'s
                differences, expressed as wall-clock ns (None: now).
            brake: brake to rest whatever the commands (shutdown).
        """
        t_tick = now_ns() if t_tick_ns is None else t_tick_ns
        try:
            state = self.driver.read_state()
        except DriverError as exc:
            self._on_fault(exc)
            return
        if self._driver_fault or not self.limiter.initialised:
            # Only a driver fault restarts the reference from the measured state: a guard
            # fault brakes the reference from where it is.
            self.limiter.reset(state.q)
            if self.guard is not None:
                self.guard.observe(self.limiter.q)
        self._state = state
        t = now_ns()
        rec = self.commands.latest()
        trips = self.watchdog.trips
        following = self.watchdog.update(None if rec is None else rec.received_ns, t)
        following = following and not brake
        if following and rec is not None and self.validator.too_old(rec.msg, t):
            # The age limit holds when the command is applied, not only on arrival: a command
            # delayed in transit, or waiting for this tick, is not executed late.
            following = False
            if rec is not self._stale:
                self._stale = rec
                self.counters["command_stale_at_apply"] += 1
        if self.watchdog.trips != trips:
            self.counters["watchdog_trips"] = self.watchdog.trips
            log.log(  # expected while the stack shuts down: the IK may be gone first
                logging.INFO if brake else logging.WARNING,
                "watchdog: no valid joint command for %.0f ms, braking to a hold",
                self.config.watchdog_timeout_ms,
            )
        target = self.validator.joint_targets(rec.msg) if following and rec is not None else None
        q_ref, v_ref, applied = self._next_reference(dt_s, target)
        guarded = self.guard is not None and self.guard.latched
        grasps = self._grasp_targets(applied and not guarded, state, t)
        try:
            self.driver.send_command(DriverCommand(q_ref, v_ref, grasps, t_tick))
        except DriverError as exc:
            self._on_fault(exc)
            return
        t_apply = now_ns()
        self._driver_fault = False
        if self.mode != "following" and following and not guarded:
            log.info("following joint commands from %s", rec.msg.header.source if rec else "?")
        # Braking for shutdown: no longer taking commands, about to go ("disconnected").
        self.mode = (
            "disconnected"
            if brake
            else "fault"
            if guarded
            else "following"
            if following
            else "holding"
        )
        self._fault = ""
        if applied and rec is not None and rec is not self._applied:
            self._record_applied(rec, t_apply)
        self._max_tracking_error_rad = max(
            self._max_tracking_error_rad, float(np.max(np.abs(q_ref - state.q)))
        )

    def _next_reference(
        self, dt_s: float, target: tuple[np.ndarray, np.ndarray] | None
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """The limiter's next reference towards ``target`` (``q`` [rad], ``v`` [rad/s]), if the
        collision guard admits it, else its braking step; and whether the target was taken.

        Braking is never refused (only observed): the reference continues from where it is.
        """
        lim, guard = self.limiter, self.guard
        if guard is None:
            q, v = lim.propose(dt_s, *(target or (None, None)))
            lim.commit(q, v)
            return q.copy(), v.copy(), target is not None
        clock = time.perf_counter
        guard_s = 0.0
        applied = False
        if target is not None:
            q, v = lim.propose(dt_s, *target)
            t0 = clock()
            applied = guard.admit(q)
            guard_s += clock() - t0
            if not applied:
                self.counters["collision_guard_refused"] += 1
        if not applied:
            q, v = lim.propose(dt_s)
            t0 = clock()
            guard.observe(q)
            guard_s += clock() - t0
        lim.commit(q, v)
        self.latency.add("collision_guard", guard_s * 1e3)
        self.counters["collision_guard_trips"] = guard.trips  # also trips at a reset
        self.counters["collision_guard_evaluations"] = guard.evaluations
        self._min_clearance_m = min(self._min_clearance_m, guard.current.distance_m)
        return q.copy(), v.copy(), applied

    def _record_applied(self, rec: Received[JointCommand], t_apply_ns: int) -> None:
        self._applied = rec
        h = rec.msg.header
        self.counters["commands_applied"] += 1
        self._command_latency_ms = (t_apply_ns - h.stamp_ns) * 1e-6
        self._end_to_end_ms = (t_apply_ns - h.origin_ns) * 1e-6 if h.origin_ns > 0 else -1.0
        self.latency.add("command->apply", self._command_latency_ms)
        self.latency.add_ns("receive->apply", rec.received_ns, t_apply_ns)
        self.latency.add_ns("end_to_end", h.origin_ns, t_apply_ns)

    def _grasp_targets(
        self, following: bool, state: DriverState, t: int
    ) -> list[GraspIntent] | None:
        """The latest fresh grasp command while following; otherwise freeze the hands once."""
        rec = self.grasp_commands.latest()
        usable = (
            following
            and rec is not None
            and rec.received_ns > self.watchdog.tripped_at_ns
            and t - rec.received_ns <= self.config.grasp_timeout_ms * 1e6
        )
        if usable and rec is not None:
            self._grasps_frozen = False
            if rec is self._applied_grasp:
                return None
            self._applied_grasp = rec
            return list(rec.msg.grasps)
        if self._grasps_frozen:
            return None
        self._grasps_frozen = True
        return [GraspIntent(g.side, g.grasp_type, g.closure) for g in state.grasps]

    def _on_fault(self, exc: DriverError) -> None:
        self.counters["driver_errors"] += 1
        self._driver_fault = True
        if self.mode != "fault":
            log.error("driver fault: %s; holding", exc)
        self.mode = "fault"
        self._fault = str(exc)
        try:
            self.driver.hold()
        except DriverError as hold_exc:
            log.error("driver hold failed: %s", hold_exc)

    # ------------------------------------------------------------------ outputs

    def joint_state(self) -> JointState | None:
        """The JointState message for the latest measured state (None before the first)."""
        s = self._state
        if s is None:
            return None
        return JointState(
            header=self.header.next(origin_ns=s.stamp_ns),
            names=self._names,
            position_rad=s.q.tolist(),
            velocity_rad_s=s.qd.tolist(),
            mode=self.mode,
            grasps=[GraspState(g.side, g.grasp_type, g.closure) for g in s.grasps],
            last_command_seq=-1 if self._applied is None else self._applied.msg.header.seq,
            command_latency_ms=self._command_latency_ms,
            end_to_end_latency_ms=self._end_to_end_ms,
        )

    def _publish_state(self, pub: Publisher) -> None:
        msg = self.joint_state()
        if msg is not None:
            pub.put(msg)

    def counter_snapshot(self) -> dict[str, int]:
        """All monotonic counters: own, joint-command rejections and grasp-command rejections."""
        out = dict(self.counters)
        for prefix, drops, tag in (
            ("command", self.command_drops, JointCommand.TYPE),
            ("grasp", self.grasp_drops, GraspCommand.TYPE),
        ):
            counts = dict(drops.counts)
            out[f"{prefix}_dropped_malformed"] = counts.get(f"malformed_{tag}", 0)
            for reason in ("invalid", "stale", "out_of_order", "seq_jump"):
                out[f"{prefix}_{reason}"] = counts.get(reason, 0)
            out[f"{prefix}_not_commander"] = counts.get("not_holder", 0) + counts.get(
                "not_commander", 0
            )
            out |= {
                f"{prefix}_{k.removeprefix('dropped_')}": v
                for k, v in drops.counters().items()
                if k.startswith("rejected_")
            }
        out |= self.commands.counters() | self.grasp_commands.counters()
        out["commands_received"] = self.commands.count
        out["grasp_commands_received"] = self.grasp_commands.count
        if self.camera is not None:
            out |= self.camera.counters
        return out

    def diagnostics(self) -> Diagnostics:
        """The bridge's Diagnostics message (latencies, counters, readings, status)."""
        rate = getattr(self, "_rate", None)
        values = {
            "following": 1.0 if self.mode == "following" else 0.0,
            "max_tracking_error_rad": self._max_tracking_error_rad,
            "command_latency_ms": self._command_latency_ms,
            "end_to_end_latency_ms": self._end_to_end_ms,
        }
        if self.guard is not None:
            # The closest the reference came since the last report (a lower bound above the
            # release distance, where the guard does not compute it).
            clearance = self._min_clearance_m
            if not np.isfinite(clearance):
                clearance = self.guard.current.distance_m
            values["collision_guard_min_clearance_m"] = (
                float(clearance) if np.isfinite(clearance) else -1.0
            )
            values["collision_guard_latched"] = 1.0 if self.guard.latched else 0.0
            self._min_clearance_m = np.inf
        values.update(self.driver.status())
        if self.camera is not None:
            values.update(self.camera.values())
        self._max_tracking_error_rad = 0.0
        return Diagnostics(
            header=self.diag_header.next(),
            service=SERVICE,
            rate_hz=0.0 if rate is None else rate.hz,
            latencies=self.latency.summary(),
            counters=self.counter_snapshot(),
            values=values,
            status=self._status(),
            leases=self._node.leases() if self._node is not None else {},
        )

    def _status(self) -> str:
        if self.mode == "fault":
            if self._driver_fault or self.guard is None or not self.guard.latched:
                return f"fault: {self._fault}"
            return f"fault: {self.guard.status()}"
        if self.mode == "following":
            return f"following {self.commands.lease_status()} ({self.driver.name})"
        if self.mode == "disconnected":
            return "disconnected"
        why = (
            "no command yet"
            if self.watchdog.trips == 0 and self._applied is None
            else (f"watchdog: no valid command for {self.config.watchdog_timeout_ms:.0f} ms")
        )
        rejected = self.command_drops.last_error
        return f"holding ({why}); commander {self.commands.lease_status()}" + (
            f"; last rejected command: {rejected}" if rejected else ""
        )

    def _grasp_from_commander(self, cmd: GraspCommand) -> None:
        """Hands obey only the service whose joint commands are followed (its grasp stream is
        its own publisher run, so the check is on the source)."""
        holder = self.commands.lease.holder if self.commands.lease is not None else None
        if holder is None or cmd.header.source != holder[0]:
            raise CommandRejectedError(
                "not_commander",
                "header.source",
                f"{cmd.header.source} is not the commander ({holder[0] if holder else 'none'})",
            )
        self.validator.grasp_command(cmd)


def _make_guard(config: BridgeConfig, robot_model: Any) -> CollisionGuard | None:
    """The collision guard for ``robot_model`` (None, logged, when it is off)."""
    if isinstance(robot_model, RobotSpec):
        log.info("collision guard off: the bridge was given a RobotSpec, no collision model")
        return None
    if config.collision_floor_m == 0.0:
        log.warning(
            "collision guard OFF (collision_floor_m = 0): nothing in the bridge stops a "
            "commander that drives the robot into itself"
        )
        return None
    return CollisionGuard(robot_model, config.collision_floor_m, config.collision_release_m)
