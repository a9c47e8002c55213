"""The IK server: trackers + joint state in, joint commands, grasp commands and previews out.

Each control period (``rate_hz``, default 250 Hz), and at once when a new tracker frame
arrives (steps at least a quarter period apart, each over the time since the previous one), it
takes the latest tracker frame and joint state, turns them into task targets (:mod:`.targets`:
deadman, clutch, hand-offset lock), runs one IK step from the configuration it commanded last,
and publishes the result. It starts (and restarts after the robot diverged from what it
commanded, after any hold of the bridge or a stall of its own loop) from the measured joint
state, so it never commands a jump nor catches up on a gap.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import zenoh

from astro_teleop.common.config import ConfigError
from astro_teleop.common.messages import (
    Diagnostics,
    DropCounter,
    GraspCommand,
    GraspIntent,
    IkPreview,
    JointCommand,
    JointState,
    MessageError,
    PairDistance,
    SequenceCounter,
    TaskTarget,
    TrackerFrame,
    now_ns,
)
from astro_teleop.common.node import Output, ServiceNode
from astro_teleop.common.robot_model import RobotModel
from astro_teleop.common.rotations import se3_to_pose
from astro_teleop.common.runtime import (
    Inbox,
    LatencyStats,
    LivelinessWatch,
    RateLoop,
    Received,
)
from astro_teleop.services.ik_server.config import IkServerConfig
from astro_teleop.services.ik_server.ik import TeleopIk
from astro_teleop.services.ik_server.targets import TargetShaper, TaskBinding

log = logging.getLogger("astro_teleop.ik")

OPERATOR_GROUPS = ("left_arm", "right_arm", "head", "torso")


def task_bindings(robot: RobotModel, clutch_groups: dict[str, list[str]]) -> list[TaskBinding]:
    """One binding per tracker-driven robot task: its tracker and its operator joint set.

    The robot config names both (``tasks.<name>.tracker`` / ``.group``); ``clutch_groups`` (IK
    server config) may regroup tasks. Tasks without a tracker (posture) are always active.
    """
    tasks = {name: t for name, t in robot.config.tasks.items() if t.tracker}
    group_of: dict[str, str] = {name: t.group for name, t in tasks.items()}
    for group, names in clutch_groups.items():
        if group not in OPERATOR_GROUPS:
            raise ConfigError(
                f"clutch_groups.{group}",
                f"unknown joint set; valid choices: {', '.join(OPERATOR_GROUPS)}",
            )
        for name in names:
            if name not in tasks:
                raise ConfigError(
                    f"clutch_groups.{group}",
                    f"unknown task {name!r}; valid tasks: {', '.join(tasks)}",
                )
            group_of[name] = group
    return [
        TaskBinding(task=name, tracker=t.tracker, group=group_of[name]) for name, t in tasks.items()
    ]


def hand_tasks(robot: RobotModel) -> tuple[str, str] | None:
    """(left, right) hand task names for the hand-offset lock, if the robot has both."""
    hands = robot.config.hands
    left, right = hands.get("left"), hands.get("right")
    if left is None or right is None or not left.task or not right.task:
        return None
    return left.task, right.task


STEP_MIN_GAP_PERIODS = 0.25
"""A tracker frame wakes the loop early, but steps are at least this many periods apart."""


@dataclass
class IkServerCounters:
    steps: int = 0
    ik_failures: int = 0
    resyncs: int = 0
    reanchors: int = 0
    restarts: int = 0
    holds: int = 0
    deadline_misses: int = 0
    """Control periods the loop missed altogether (a step or a stall longer than a period)."""


class CurrentPoses(Mapping[str, pin.SE3]):
    """Each task frame's base-frame pose at ``q`` (:meth:`TeleopIk.task_poses`), computed on
    first access: the shaper reads them only when a task (re-)anchors or the lock engages, so
    the other steps save the forward kinematics."""

    def __init__(self, ik: TeleopIk, q: np.ndarray) -> None:
        self._ik, self._q = ik, q
        self._poses: dict[str, pin.SE3] | None = None

    def _all(self) -> dict[str, pin.SE3]:
        if self._poses is None:
            self._poses = self._ik.task_poses(self._q)
        return self._poses

    def __getitem__(self, task: str) -> pin.SE3:
        return self._all()[task]

    def __iter__(self) -> Iterator[str]:
        return iter(self._all())

    def __len__(self) -> int:
        return len(self._all())


class IkServer:
    """The IK server's main loop; ``run(stop)`` until ``stop`` is set."""

    def __init__(self, config: IkServerConfig, robot: RobotModel) -> None:
        self.config = config
        self.robot = robot
        self.keys = config.network.keys()
        self.dt_s = 1.0 / config.rate_hz
        self.ik = TeleopIk(robot, dt_s=self.dt_s)
        self.bindings = task_bindings(robot, config.clutch_groups)
        self.shaper = TargetShaper(self.bindings, hand_tasks(robot))
        self.hand_lock_task = robot.config.hand_lock_task
        self.grasp_types = list(robot.config.grasp_types)
        self.drops = DropCounter()
        names = list(robot.joint_names)
        # One operator (the tracker publisher run being followed) and one robot (the bridge run
        # it commands), each by lease: held until silent for the matching staleness timeout.
        self.alive = LivelinessWatch()
        self.trackers: Inbox[TrackerFrame] = Inbox(
            TrackerFrame,
            self.drops,
            self._check_frame,
            lease_expiry_ns=int(config.tracker_timeout_ms * 1e6),
            holder_alive=self.alive.alive,
        )
        self.joint_state: Inbox[JointState] = Inbox(
            JointState,
            self.drops,
            lambda m: _check_names(m.names, names),
            on_message=self._on_joint_state,
            lease_expiry_ns=int(config.joint_state_timeout_ms * 1e6),
            holder_alive=self.alive.alive,
        )
        self._robot_held = threading.Event()
        """Set when the robot's bridge went from ``following`` to anything else (a hold)."""
        self._robot_mode = ""
        self._last_tick_ns: int | None = None
        self._commanded_tracker_seq: int | None = None
        self._state_seq = -1
        """``header.seq`` of the joint state the current step started from."""
        self.latency = LatencyStats()
        self.counters = IkServerCounters()
        self.realtime: dict[str, str] = {}
        """What each real-time measure did at the process's start (``apply_realtime``)."""
        self.q_cmd: np.ndarray | None = None
        self._tracking = False
        self._last_tracker_seq = -1
        self.last_step = None
        self.ready = threading.Event()
        self._node: ServiceNode | None = None

    def _check_frame(self, frame: TrackerFrame) -> None:
        """What the codec cannot know: the robot's grasp types, the sanity radius, the clock."""
        for i, g in enumerate(frame.operator.grasps):
            if g.grasp_type not in self.grasp_types:
                raise MessageError(
                    f"operator.grasps[{i}].grasp_type",
                    f"{g.grasp_type!r} not one of {self.grasp_types}",
                    "unknown_grasp_type",
                )
        radius = self.config.max_tracker_distance_m
        for i, t in enumerate(frame.trackers):
            r = math.hypot(*t.pose.position_m)
            if r > radius:
                raise MessageError(
                    f"trackers[{i}].pose.position_m",
                    f"{r:.3g} m from the robot base (max_tracker_distance_m = {radius:g})",
                    "position_out_of_range",
                )
        now = now_ns()
        newest_ok = now + int(self.config.clock_tolerance_ms * 1e6)
        oldest_ok = now - int(self.config.tracker_timeout_ms * 1e6)
        h = frame.header
        sensed = [t.sensed_ns for t in frame.trackers]
        if (
            oldest_ok <= min(h.stamp_ns, h.origin_ns, *sensed)
            and max(h.stamp_ns, h.origin_ns, *sensed) <= newest_ok
        ):
            return
        stamps = [("header.stamp_ns", h.stamp_ns), ("header.origin_ns", h.origin_ns)]
        stamps += [(f"trackers[{i}].sensed_ns", t_ns) for i, t_ns in enumerate(sensed)]
        for where, t_ns in stamps:
            if t_ns > newest_ok:
                raise MessageError(
                    where,
                    f"{(t_ns - now) * 1e-6:.1f} ms in the future (clock_tolerance_ms = "
                    f"{self.config.clock_tolerance_ms:g}): are the machines' clocks in sync?",
                    "from_the_future",
                )
            if t_ns < oldest_ok:
                raise MessageError(
                    where,
                    f"{(now - t_ns) * 1e-6:.1f} ms old (tracker_timeout_ms = "
                    f"{self.config.tracker_timeout_ms:g})",
                    "too_old",
                )

    def _on_joint_state(self, rec: Received[JointState]) -> None:
        """Every accepted state, on Zenoh's thread: catch a hold even if it lasted one tick."""
        if self._robot_mode == "following" and rec.msg.mode != "following":
            self._robot_held.set()
        self._robot_mode = rec.msg.mode

    def _tracker_age_ns(self, rec: Received[TrackerFrame], t_ns: int) -> int:
        """A frame's age: since it arrived and since its oldest valid pose was sensed [ns]."""
        sensed = [t.sensed_ns for t in rec.msg.trackers if t.valid]
        return max(t_ns - rec.received_ns, t_ns - min(sensed, default=rec.msg.header.origin_ns))

    # ------------------------------------------------------------------ main loop
    def run(self, session: zenoh.Session, stop: threading.Event) -> None:
        k = self.keys
        with ServiceNode(
            session,
            k,
            "ik",
            self.config.diagnostics_rate_hz,
            alive=self.alive,
            tls=self.config.zenoh.tls,
        ) as node:
            node.subscribe(k.trackers, self.trackers)
            node.subscribe(k.joint_state, self.joint_state)
            self._node = node
            source = f"ik/{self.config.network.instance}"
            self._serve(
                stop,
                Output(node.publisher(k.joint_command), SequenceCounter(source)),
                Output(node.publisher(k.grasp_command), SequenceCounter(source)),
                Output(node.publisher(k.ik_preview, express=False), SequenceCounter(source)),
                SequenceCounter(source),
            )

    def _serve(
        self,
        stop: threading.Event,
        commands: Output,
        grasp_commands: Output,
        previews: Output,
        diag_seq: SequenceCounter,
    ) -> None:
        node = self._node
        if node is None:
            raise RuntimeError("_serve runs inside run(), which opens the service node")
        node.announce()
        log.info(
            "IK server for %s at %.0f Hz on %s",
            self.robot.config.name,
            self.config.rate_hz,
            self.keys.root,
        )
        loop = RateLoop(self.config.rate_hz, stop)
        next_prev = next_grasp = 0.0
        last_grasps: list[GraspIntent] | None = None
        while not stop.is_set():
            # A new tracker frame is acted on when it arrives, not at the next fixed tick.
            self.counters.deadline_misses += loop.tick(
                wake=self.trackers.event, min_gap_s=STEP_MIN_GAP_PERIODS * self.dt_s
            )
            dt_s = min(max(loop.last_dt_s, STEP_MIN_GAP_PERIODS * self.dt_s), self.dt_s)
            t_start = now_ns()
            self.trackers.event.clear()  # before reading: a frame arriving now wakes the next
            frame_rec = self.trackers.latest()
            frame = frame_rec.msg if frame_rec else None
            if not self._sync_with_robot(t_start):
                continue
            fresh = (
                frame_rec is not None
                and self._tracker_age_ns(frame_rec, t_start) < self.config.tracker_timeout_ms * 1e6
            )
            if frame_rec is not None and frame_rec.msg.header.seq != self._last_tracker_seq:
                self._last_tracker_seq = frame_rec.msg.header.seq
                self.latency.add_ns(
                    "trackers->ik", frame_rec.msg.header.stamp_ns, frame_rec.received_ns
                )
                self.latency.add_ns(
                    "sensed->ik", frame_rec.msg.header.origin_ns, frame_rec.received_ns
                )
            step = self._step(frame, fresh, dt_s)
            t_done = now_ns()
            origin = frame.header.origin_ns if (frame is not None and fresh) else t_done
            commands.pub.put(
                JointCommand(
                    header=commands.seq.next(origin_ns=origin),
                    names=list(self.robot.joint_names),
                    position_rad=self.q_cmd.tolist(),  # type: ignore[union-attr]
                    velocity_rad_s=step.qdot.tolist(),
                    source_seq=frame.header.seq if frame is not None else -1,
                    state_seq=self._state_seq,
                )
            )
            self.latency.add_ns("ik_step", t_start, t_done)
            if frame is not None and fresh and self._commanded_tracker_seq != frame.header.seq:
                # The first command from this frame: tracker sensed -> joint_command sent, and
                # how long the frame waited for its step.
                self._commanded_tracker_seq = frame.header.seq
                self.latency.add_ns("sensed->command", origin, now_ns())
                self.latency.add_ns("received->step", frame_rec.received_ns, t_start)
                self.latency.add_ns("step->sent", t_done, now_ns())
            now = time.monotonic()
            grasps = self._grasps(frame)
            if grasps is not None and (grasps != last_grasps or now >= next_grasp):
                grasp_commands.pub.put(
                    GraspCommand(header=grasp_commands.seq.next(origin_ns=origin), grasps=grasps)
                )
                last_grasps, next_grasp = grasps, now + 1.0 / self.config.grasp_rate_hz
            if now >= next_prev:
                previews.pub.put(self._preview(previews.seq, frame, step, origin))
                next_prev = now + 1.0 / self.config.preview_rate_hz
            if node.diagnostics_due():
                node.diagnostics.put(self._diagnostics(diag_seq, loop.rate.hz))

    def _sync_with_robot(self, t_ns: int) -> bool:
        """Start from, or resynchronise on, the measured state; False while there is none."""
        rec = self.joint_state.latest()
        # A bridge that stops says so in its last states (mode "disconnected"): nothing to
        # command. Silence for longer than the timeout is a loss.
        gone = rec is not None and rec.msg.mode == "disconnected"
        if (
            rec is None
            or gone
            or (t_ns - rec.received_ns) > self.config.joint_state_timeout_ms * 1e6
        ):
            if self.q_cmd is not None:
                log.log(
                    logging.INFO if gone else logging.WARNING,
                    "joint state %s: stopping commands until it returns",
                    "ended (robot bridge disconnected)" if gone else "lost",
                )
                self.q_cmd = None
                self.shaper.reset()
            return False
        q_meas = np.asarray(rec.msg.position_rad)
        self._state_seq = rec.msg.header.seq
        gap_ns = 0 if self._last_tick_ns is None else t_ns - self._last_tick_ns
        self._last_tick_ns = t_ns
        held = self._robot_held.is_set()
        if held:
            self._robot_held.clear()
        if self.q_cmd is not None and (held or gap_ns > self.config.reanchor_gap_ms * 1e6):
            # The robot held (watchdog, fault, lost commander) or this loop stalled: what the
            # operator did meanwhile is not caught up on; restart from where the robot is.
            self.counters.reanchors += 1
            log.log(
                logging.INFO if held else logging.WARNING,
                "%s: restarting from the measured state, re-anchoring",
                f"robot {rec.msg.mode}" if held else f"IK loop stalled {gap_ns * 1e-6:.0f} ms",
            )
            self.q_cmd = np.clip(q_meas, self.robot.q_lower, self.robot.q_upper)
            self.shaper.reset()
            self.ik.reset_motion(np.asarray(rec.msg.velocity_rad_s))
        elif self.q_cmd is None:
            self.q_cmd = np.clip(q_meas, self.robot.q_lower, self.robot.q_upper)
            self.shaper.reset()
            self.ik.reset_motion(np.asarray(rec.msg.velocity_rad_s))
            self.ready.set()
            self.counters.restarts += 1
            log.info("starting from the measured joint state")
        elif np.abs(self.q_cmd - q_meas).max() > self.config.resync_threshold_rad:
            # Continue from where the robot is. If it is still following, it only lags (its
            # acceleration limit): keep the anchors, so the operator's mapping does not drift.
            # If it held (watchdog, fault), re-anchor: it resumes from where it stopped.
            self.counters.resyncs += 1
            following = rec.msg.mode == "following"
            log.log(
                logging.INFO if following else logging.WARNING,
                "commanded and measured joints diverged (robot %s): restarting from the "
                "measured state%s",
                rec.msg.mode,
                "" if following else ", re-anchoring",
            )
            self.q_cmd = np.clip(q_meas, self.robot.q_lower, self.robot.q_upper)
            if not following:
                self.shaper.reset()
            self.ik.reset_motion(np.asarray(rec.msg.velocity_rad_s))
        return True

    def _step(self, frame: TrackerFrame | None, fresh: bool, dt_s: float | None = None):
        """One IK step over ``dt_s`` [s] (default: one control period) from ``q_cmd``."""
        q = self.q_cmd
        targets = self.shaper.update(frame, CurrentPoses(self.ik, q), fresh)
        relative = self.shaper.locked_relative
        if relative is not None and self.hand_lock_task:
            targets = {**targets, self.hand_lock_task: relative}
        if not targets:
            self.counters.holds += 1
            if self._tracking:
                # Deadman released / everything unclutched: the command stops at once (the
                # bridge brakes the robot within its own limits), not by an acceleration ramp.
                self.ik.reset_motion()
        self._tracking = bool(targets)
        step = self.ik.step(q, targets, self.dt_s if dt_s is None else dt_s)
        if not step.ok:
            self.counters.ik_failures += 1
        self.counters.steps += 1
        self.q_cmd = step.q_next
        self.latency.add("ik_solve", step.solve_time_s * 1e3)
        self.last_step = step
        return step

    def _grasps(self, frame: TrackerFrame | None) -> list[GraspIntent] | None:
        if frame is None or not frame.operator.calibrated:
            return None
        return [
            GraspIntent(side=g.side, grasp_type=g.grasp_type, closure=min(1.0, max(0.0, g.closure)))
            for g in frame.operator.grasps
        ]

    def _preview(
        self, seq: SequenceCounter, frame: TrackerFrame | None, step, origin: int
    ) -> IkPreview:
        targets = [
            TaskTarget(task=name, pose=se3_to_pose(T), error=float(step.task_errors.get(name, 0.0)))
            for name, T in self.shaper.targets.items()
        ]
        return IkPreview(
            header=seq.next(origin_ns=origin),
            names=list(self.robot.joint_names),
            position_rad=self.q_cmd.tolist(),  # type: ignore[union-attr]
            targets=targets,
            near_pairs=[
                PairDistance(a=a, b=b, distance_m=float(d)) for a, b, d in step.active_pairs
            ],
            operator=frame.operator
            if frame is not None
            else IkPreview.__dataclass_fields__["operator"].default_factory(),
        )

    def _diagnostics(self, seq: SequenceCounter, rate_hz: float) -> Diagnostics:
        c = self.counters
        step = self.last_step
        counters = {
            "steps": c.steps,
            "ik_failures": c.ik_failures,
            "resyncs": c.resyncs,
            "reanchors": c.reanchors,
            "restarts": c.restarts,
            "hold_steps": c.holds,
            "deadline_misses": c.deadline_misses,
            "dropped_total": self.drops.total,
        }
        counters.update(self.drops.counters())
        counters.update(self.joint_state.counters())
        counters.update(self.trackers.counters())
        values = {
            "active_pairs": float(len(step.active_pairs)) if step else 0.0,
            "min_distance_m": float(step.min_distance_m) if step else float("nan"),
            "hand_lock": float(self.shaper.locked),
            "active_tasks": float(len(self.shaper.targets)),
        }
        if step is not None:  # the barrier pairs in range, by name: "pair:<a>/<b>" -> [m]
            values.update({f"pair:{a}/{b}": float(d) for a, b, d in step.active_pairs})
        values = {k: v for k, v in values.items() if np.isfinite(v)}
        status = (
            "waiting for joint state"
            if self.q_cmd is None
            else (
                f"tracking {len(self.shaper.targets)} tasks" if self.shaper.targets else "holding"
            )
        )
        leases = (
            f"operator: {self.trackers.lease_status()}, robot: {self.joint_state.lease_status()}"
        )
        return Diagnostics(
            header=seq.next(),
            service="ik",
            rate_hz=rate_hz,
            latencies=self.latency.summary(),
            counters=counters,
            values=values,
            status=f"{status}; {leases}",
            leases=self._node.leases() if self._node is not None else {},
        )


def _check_names(names: list[str], expected: list[str]) -> None:
    if names != expected:
        raise MessageError("names", f"joint names {names} differ from the robot's {expected}")


def pose_error(A: pin.SE3, B: pin.SE3) -> tuple[float, float]:
    """Distance between two poses: ([m], [rad])."""
    d = A.inverse() * B
    return float(np.linalg.norm(d.translation)), float(np.linalg.norm(pin.log3(d.rotation)))
