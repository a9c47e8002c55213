"""Typed configuration of the IK server (``astro-teleop ik --config ik.toml``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from astro_teleop.common.config import ConfigError, require_positive
from astro_teleop.common.realtime import RealtimeConfig
from astro_teleop.common.runtime import ServiceBase


@dataclass
class IkServerConfig(ServiceBase):
    """IK server settings.

    Attributes:
        robot_config: robot TOML path or built-in robot name ("": the built-in robot named
            ``[network] robot_id``, else Astro).
        rate_hz: control rate: one IK step and one joint command per period [Hz] (250..1000).
        preview_rate_hz: rate of ``ik/preview`` messages [Hz].
        diagnostics_rate_hz: rate of ``ik/diagnostics`` messages [Hz].
        grasp_rate_hz: grasp commands are re-sent at this rate, and at once on change [Hz].
        tracker_timeout_ms: trackers older than this hold the robot (and re-anchor on return) [ms].
        joint_state_timeout_ms: the server waits for a joint state this fresh before it starts
            commanding, and resynchronises on it when the robot diverged [ms].
        resync_threshold_rad: if the commanded and measured configuration differ by more than
            this on any joint, restart from the measurement; task anchors are kept while the
            robot is following (it only lags) and reset when it held or faulted [rad].
        reanchor_gap_ms: a loop iteration this much later than the previous one (the process
            was stalled, the bridge's watchdog may have held the robot) restarts from the
            measured state and re-anchors the tasks, instead of catching up on the gap [ms].
        clock_tolerance_ms: tracker frames stamped (``stamp_ns``, ``origin_ns``, any
            ``sensed_ns``) further than this in the future are rejected: the clocks of the
            gateway and IK machines disagree by more than NTP/PTP allows [ms].
        max_tracker_distance_m: tracker positions further than this from the robot base are
            rejected as nonsense (a calibrated operator stands within reach) [m].
        clutch_groups: operator joint set -> the robot tasks it engages (task names of the robot
            config). Empty: derived from the robot config's ``[tasks.*].group``.
        realtime: what the control loop asks of Linux (``[realtime]``: CPU affinity,
            SCHED_FIFO, gc.freeze; :mod:`astro_teleop.common.realtime`).
    """

    robot_config: str = ""
    rate_hz: float = 250.0
    preview_rate_hz: float = 30.0
    diagnostics_rate_hz: float = 2.0
    grasp_rate_hz: float = 10.0
    tracker_timeout_ms: float = 150.0
    joint_state_timeout_ms: float = 200.0
    resync_threshold_rad: float = 0.25
    reanchor_gap_ms: float = 40.0
    clock_tolerance_ms: float = 50.0
    max_tracker_distance_m: float = 5.0
    clutch_groups: dict[str, list[str]] = field(default_factory=dict)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)

    def __post_init__(self) -> None:
        if not 1.0 <= self.rate_hz <= 2000.0:
            raise ConfigError("rate_hz", f"must be within 1..2000 Hz, got {self.rate_hz}")
        require_positive(
            self,
            (
                "preview_rate_hz",
                "diagnostics_rate_hz",
                "grasp_rate_hz",
                "tracker_timeout_ms",
                "joint_state_timeout_ms",
                "reanchor_gap_ms",
                "clock_tolerance_ms",
                "max_tracker_distance_m",
            ),
        )
