"""The IK server's per-step logic, driven offline from a recording, on recorded time.

For every joint command the recorded IK run published, in ``seq`` order:

1. the tracker frames and joint states the recorder received up to the step's start are fed
   to the server's own Inboxes at their recorded receive times (its validation, ordering,
   leases and hold detection run as they did live);
2. the step's start is the command's ``header.stamp_ns`` less the IK's median step time (its
   diagnostics' ``ik_step`` p50, read from the recording);
3. the tracker frame is the one the command names (``source_seq``), and whether it was fresh
   is read from the command: the IK stamps ``origin_ns`` with the frame's ``origin_ns``
   exactly when it was fresh;
4. ``IkServer._sync_with_robot(t)`` and ``IkServer._step(frame, fresh)`` run as in the live
   loop, and the result is compared with the recorded command.

What the IK does not record, and this reconstructs: which joint state was the latest at each
step (the state that arrived at the recorder and at the IK within the same ~0.1 ms can land on
either side of a step), and each step's exact start time (used for the stall rule,
``reanchor_gap_ms``). Both matter only when the IK restarts from the measured state (start,
resync, re-anchor after a hold or a stall); see ``docs/recording.md``.

``IkServer._check_frame`` reads the wall clock (``now_ns()``); offline it must read the
recorded receive time, so the module's ``now_ns`` is replaced while a run is driven (the
injectable clock in the report's proposed diff would remove that).
"""

from __future__ import annotations

import bisect
import contextlib
import copy
import inspect
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from astro_teleop.common.messages import (
    Diagnostics,
    JointCommand,
    JointState,
    MessageError,
    TrackerFrame,
    decode,
)
from astro_teleop.common.robot_model import RobotModel
from astro_teleop.common.runtime import Received
from astro_teleop.services.ik_server import server as server_module
from astro_teleop.services.ik_server.config import IkServerConfig
from astro_teleop.services.ik_server.server import IkServer
from astro_teleop.services.recorder.reader import Recorded

DEFAULT_STEP_NS = 1_000_000
"""Step time assumed when the recording has no IK diagnostics [ns]."""
ROUNDING_RAD = 1e-12
"""A re-run step this close to its recorded command [rad, rad/s] differs only by the re-run's
own rounding: it continues from the recorded command's exact values."""
LOOK_AHEAD_NS = 1_000_000_000
"""How far past a step's estimated start a frame or state it used is looked for [ns] (one the
IK had before the recorder logged it)."""
RESTART_WINDOW_NS = (20_000_000, 10_000_000)
"""Joint states considered for a restart: received from this long before the previous
command's stamp to this long after the restarting command's [ns] (margins for the recorder
and the IK receiving a state at slightly different times)."""


@dataclass
class StepDiff:
    """One re-run step against its recorded command.

    Attributes:
        seq: the recorded command's ``header.seq``.
        t_ns: its ``header.stamp_ns`` [ns].
        dq_rad: |re-run - recorded| position per joint [rad] (NaN: step not re-run).
        dqdot_rad_s: |re-run - recorded| velocity per joint [rad/s].
        note: why a step could not be re-run, or what the IK did (``restart``...).
    """

    seq: int
    t_ns: int
    dq_rad: np.ndarray
    dqdot_rad_s: np.ndarray
    note: str = ""

    @property
    def max_dq_rad(self) -> float:
        return float(np.max(self.dq_rad)) if self.dq_rad.size else 0.0


@dataclass
class RunResult:
    """Every step of one recorded IK run (``source`` + ``run_id``)."""

    source: str
    run_id: int
    names: list[str]
    steps: list[StepDiff] = field(default_factory=list)
    step_ns: int = DEFAULT_STEP_NS
    restarts: int = 0
    warm_start: bool = False
    """The IK ran before the recording: re-run from its first recorded command."""


@dataclass
class _Attempt:
    """One way of running a step: its result against the recorded command."""

    step: object
    dq_rad: np.ndarray
    restarted: bool
    notes: list[str]
    unrecorded_state: bool = False
    """A restart from a joint state the recorder did not receive."""

    @property
    def max_dq_rad(self) -> float:
        return float(np.max(self.dq_rad)) if self.dq_rad.size else 0.0


