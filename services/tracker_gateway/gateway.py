"""The tracker gateway: a tracker source in, calibrated :class:`TrackerFrame` s out.

Per sample (at the source's rate, 90 Hz for the scripted source): record it (optional), map the
controllers' inputs through the layout table to operator actions, run calibration when asked,
map the four tracker poses into the robot base frame (calibration, motion scaling, workspace
clamp) and publish on ``keys.trackers``. Diagnostics at ``diagnostics_hz`` on
``keys.diagnostics("gateway")``; liveliness token ``keys.alive("gateway")`` while running.

With a source that has a display (the WebXR page, ``[headset_view]``), the gateway also
subscribes to ``joint_state``, ``ik/preview`` and each configured ``camera/<name>`` and hands
the latest of each to the source (``headset_view.HeadsetFeed``), which relays them to the page
at the headset's frame rate; the page's views step on each ``cycle_view`` event, counted in the
operator feedback (``view_cycle``).

Timestamps: ``header.origin_ns`` and every ``TrackerPose.sensed_ns`` = the sample's
``sensed_ns`` (when the VR runtime sampled it); ``header.stamp_ns`` = when the frame was sent.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from astro_teleop.common.config import ConfigError
from astro_teleop.common.messages import (
    CameraFrame,
    Diagnostics,
    DropCounter,
    IkPreview,
    JointState,
    SequenceCounter,
    TrackerFrame,
    now_ns,
)
from astro_teleop.common.node import ServiceNode
from astro_teleop.common.runtime import Inbox, LatencyStats, RateMeter, Received
from astro_teleop.common.zenoh_session import open_session
from astro_teleop.services.tracker_gateway.calibration import (
    Calibration,
    CalibrationError,
    compute_calibration,
    default_calibration_path,
    load_calibration,
    save_calibration,
)
from astro_teleop.services.tracker_gateway.config import GatewayConfig
from astro_teleop.services.tracker_gateway.input_mapping import (
    InputMapper,
    Layout,
    layout_names,
    load_layouts,
)
from astro_teleop.services.tracker_gateway.motion import PoseMapper
from astro_teleop.services.tracker_gateway.operator import OperatorLogic
from astro_teleop.services.tracker_gateway.recording import TrackerRecorder
from astro_teleop.services.tracker_gateway.robot_neutral import (
    RobotNeutral,
    astro_fallback,
    load_robot_neutral,
)
from astro_teleop.services.tracker_gateway.sources import create_source
from astro_teleop.services.tracker_gateway.sources.base import RawTrackerSample, TrackerSource
from astro_teleop.services.tracker_gateway.sources.scripted import (
    ScriptedMotion,
    ScriptedSourceConfig,
)

if TYPE_CHECKING:  # the headset view needs Pinocchio: imported only when a display shows it
    from astro_teleop.services.tracker_gateway.headset_view import HeadsetFeed

log = logging.getLogger("astro_teleop.gateway")


OPERATOR_FEEDBACK_HZ = 10.0
"""Rate of :meth:`TrackerSource.set_status` calls (in-headset status) [Hz]."""


def robot_neutral_for(config: GatewayConfig) -> RobotNeutral:
    """The robot's neutral poses: FK of the robot model, or the built-in Astro numbers.

    Raises:
        ConfigError: ``calibration.use_robot_model = false`` for a robot other than Astro.
    """
    if config.calibration.use_robot_model:
        return load_robot_neutral(config.robot_config, robot_id=config.network.robot_id)
    if config.robot_config not in ("", "astro"):
        raise ConfigError(
            "calibration.use_robot_model",
            f"false uses Astro's built-in numbers, but robot_config is {config.robot_config!r};"
            " set it to true (needs Pinocchio)",
        )
    return astro_fallback()


def default_mapping(robot: RobotNeutral) -> Calibration:
    """The mapping used before any calibration: a 1.75 m operator standing at the VR origin
    facing +x, in the neutral pose (``calibrated = False``)."""
    neutral = ScriptedMotion(ScriptedSourceConfig(motion=False)).sample_at(0.0)
    return compute_calibration(neutral, robot, calibrated=False)


class TrackerGateway:
    """The gateway service. ``process(sample)`` is the pure per-sample step; ``run(stop)`` adds
    the source, Zenoh and diagnostics.

    Args:
        config: the gateway config.
        source: a source to use instead of building ``config.source`` (tests inject one).
        robot: neutral poses to use instead of loading the robot model.
    """

    def __init__(
        self,
        config: GatewayConfig,
        source: TrackerSource | None = None,
        robot: RobotNeutral | None = None,
    ) -> None:
        self.config = config
        self.keys = config.network.keys()
        self.realtime: dict[str, str] = {}
        """What each real-time measure did at the process's start (``apply_realtime``)."""
        self.robot = robot if robot is not None else robot_neutral_for(config)
        self.layouts: dict[str, Layout] = load_layouts(config.input.layouts_file or None)
        if config.input.layout and config.input.layout not in self.layouts:
            raise ConfigError(
                "input.layout",
                f"unknown layout {config.input.layout!r}; "
                f"valid choices: {layout_names(self.layouts)}",
            )
        grasp_types = config.input.grasp_types or self.robot.grasp_types
        self.logic = OperatorLogic(grasp_types, config.input.selected_sets)
        self.mapper = PoseMapper(config.scaling, config.workspace, self.robot.workspace)
        self._input_mappers: dict[str, InputMapper] = {}
        self.calibration_path = (
            Path(config.calibration.file).expanduser()
            if config.calibration.file
            else default_calibration_path(self.robot.robot)
        )
        self.calibration = default_mapping(self.robot)
        if config.calibration.load_on_start and self.calibration_path.is_file():
            try:
                self.calibration = load_calibration(self.calibration_path, self.robot.robot)
                log.info("loaded calibration %s", self.calibration_path)
            except ConfigError as exc:
                log.warning("ignoring stored calibration: %s", exc)
        self.source = source
        self.seq = SequenceCounter(f"gateway/{config.network.instance}")
        self.counters: dict[str, int] = {
            "samples": 0,
            "frames": 0,
            "read_timeouts": 0,
            "calibrations": 0,
            "calibration_failures": 0,
            "calibration_save_failures": 0,
            "unknown_layout": 0,
            "recorded": 0,
        }
        self.latency = LatencyStats()
        self.drops = DropCounter()
        self.rate = RateMeter()
        self.last_frame: TrackerFrame | None = None
        self.robot_state: Inbox[JointState] | None = None
        self.feed: HeadsetFeed | None = None
        self.ready = threading.Event()
        self._last_sample_ns = 0

    # ------------------------------------------------------------------ per sample

    def _input_mapper(self, sample: RawTrackerSample) -> InputMapper | None:
        name = self.config.input.layout
        if not name:
            for side in ("left", "right"):
                c = sample.controllers.get(side)
                if c is not None:
                    name = c.layout
                    break
        if not name:
            return None
        mapper = self._input_mappers.get(name)
        if mapper is None:
            layout = self.layouts.get(name)
            if layout is None:
                self.counters["unknown_layout"] += 1
                return None
            mapper = InputMapper(layout, self.config.input.debounce_s)
            self._input_mappers[name] = mapper
        return mapper

    def calibrate(self, sample: RawTrackerSample) -> bool:
        """Calibrate from ``sample`` (the operator in the neutral pose); store it if configured."""
        try:
            cal = compute_calibration(sample, self.robot)
        except CalibrationError as exc:
            self.counters["calibration_failures"] += 1
            log.warning("calibration failed: %s", exc)
            return False
        self.calibration = cal
        self.counters["calibrations"] += 1
        log.info(
            "calibrated: heading %.1f deg, height scale %.3f, width scale %.3f, arm scale %.3f",
            cal.heading_rad * 57.29577951308232,
            cal.height_scale,
            cal.shoulder_width_scale,
            cal.arm_length_scale,
        )
        if self.config.calibration.save:
            try:
                save_calibration(cal, self.calibration_path)
            except OSError as exc:
                self.counters["calibration_save_failures"] += 1
                log.warning("could not store calibration in %s: %s", self.calibration_path, exc)
        return True

    def process(self, sample: RawTrackerSample) -> TrackerFrame:
        """One sample -> one tracker frame (inputs, calibration, mapping); no I/O but storing a
        new calibration."""
        self.counters["samples"] += 1
        mapper = self._input_mapper(sample)
        if mapper is not None:
            actions = mapper.update(sample.controllers, sample.sensed_ns * 1e-9)
            if self.logic.update(actions):
                self.calibrate(sample)
        else:
            self.logic.enabled = False
        trackers = self.mapper.map_sample(self.calibration, sample)
        return TrackerFrame(
            header=self.seq.next(origin_ns=sample.sensed_ns),
            trackers=trackers,
            controllers=[
                sample.controllers[s] for s in ("left", "right") if s in sample.controllers
            ],
            operator=self.logic.state(self.calibration.calibrated),
        )

    # ------------------------------------------------------------------ service

    def diagnostics(self, seq: SequenceCounter) -> Diagnostics:
        counters = dict(self.counters)
        counters["workspace_clamps"] = self.mapper.clamped
        counters["invalid_poses"] = self.mapper.invalid
        values: dict[str, float] = {
            "calibrated": float(self.calibration.calibrated),
            "enabled": float(self.logic.enabled),
            "engaged_sets": float(len(self.logic.engaged_sets)),
            "height_scale": self.calibration.height_scale,
        }
        status_src: dict[str, Any] = self.source.status() if self.source is not None else {}
        for k, v in status_src.items():
            if k.startswith("refused_") and type(v) is int:
                counters[f"source_{k}"] = v  # refusals are monotonic counters, like drops
            elif isinstance(v, bool | int | float) and not isinstance(v, str):
                values[f"source_{k}"] = float(v)
        age_s = (now_ns() - self._last_sample_ns) * 1e-9 if self._last_sample_ns else -1.0
        values["sample_age_s"] = age_s
        state = "no samples" if age_s < 0 or age_s > 0.5 else "streaming"
        status = (
            f"{self.config.source.type}: {state}, "
            f"{'calibrated' if self.calibration.calibrated else 'NOT calibrated'}, "
            f"{'enabled' if self.logic.enabled else 'disabled'}"
        )
        return Diagnostics(
            header=seq.next(),
            service="gateway",
            rate_hz=self.rate.hz,
            latencies=self.latency.summary(),
            counters=counters,
            values=values,
            status=status,
        )

    def operator_feedback(self, robot: Received[JointState] | None) -> dict[str, Any]:
        """What the operator sees in the headset: own state, the robot's mode and latency."""
        frame = self.last_frame
        op = frame.operator if frame is not None else None
        state = robot.msg if robot is not None else None
        fresh = robot is not None and (now_ns() - robot.received_ns) < 500_000_000
        return {
            "view_cycle": self.logic.view_cycles,
            "heading_rad": round(self.calibration.heading_rad, 6),
            "enabled": bool(op and op.enabled),
            "calibrated": bool(op and op.calibrated),
            "engaged_sets": list(op.engaged_sets) if op else [],
            "hand_lock": bool(op and op.hand_lock),
            "grasps": [
                {"side": g.side, "grasp_type": g.grasp_type, "closure": g.closure}
                for g in (op.grasps if op else [])
            ],
            "robot_mode": state.mode if (state is not None and fresh) else "no robot",
            # Tracker sensing -> robot applying the command, as the bridge measured it [ms].
            "latency_ms": round(state.end_to_end_latency_ms, 1)
            if (state is not None and fresh and state.end_to_end_latency_ms >= 0)
            else -1.0,
        }

    def headset_feed(self, node: ServiceNode, source: TrackerSource) -> HeadsetFeed | None:
        """Subscribe what the source's display shows (the robot, the IK ghost, the cameras)
        and attach it; None if the source has no display or ``[headset_view]`` is off."""
        cfg = self.config.headset_view
        if not (cfg.enabled and source.shows_view):
            return None
        from astro_teleop.common.robot_model import load_robot, resolve_robot_config
        from astro_teleop.services.tracker_gateway.headset_view import (
            HeadsetFeed,
            HeadsetScene,
            check_camera_frame,
        )

        robot = load_robot(resolve_robot_config(self.config.robot_config, self.keys.robot))
        scene = HeadsetScene(robot, cfg)
        self.robot_state = node.subscribe(
            self.keys.joint_state,
            Inbox(JointState, self.drops, validate=scene.check_joint_state, exclusive=True),
            newest_only=True,  # read per headset frame: the other 500 Hz states stay in Zenoh
        )
        ik = node.subscribe(
            self.keys.ik_preview,
            Inbox(IkPreview, self.drops, validate=scene.check_ik_preview, exclusive=True),
        )
        cameras = {
            name: node.subscribe(
                self.keys.camera(name),
                Inbox(CameraFrame, self.drops, validate=check_camera_frame(name)),
            )
            for name in cfg.cameras
        }
        feed = HeadsetFeed(scene, self.robot_state, ik, cameras)
        source.attach_view(feed)
        log.info(
            "headset view: %s (%s geometry, %d shapes), cameras %s",
            scene.robot_name,
            scene.geometry,
            scene.instance_count,
            ", ".join(cfg.cameras) or "none",
        )
        return feed

    def run(self, stop: threading.Event) -> None:
        """Run until ``stop`` is set (returns within ``source.read_timeout_s``)."""
        cfg = self.config
        if self.source is None:
            self.source = create_source(cfg.source.type, cfg.source.options)
        source = self.source
        diag_seq = SequenceCounter(self.seq.source)
        with (
            open_session(cfg.zenoh) as session,
            ServiceNode(
                session, self.keys, "gateway", cfg.diagnostics_hz, tls=cfg.zenoh.tls
            ) as node,
        ):
            pub = node.publisher(self.keys.trackers)
            self.robot_state = None
            self.feed = self.headset_feed(node, source)
            if self.robot_state is None:
                # Read for the operator feedback only (10 Hz): newest only, so the bridge's
                # 500 Hz states cost this loop nothing (decoding each held the GIL ~20 % of
                # the time, in the way of the frames).
                self.robot_state = node.subscribe(
                    self.keys.joint_state, Inbox(JointState, self.drops), newest_only=True
                )
            robot_state = self.robot_state
            node.announce()
            recorder = TrackerRecorder(cfg.record, cfg.source.type) if cfg.record else None
            try:
                with source:
                    log.info(
                        "gateway: source %s, publishing on %s", cfg.source.type, self.keys.trackers
                    )
                    self.ready.set()
                    next_status = time.perf_counter()
                    while not stop.is_set():
                        sample = source.read(cfg.source.read_timeout_s)
                        if sample is not None:
                            self._last_sample_ns = now_ns()
                            if recorder is not None:
                                recorder.write(sample)
                                self.counters["recorded"] += 1
                            frame = self.process(sample)
                            pub.put(frame)
                            self.latency.add_ns(
                                "sensed->sent", frame.header.origin_ns, frame.header.stamp_ns
                            )
                            self.counters["frames"] += 1
                            self.rate.tick()
                            self.last_frame = frame
                        else:
                            self.counters["read_timeouts"] += 1
                        if time.perf_counter() >= next_status:
                            source.set_status(self.operator_feedback(robot_state.latest()))
                            next_status = time.perf_counter() + 1.0 / OPERATOR_FEEDBACK_HZ
                        if node.diagnostics_due():
                            node.diagnostics.put(self.diagnostics(diag_seq))
            finally:
                if recorder is not None:
                    recorder.close()
        log.info("gateway stopped after %d frames", self.counters["frames"])