def _snapshot(server: IkServer) -> dict[str, object]:
    """What one sync and step change in the server (to try a step another way)."""
    q = server.q_cmd
    return {
        "q_cmd": None if q is None else np.array(q),
        "last_tick_ns": server._last_tick_ns,
        "robot_mode": server._robot_mode,
        "robot_held": server._robot_held.is_set(),
        "tracking": server._tracking,
        "counters": copy.copy(server.counters),
        "last_step": server.last_step,
        "qdot_prev": np.array(server.ik.qdot_prev),
        "failures": server.ik.failures,
        "shaper": {k: copy.copy(v) for k, v in vars(server.shaper).items()},
    }


def _restore(server: IkServer, snap: dict[str, object]) -> None:
    q = snap["q_cmd"]
    server.q_cmd = None if q is None else np.array(q)
    server._last_tick_ns = snap["last_tick_ns"]  # type: ignore[assignment]
    server._robot_mode = snap["robot_mode"]  # type: ignore[assignment]
    if snap["robot_held"]:
        server._robot_held.set()
    else:
        server._robot_held.clear()
    server._tracking = snap["tracking"]  # type: ignore[assignment]
    server.counters = copy.copy(snap["counters"])  # type: ignore[assignment]
    server.last_step = snap["last_step"]
    server.ik.qdot_prev = np.array(snap["qdot_prev"])
    server.ik.failures = snap["failures"]  # type: ignore[assignment]
    vars(server.shaper).update({k: copy.copy(v) for k, v in snap["shaper"].items()})  # type: ignore[union-attr]


class _RecordedClock:
    """``now_ns()`` for the server module while offline: the time being replayed [ns]."""

    def __init__(self) -> None:
        self.t_ns = 0

    def __call__(self) -> int:
        return self.t_ns


@contextlib.contextmanager
def recorded_clock() -> Iterator[_RecordedClock]:
    """Make ``IkServer._check_frame`` read recorded time instead of the wall clock."""
    clock = _RecordedClock()
    original = server_module.now_ns
    server_module.now_ns = clock  # type: ignore[assignment]
    try:
        yield clock
    finally:
        server_module.now_ns = original  # type: ignore[assignment]


def _header_seq(payload: bytes) -> int:
    """``header.seq`` of a recorded joint state, -1 if it does not decode."""
    try:
        return int(decode(payload, JointState).header.seq)
    except MessageError:
        return -1


def arrival_times(inputs: list[Recorded]) -> list[int]:
    """When the IK received each recorded input, estimated [ns].

    The recorder's receive time (``log_time_ns``) is the IK's, give or take the transit,
    while the recorder keeps up; a starved recorder (niced, a core busy) stamps some messages
    tens of ms late (up to 144 ms measured). The publisher's stamp (``publish_time_ns``, the
    header's) plus the topic's usual delay (the median of ``log - publish``, which also takes
    up a constant offset between the two machines' clocks) does not lag. So: the earlier of
    the two."""
    delays: dict[str, list[int]] = {}
    for r in inputs:
        if r.publish_time_ns > 0:
            delays.setdefault(r.topic, []).append(r.log_time_ns - r.publish_time_ns)
    usual = {topic: int(np.median(d)) for topic, d in delays.items()}
    return [
        min(r.log_time_ns, r.publish_time_ns + usual[r.topic])
        if r.publish_time_ns > 0
        else r.log_time_ns
        for r in inputs
    ]


def ik_step_ns(diagnostics: list[Recorded], source: str) -> int:
    """The median ``ik_step`` time the IK ``source`` reported (its last diagnostics) [ns]."""
    best = None
    for rec in diagnostics:
        try:
            d = decode(rec.data, Diagnostics)
        except MessageError:
            continue
        if d.header.source != source:
            continue
        for lat in d.latencies:
            if lat.stage == "ik_step" and lat.count > 0:
                best = int(lat.p50_ms * 1e6)
    return best if best is not None else DEFAULT_STEP_NS


def command_runs(commands: list[Recorded]) -> dict[tuple[str, int], list[JointCommand]]:
    """Recorded joint commands by IK run, each in ``seq`` order (undecodable ones left out)."""
    runs: dict[tuple[str, int], list[JointCommand]] = {}
    for rec in commands:
        try:
            cmd = decode(rec.data, JointCommand)
        except MessageError:
            continue
        runs.setdefault((cmd.header.source, cmd.header.run_id), []).append(cmd)
    for cmds in runs.values():
        cmds.sort(key=lambda c: c.header.seq)
    return runs


class OfflineIk:
    """Re-runs one recorded IK run through a fresh :class:`IkServer`.

    Args:
        config: the IK server config the recorded IK ran with.
        robot: the recorded robot.
        inputs: every recorded ``trackers`` and ``joint_state`` message, in log-time order.
        follow_recorded: after each step, continue from the *recorded* command (position and
            velocity) instead of the re-run's own: every step is then compared on the same
            state (the regression view of ``--compare``), and one difference does not carry on.
    """

    def __init__(
        self,
        config: IkServerConfig,
        robot: RobotModel,
        inputs: list[Recorded],
        trackers_topic: str,
        follow_recorded: bool = False,
        tolerance_rad: float = 1e-9,
        search: bool = True,
    ) -> None:
        self.config = config
        self.robot = robot
        arrivals = arrival_times(inputs)
        order = sorted(range(len(inputs)), key=arrivals.__getitem__)
        self.inputs = [inputs[k] for k in order]
        self._times = [arrivals[k] for k in order]
        """When the IK received each input, estimated (:func:`arrival_times`) [ns], sorted."""
        self._state_seqs = [
            -1 if r.topic == trackers_topic else _header_seq(r.data) for r in self.inputs
        ]
        """``header.seq`` of each joint-state input (-1: a frame, or not decodable)."""
        self.trackers_topic = trackers_topic
        self.follow_recorded = follow_recorded
        self.tolerance_rad = tolerance_rad
        self.search = search

    def run(self, commands: list[JointCommand], step_ns: int) -> RunResult:
        first = commands[0].header
        result = RunResult(first.source, first.run_id, list(commands[0].names), step_ns=step_ns)
        server = IkServer(self.config, self.robot)
        frames: dict[int, list[Received[TrackerFrame]]] = {}
        used: set[int] = set()
        start = bisect.bisect_left(self._times, first.stamp_ns - int(1e9))
        i = start
        with recorded_clock() as clock:

            def feed(k: int) -> None:
                rec, t_ns = self.inputs[k], self._times[k]
                used.add(k)
                clock.t_ns = t_ns
                if rec.topic == self.trackers_topic:
                    got = server.trackers.receive(rec.data, t_ns, rec.topic)
                    if got is not None:
                        frames.setdefault(got.msg.header.seq, []).append(got)
                else:
                    server.joint_state.receive(rec.data, t_ns, rec.topic)

            prev: JointCommand | None = None
            unknown_anchors: set[str] = set()
            for n, cmd in enumerate(commands):
                t_start = cmd.header.stamp_ns - step_ns
                named = cmd.state_seq  # the joint state the step started from (-1: none)
                while i < len(self.inputs) and self._times[i] <= t_start:
                    if named >= 0 and self._state_seqs[i] > named:
                        break  # the IK had not accepted it yet: it waits for a later step
                    if i not in used:
                        feed(i)
                    i += 1
                if named >= 0:  # it arrived later than estimated: look ahead for it
                    ahead = bisect.bisect_right(self._times, t_start + LOOK_AHEAD_NS)
                    for k in range(i, ahead):
                        if 0 <= self._state_seqs[k] <= named and k not in used:
                            feed(k)
                if n == 0 and cmd.header.seq > 0:
                    # The IK ran before the recording: continue from its first recorded
                    # command. Its task anchors (set when each task engaged) are unknown.
                    clock.t_ns = t_start
                    if server._sync_with_robot(t_start):
                        _warm_start(server, cmd)
                        unknown_anchors = {"(all engaged tasks)"}
                        result.warm_start = True
                    prev = cmd
                    continue
                frame = None
                if cmd.source_seq >= 0:
                    frame = self._frame(server, frames, cmd.source_seq)
                    if frame is None:  # the IK had it before the recorder: look ahead
                        for k in range(
                            i, bisect.bisect_right(self._times, t_start + LOOK_AHEAD_NS)
                        ):
                            if self.inputs[k].topic == self.trackers_topic and k not in used:
                                feed(k)
                                frame = self._frame(server, frames, cmd.source_seq)
                                if frame is not None:
                                    break
                    if frame is None:
                        result.steps.append(_skipped(cmd, "tracker frame not recorded"))
                        prev = self._carry(server, cmd, t_start)
                        continue
                fresh = frame is not None and cmd.header.origin_ns == frame.header.origin_ns
                before = _snapshot(server)
                clock.t_ns = t_start
                attempt = self._attempt(server, cmd, prev, frame, fresh, t_start, None)
                if attempt is None:
                    result.steps.append(_skipped(cmd, "no joint state at this step"))
                    prev = self._carry(server, cmd, t_start)
                    continue
                if prev is not None and prev.header.seq != cmd.header.seq - 1:
                    lost = cmd.header.seq - prev.header.seq - 1
                    why = f"{lost} command(s) before it not recorded (IK state unknown)"
                    result.steps.append(_skipped(cmd, why))
                    prev = self._carry(server, cmd, t_start)
                    continue
                if attempt.max_dq_rad > self.tolerance_rad and self.search:
                    # The step's start time is estimated: a stall (reanchor_gap_ms) or a hold
                    # seen one tick earlier or later flips the restart decision. Take the
                    # other decision if, and only if, it reproduces the recorded command.
                    first_try = _snapshot(server)
                    _restore(server, before)
                    other = self._attempt(
                        server, cmd, prev, frame, fresh, t_start, not attempt.restarted
                    )
                    if other is not None and other.max_dq_rad <= self.tolerance_rad:
                        other.notes.append("restart decision as recorded (start time estimated)")
                        attempt = other
                    else:
                        _restore(server, first_try)
                if attempt.unrecorded_state and attempt.max_dq_rad > self.tolerance_rad:
                    why = "restart from a joint state not in the recording"
                    result.steps.append(_skipped(cmd, why))
                    result.restarts += 1
                    unknown_anchors = set()
                    prev = self._carry(server, cmd, t_start)
                    continue
                notes = attempt.notes
                if attempt.restarted:
                    result.restarts += 1
                    unknown_anchors = set()
                step = attempt.step
                if unknown_anchors:
                    engaged = set(server.shaper.targets)
                    if unknown_anchors == {"(all engaged tasks)"}:
                        unknown_anchors = engaged
                    else:
                        unknown_anchors &= engaged
                    if unknown_anchors:
                        notes.append("anchored before the recording")
                result.steps.append(
                    StepDiff(
                        seq=cmd.header.seq,
                        t_ns=cmd.header.stamp_ns,
                        dq_rad=attempt.dq_rad,
                        dqdot_rad_s=np.abs(step.qdot - np.asarray(cmd.velocity_rad_s)),
                        note="; ".join(notes),
                    )
                )
                prev = cmd
                if self.follow_recorded or (
                    result.steps[-1].max_dq_rad <= ROUNDING_RAD
                    and float(np.max(result.steps[-1].dqdot_rad_s, initial=0.0)) <= ROUNDING_RAD
                ):
                    # Within rounding of the recorded command, which holds the IK's own state
                    # bit for bit (float64 on the wire): continue from those bits. The ulps
                    # the re-run adds (its dt is recovered to a few ulps in a few steps) would
                    # otherwise flip a threshold of the limits' braking logic later on (1e-14
                    # rad moved a step by 1.6e-4 rad at a joint limit's envelope).
                    _follow(server, cmd)
        return result

    def _attempt(
        self,
        server: IkServer,
        cmd: JointCommand,
        prev: JointCommand | None,
        frame: TrackerFrame | None,
        fresh: bool,
        t_start: int,
        restart: bool | None,
    ) -> _Attempt | None:
        """Sync with the robot and step, as the live loop does; ``restart`` forces the restart
        decision (None: the server decides on the estimated start time). None: no state."""
        restarts_before = _restarts(server)
        was_none = server.q_cmd is None
        held = server._robot_held.is_set()
        if restart is False:
            server._robot_held.clear()  # a hold seen one tick later
            server._last_tick_ns = t_start  # no stall
        if not server._sync_with_robot(t_start):
            return None
        if restart is False and held:
            server._robot_held.set()
        restarted = was_none or _restarts(server) != restarts_before
        notes = []
        if restart is True and not restarted:
            server.shaper.reset()
            server.counters.reanchors += 1
            restarted = True
        if restarted:
            # Which joint state was the latest at this step is not on the wire: the one the
            # recorded command starts from (within a few ms of the estimate).
            chosen = self._restart_state(t_start, cmd, prev)
            why = "the latest state fed: none recorded near it"
            unrecorded = chosen is None
            if chosen is not None:
                server.q_cmd, v_meas, why, residual = chosen
                server.ik.reset_motion(v_meas)
                unrecorded = residual > self.tolerance_rad
            notes.append(f"restart from measured state ({why})")
        else:
            unrecorded = False
        consecutive = prev is not None and prev.header.seq == cmd.header.seq - 1
        if restarted or not consecutive:
            q0 = np.asarray(server.q_cmd, dtype=float)
        else:
            q0 = np.asarray(prev.position_rad, dtype=float)  # type: ignore[union-attr]
        step = _run_step(server, frame, fresh, self._dt_s(cmd, q0, prev))
        dq = np.abs(np.asarray(server.q_cmd) - np.asarray(cmd.position_rad))
        return _Attempt(step, dq, restarted, notes, unrecorded)

    def _restart_state(
        self, t_start: int, cmd: JointCommand, prev: JointCommand | None
    ) -> tuple[np.ndarray, np.ndarray, str, float] | None:
        """The measured state a restart started from, and its residual [rad].

        The step began after the previous command was published and before this one, so the
        state was the latest at some instant in between: among the joint states received from
        ``RESTART_WINDOW_NS[0]`` before the previous command to ``[1]`` after this one, the
        one from which the recorded command is one integration step along its own velocity
        (residual ~1e-16 for the right one; a larger one: that state was not recorded). A
        command that names its state (``state_seq``, IK servers since it was added) leaves
        only that one to check."""
        since = prev.header.stamp_ns if prev is not None else t_start
        lo = bisect.bisect_left(self._times, since - RESTART_WINDOW_NS[0])
        hi = bisect.bisect_right(self._times, cmd.header.stamp_ns + RESTART_WINDOW_NS[1])
        q_rec = np.asarray(cmd.position_rad, dtype=float)
        qdot = np.asarray(cmd.velocity_rad_s, dtype=float)
        named = cmd.state_seq
        if named >= 0:  # the command names it: only that one, wherever the recorder logged it
            lo = bisect.bisect_left(self._times, since - LOOK_AHEAD_NS)
            hi = bisect.bisect_right(self._times, cmd.header.stamp_ns + LOOK_AHEAD_NS)
        best: tuple[float, np.ndarray, np.ndarray] | None = None
        n = 0
        for k in range(lo, hi):
            rec = self.inputs[k]
            if rec.topic == self.trackers_topic or (named >= 0 and self._state_seqs[k] != named):
                continue
            try:
                st = decode(rec.data, JointState)
            except MessageError:
                continue
            if list(st.names) != list(self.robot.joint_names):
                continue
            n += 1
            q = np.clip(np.asarray(st.position_rad), self.robot.q_lower, self.robot.q_upper)
            dt = self._dt_s(cmd, q, None)
            residual = float(np.max(np.abs(q_rec - q - qdot * dt)))
            if best is None or residual < best[0]:
                best = (residual, q, np.asarray(st.velocity_rad_s, dtype=float))
        if best is None:
            return None
        return best[1], best[2], f"state chosen among {n}, residual {best[0]:.1e} rad", best[0]

    @staticmethod
    def _carry(server: IkServer, cmd: JointCommand, t_start: int) -> JointCommand | None:
        """After a step that could not be re-run (its input was not recorded): take the
        recorded command as that step's result and continue from it, so the steps after it
        stay comparable. That step ran at ``t_start`` [ns] (estimated): the stall rule of the
        next step counts from it, not from the last step re-run before the gap."""
        if server.q_cmd is None:
            return None
        _follow(server, cmd)
        server._last_tick_ns = t_start
        return cmd

    def _dt_s(self, cmd: JointCommand, q0: np.ndarray, prev: JointCommand | None) -> float:
        """The step's integration time, recovered from the recording [s].

        The IK integrates ``q = q0 + qdot dt`` over the time since its previous step (clipped
        to [STEP_MIN_GAP_PERIODS, 1] periods), which is not on the wire; the recorded command
        gives it back exactly (to ~1e-12 relative): ``dt = (q - q0) . qdot / |qdot|^2``, with
        ``q0`` the previous recorded command (or the measured state the IK restarted from).
        At rest (``qdot`` = 0) the stamps' difference is used; it then changes nothing but the
        limits' look-ahead."""
        period = 1.0 / self.config.rate_hz
        lo = getattr(server_module, "STEP_MIN_GAP_PERIODS", 1.0) * period
        qdot = np.asarray(cmd.velocity_rad_s, dtype=float)
        n2 = float(qdot @ qdot)
        if n2 > 1e-18 and q0.shape == qdot.shape:
            q_rec = np.asarray(cmd.position_rad, dtype=float)
            dt = float((q_rec - q0) @ qdot) / n2
            for bound in (lo, period):
                if abs(dt - bound) <= 1e-9 * period:
                    dt = bound
            return _exact_dt(q0, qdot, q_rec, min(max(dt, lo), period))
        elif prev is not None:
            dt = (cmd.header.stamp_ns - prev.header.stamp_ns) * 1e-9
        else:
            dt = period
        # The IK's dt is exactly a clip bound when its loop was on time or woke early: the
        # fit is within ~1e-16 relative of it, and the bound itself is what it integrated with.
        for bound in (lo, period):
            if abs(dt - bound) <= 1e-9 * period:
                return bound
        return min(max(dt, lo), period)

    @staticmethod
    def _frame(
        server: IkServer, frames: dict[int, list[Received[TrackerFrame]]], seq: int
    ) -> TrackerFrame | None:
        """The accepted frame ``seq`` of the operator the IK follows (its lease holder)."""
        candidates = frames.get(seq, [])
        holder = server.trackers.lease.holder if server.trackers.lease is not None else None
        for rec in reversed(candidates):
            h = rec.msg.header
            if holder is None or (h.source, h.run_id) == holder:
                return rec.msg
        return candidates[-1].msg if candidates else None


def _run_step(server: IkServer, frame: TrackerFrame | None, fresh: bool, dt_s: float):
    """``IkServer._step`` with the step's ``dt_s`` where it takes one (IK servers before the
    wake-on-frame loop always stepped one period)."""
    if "dt_s" in inspect.signature(server._step).parameters:
        return server._step(frame, fresh, dt_s)
    return server._step(frame, fresh)


EXACT_DT_ULPS = 2048
"""Floats either side of the fitted dt searched for the one that integrates exactly."""


def _exact_dt(q0: np.ndarray, qdot: np.ndarray, q_rec: np.ndarray, dt: float) -> float:
    """The float ``dt`` nearest the fit for which ``q0 + qdot * dt`` (IEEE doubles, as
    ``pin.integrate`` computes it for revolute joints) is the recorded ``q_rec`` bit for bit;
    the fit itself when no float within :data:`EXACT_DT_ULPS` is. The residual error of the
    fit is a few hundred ulps: harmless for the positions, but the collision barrier's
    non-smooth distances can amplify it over many steps."""
    if np.array_equal(q0 + qdot * dt, q_rec):
        return dt
    base = np.array([dt]).view(np.int64)[0]
    candidates = (base + np.arange(-EXACT_DT_ULPS, EXACT_DT_ULPS + 1)).view(np.float64)
    exact = np.flatnonzero(np.all(q0[None, :] + qdot[None, :] * candidates[:, None] == q_rec, 1))
    if exact.size == 0:
        return dt
    return float(candidates[exact[np.argmin(np.abs(exact - EXACT_DT_ULPS))]])


def _follow(server: IkServer, cmd: JointCommand) -> None:
    """Continue from the recorded command: position and velocity (acceleration limit)."""
    server.q_cmd = np.asarray(cmd.position_rad, dtype=float)
    server.ik.qdot_prev = np.asarray(cmd.velocity_rad_s, dtype=float)


def _warm_start(server: IkServer, cmd: JointCommand) -> None:
    """State of an IK that had just published ``cmd``: it commands on from there."""
    _follow(server, cmd)
    server._tracking = bool(np.any(np.asarray(cmd.velocity_rad_s) != 0.0))


def _restarts(server: IkServer) -> tuple[int, int]:
    return server.counters.resyncs, server.counters.reanchors


def _skipped(cmd: JointCommand, why: str) -> StepDiff:
    n = len(cmd.position_rad)
    return StepDiff(
        cmd.header.seq, cmd.header.stamp_ns, np.full(n, np.nan), np.full(n, np.nan), why
    )
