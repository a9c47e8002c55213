"""A hostile client on the robot's network cannot move the robot nor lock the operator out.

The legit chain runs as processes (router in this process, gateway, IK server, bridge), the
operator holding still (deadman released), so the robot must not move. The test then publishes
what an outside client can, over loopback Zenoh with msgpack, and asserts on the real
``joint_state`` that nothing moved and on ``diagnostics`` that each rejection was counted with
its reason. Rows of issue 8's table (the WebXR, flood and memory rows have their own tests).
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import numpy as np
import pytest
from netutil import loopback_router, peer_config
from stackutil import CLI, interrupt_and_wait, spawn

from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import (
    ControllerInput,
    Diagnostics,
    DropCounter,
    GraspCommand,
    GraspIntent,
    Header,
    JointCommand,
    JointState,
    OperatorState,
    TrackerFrame,
    encode,
    now_ns,
)
from astro_teleop.common.runtime import Inbox
from astro_teleop.common.zenoh_session import open_session

ATTACK_S = 1.0  # [s] each attack lasts this long
LIMITED_COUNTED = 50
"""Of an attack's 250 messages on a key with an ingress rate limit (trackers, grasp_command),
at least this many reach the service and are counted: on a loaded machine Zenoh batches the
attacker's puts, and the limit lets one per batch through (95 of 250 seen at load 11)."""
MOVED_RAD = 1e-3  # more than this on any joint is "the robot moved"


@dataclass
class Watch:
    """The robot as it really is, and what every service reports."""

    states: list[JointState] = field(default_factory=list)
    commands: list[JointCommand] = field(default_factory=list)
    frames: list[TrackerFrame] = field(default_factory=list)
    diags: dict[str, Diagnostics] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)
    changed: threading.Condition = field(init=False)

    def __post_init__(self) -> None:
        self.changed = threading.Condition(self.lock)

    def add(self, items: list, msg: object) -> None:
        with self.lock:
            items.append(msg)
            self.changed.notify_all()

    def on_diag(self, rec) -> None:  # type: ignore[no-untyped-def]
        with self.lock:
            self.diags[rec.msg.service] = rec.msg
            self.changed.notify_all()

    def wait(self, pred, timeout_s: float = 30.0) -> bool:  # type: ignore[no-untyped-def]
        with self.lock:
            return bool(self.changed.wait_for(pred, timeout_s))


@dataclass
class Stack:
    session: object
    watch: Watch
    keys: Keys
    procs: dict[str, subprocess.Popen[str]]

    def put(self, key: str, msg: object) -> None:
        self.session.put(key, encode(msg))  # type: ignore[attr-defined]

    def legit(self, items: list) -> object:
        with self.watch.lock:
            return items[-1]

    def counter(self, service: str, name: str) -> int:
        with self.watch.lock:
            d = self.watch.diags.get(service)
            return d.counters.get(name, 0) if d else 0

    def fresh_diag(self, service: str) -> Diagnostics:
        """A diagnostics message of ``service`` published after this call."""
        with self.watch.lock:
            before = self.watch.diags.get(service)
        assert self.watch.wait(lambda: self.watch.diags.get(service) is not before)
        with self.watch.lock:
            return self.watch.diags[service]

    def operator_frame(self) -> TrackerFrame:
        """The real gateway's latest frame (the first run heard), not what others publish."""
        with self.watch.lock:
            first = self.watch.frames[0].header
            run = (first.source, first.run_id)
            return next(
                f for f in reversed(self.watch.frames) if (f.header.source, f.header.run_id) == run
            )

    def robot_states(self) -> list[JointState]:
        """The real bridge's states (the first run heard), not what others publish."""
        with self.watch.lock:
            first = self.watch.states[0].header
            run = (first.source, first.run_id)
            return [s for s in self.watch.states if (s.header.source, s.header.run_id) == run]

    def q_now(self) -> np.ndarray:
        return np.array(self.robot_states()[-1].position_rad)

    def attack(self, send) -> float:  # type: ignore[no-untyped-def]
        """Run ``send(i)`` at ~250 Hz for ATTACK_S; return how far any joint moved [rad]."""
        q0 = self.q_now()
        ticker = threading.Event()
        n = int(ATTACK_S * 250)
        for i in range(n):
            send(i)
            ticker.wait(0.004)
        ticker.wait(0.3)  # anything accepted would have acted by now
        q = np.array([s.position_rad for s in self.robot_states()[-400:]])
        return float(np.max(np.abs(q - q0)))


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    tmp = Path(tmp_path_factory.mktemp("hostile"))
    (tmp / "gateway.toml").write_text(
        '[source]\ntype = "scripted"\n[source.options]\nmotion = false\ninputs = "none"\n'
        f'[calibration]\nfile = "{tmp / "cal.json"}"\nload_on_start = false\n'
    )
    # Counters are read from diagnostics: at 10 Hz a fresh one is at most 0.1 s away.
    for name in ("ik", "bridge"):
        (tmp / f"{name}.toml").write_text("diagnostics_rate_hz = 10.0\n")
    keys = Keys()
    watch = Watch()
    with loopback_router() as (_router, ep):
        flags = ["--connect", ep, "--listen", "tcp/127.0.0.1:0"]
        procs = {
            "bridge": spawn([*CLI, "bridge", "--config", str(tmp / "bridge.toml"), *flags]),
            "ik": spawn([*CLI, "ik", "--config", str(tmp / "ik.toml"), *flags]),
            "gateway": spawn([*CLI, "gateway", "--config", str(tmp / "gateway.toml"), *flags]),
        }
        inboxes = {
            "states": Inbox(
                JointState, DropCounter(), on_message=lambda r: watch.add(watch.states, r.msg)
            ),
            "commands": Inbox(
                JointCommand, DropCounter(), on_message=lambda r: watch.add(watch.commands, r.msg)
            ),
            "frames": Inbox(
                TrackerFrame, DropCounter(), on_message=lambda r: watch.add(watch.frames, r.msg)
            ),
            "diags": Inbox(Diagnostics, DropCounter(), on_message=watch.on_diag),
        }
        try:
            with open_session(peer_config(ep)) as session:
                subs = [
                    session.declare_subscriber(keys.joint_state, inboxes["states"].on_sample),
                    session.declare_subscriber(keys.joint_command, inboxes["commands"].on_sample),
                    session.declare_subscriber(keys.trackers, inboxes["frames"].on_sample),
                    session.declare_subscriber(keys.all_diagnostics, inboxes["diags"].on_sample),
                ]
                ready = watch.wait(
                    lambda: (
                        watch.states
                        and watch.commands
                        and watch.frames
                        and {"bridge", "ik"} <= watch.diags.keys()
                        and watch.states[-1].mode == "following"
                    ),
                    60.0,
                )
                assert ready, "the legit chain did not come up"
                yield Stack(session, watch, keys, procs)
                for s in subs:
                    s.undeclare()
        finally:
            for p in procs.values():
                interrupt_and_wait(p, 5.0)


def _header(source: str, run_id: int, seq: int) -> Header:
    """A header stamped now, as a client would write it."""
    t = now_ns()
    return Header(seq=seq, stamp_ns=t, origin_ns=t, source=source, run_id=run_id)


def _command(st: Stack, source: str, run_id: int, seq: int, q: np.ndarray) -> JointCommand:
    legit = st.legit(st.watch.commands)
    return JointCommand(
        header=_header(source, run_id, seq),
        names=list(legit.names),  # type: ignore[attr-defined]
        position_rad=q.tolist(),
        velocity_rad_s=[0.0] * len(q),
    )


def _target(st: Stack) -> np.ndarray:
    """An in-limit configuration 0.3 rad away on the right elbow."""
    legit = st.legit(st.watch.commands)
    q = np.array(legit.position_rad)  # type: ignore[attr-defined]
    q[list(legit.names).index("right_elbow")] += 0.3  # type: ignore[attr-defined]
    return q


def test_a_joint_command_from_another_source_is_refused(stack: Stack) -> None:
    before = stack.counter("bridge", "command_not_commander")
    q = _target(stack)
    moved = stack.attack(
        lambda i: stack.put(stack.keys.joint_command, _command(stack, "evil/0", 7, i, q))
    )
    assert moved < MOVED_RAD, f"an outside client moved the robot by {moved:.3f} rad"
    d = stack.fresh_diag("bridge")
    assert d.counters["command_not_commander"] - before > 100
    assert "refused evil/0 run 7" in d.status
    # Diagnostics name the holder of the lease (the preview shows them) and whom it refused.
    ik = stack.legit(stack.watch.commands).header  # type: ignore[attr-defined]
    assert d.leases["joint_command"] == f"{ik.source} run {ik.run_id} (refused evil/0 run 7)"


def test_a_joint_command_claiming_the_ik_with_a_new_run_is_refused(stack: Stack) -> None:
    legit = stack.legit(stack.watch.commands)
    source = legit.header.source  # type: ignore[attr-defined]
    q = _target(stack)
    before = stack.counter("bridge", "command_not_commander")
    moved = stack.attack(
        lambda i: stack.put(stack.keys.joint_command, _command(stack, source, 999, i, q))
    )
    assert moved < MOVED_RAD
    assert stack.fresh_diag("bridge").counters["command_not_commander"] - before > 100


def test_a_stalled_ik_keeps_its_lease_against_a_restart_claim(stack: Stack) -> None:
    """The IK freezes (SIGSTOP) longer than the watchdog while an impostor claims to be its
    restart: the frozen process's liveliness token still stands, so the lease holds."""
    legit = stack.legit(stack.watch.commands)
    source = legit.header.source  # type: ignore[attr-defined]
    q = _target(stack)
    ik = stack.procs["ik"]
    before = stack.fresh_diag("ik").counters
    os.killpg(ik.pid, signal.SIGSTOP)
    try:
        moved = stack.attack(
            lambda i: stack.put(stack.keys.joint_command, _command(stack, source, 4242, i, q))
        )
    finally:
        os.killpg(ik.pid, signal.SIGCONT)
    assert moved < MOVED_RAD, f"the impostor moved the robot by {moved:.3f} rad"
    d = stack.fresh_diag("bridge")
    assert "refused ik/0 run 4242" in d.status or d.counters["command_not_commander"] > 100
    assert stack.watch.wait(lambda: stack.watch.states[-1].mode == "following"), "IK not back"
    # Back from the freeze, the IK restarted from the measured state (re-anchored, or started
    # anew if it found its last joint state too old): no catching up.
    after = stack.fresh_diag("ik").counters
    assert after["reanchors"] + after["restarts"] > before["reanchors"] + before["restarts"]


@pytest.mark.parametrize("jump", [10**6, 2**62])
def test_a_sequence_jump_with_the_ik_s_own_run_neither_moves_nor_locks_out(
    stack: Stack, jump: int
) -> None:
    legit = stack.legit(stack.watch.commands)
    h = legit.header  # type: ignore[attr-defined]
    q = _target(stack)
    before = stack.counter("bridge", "command_seq_jump")
    before_refused = before + stack.counter("bridge", "command_stale")
    applied0 = stack.counter("bridge", "commands_applied")
    moved = stack.attack(
        lambda i: stack.put(
            stack.keys.joint_command, _command(stack, h.source, h.run_id, h.seq + jump + i, q)
        )
    )
    assert moved < MOVED_RAD
    d = stack.fresh_diag("bridge")
    # Each forged command is refused: as a jump, or (on a loaded machine) first as stale.
    refused = d.counters["command_seq_jump"] + d.counters["command_stale"]
    assert refused - before_refused > 200
    assert d.counters["command_seq_jump"] - before > 25
    # The real IK's commands are still followed.
    assert d.counters["commands_applied"] > applied0 + 50
    assert stack.robot_states()[-1].mode == "following"


def _frame(
    st: Stack, source: str, run_id: int, seq: int, dx: float, base: TrackerFrame | None = None
) -> TrackerFrame:
    """A forged frame: ``base`` (default: the operator's latest) with the trackers moved by
    ``dx`` [m] and the deadman pressed."""
    legit = base or st.operator_frame()
    t = now_ns()
    trackers = []
    for tp in legit.trackers:  # type: ignore[attr-defined]
        p = list(tp.pose.position_m)
        p[0] += dx
        trackers.append(
            type(tp)(
                name=tp.name,
                pose=type(tp.pose)(p, list(tp.pose.orientation_xyzw)),
                valid=True,
                sensed_ns=t,
            )
        )
    enabled = OperatorState(
        enabled=True,
        engaged_sets=["left_arm", "right_arm", "head", "torso"],
        grasps=[GraspIntent("left", "power", 0.0), GraspIntent("right", "power", 0.0)],
        hand_lock=False,
        calibrated=True,
    )
    return TrackerFrame(
        header=_header(source, run_id, seq),
        trackers=trackers,
        controllers=[
            ControllerInput("left", "quest_touch"),
            ControllerInput("right", "quest_touch"),
        ],
        operator=enabled,
        frame="robot_base",
    )


def test_a_second_operator_is_refused_by_the_ik(stack: Stack) -> None:
    before = stack.counter("ik", "dropped_not_holder")
    moved = stack.attack(
        lambda i: stack.put(
            stack.keys.trackers, _frame(stack, "gateway/evil", 5, i, 0.01 * min(i, 20))
        )
    )
    assert moved < MOVED_RAD, f"a second tracker publisher moved the robot by {moved:.3f} rad"
    assert stack.fresh_diag("ik").counters["dropped_not_holder"] - before > LIMITED_COUNTED


def test_a_tracker_sequence_jump_does_not_lock_the_operator_out(stack: Stack) -> None:
    h = stack.operator_frame().header
    before = stack.counter("ik", "dropped_seq_jump")
    moved = stack.attack(
        lambda i: stack.put(stack.keys.trackers, _frame(stack, h.source, h.run_id, 2**62 + i, 0.0))
    )
    assert moved < MOVED_RAD
    d = stack.fresh_diag("ik")
    assert d.counters["dropped_seq_jump"] - before > LIMITED_COUNTED
    assert d.counters.get("dropped_out_of_order", 0) < 10, "the operator's own frames were refused"


def test_a_spoofed_joint_state_is_refused_by_the_ik(stack: Stack) -> None:
    legit = stack.legit(stack.watch.states)
    before = stack.fresh_diag("ik").counters
    q = _target(stack)

    def spoof(i: int) -> JointState:
        return JointState(
            header=_header("bridge/evil", 3, i),
            names=list(legit.names),  # type: ignore[attr-defined]
            position_rad=q.tolist(),
            velocity_rad_s=[0.0] * len(q),
            mode="following",
        )

    moved = stack.attack(lambda i: stack.put(stack.keys.joint_state, spoof(i)))
    assert moved < MOVED_RAD
    after = stack.fresh_diag("ik").counters
    assert after["dropped_not_holder"] - before.get("dropped_not_holder", 0) > 100
    assert after["resyncs"] == before["resyncs"], "the IK followed a spoofed joint state"


def test_a_grasp_command_from_another_source_is_refused(stack: Stack) -> None:
    before = stack.counter("bridge", "grasp_not_commander")

    close = [GraspIntent("left", "power", 1.0), GraspIntent("right", "power", 1.0)]
    stack.attack(
        lambda i: stack.put(
            stack.keys.grasp_command, GraspCommand(header=_header("evil/0", 8, i), grasps=close)
        )
    )
    closures = [g.closure for s in stack.robot_states()[-200:] for g in s.grasps]
    assert max(closures) < 0.01, "an outside client closed the hands"
    assert stack.fresh_diag("bridge").counters["grasp_not_commander"] - before > LIMITED_COUNTED


def _operator_attack(st: Stack, mutate, reason: str) -> None:  # type: ignore[no-untyped-def]
    """Frames in the operator's own run (source, run_id, next seqs), deadman pressed and the
    hands moving, each mutated by ``mutate(wire_map)``: none may move the robot, every one is
    counted under ``rejected_<reason>``, and the operator's own frames are not locked out."""
    base = st.operator_frame()  # taken once: the forged frames also reach the watcher
    h = base.header
    before = st.fresh_diag("ik").counters

    def send(i: int) -> None:
        forged = _frame(st, h.source, h.run_id, h.seq + 1 + i, 0.01 * min(i, 20), base)
        d = msgpack.unpackb(encode(forged))
        mutate(d)
        st.session.put(st.keys.trackers, msgpack.packb(d))  # type: ignore[attr-defined]

    moved = st.attack(send)
    assert moved < MOVED_RAD, f"the robot moved by {moved:.3f} rad"
    after = st.fresh_diag("ik").counters
    key = f"rejected_{reason}"
    assert after.get(key, 0) - before.get(key, 0) > LIMITED_COUNTED, (
        f"{key} not counted: {before} {after}"
    )
    assert after.get("dropped_out_of_order", 0) - before.get("dropped_out_of_order", 0) < 10


SECOND_NS = 1_000_000_000


def _restamp(offset_ns: int | None):  # type: ignore[no-untyped-def]
    def mutate(d: dict) -> None:
        t = 0 if offset_ns is None else now_ns() + offset_ns
        d["header"]["stamp_ns"] = d["header"]["origin_ns"] = t
        for tp in d["trackers"]:
            tp["sensed_ns"] = t

    return mutate


@pytest.mark.parametrize(
    ("offset_ns", "reason"),
    [(-SECOND_NS, "too_old"), (SECOND_NS, "from_the_future"), (None, "too_old")],
    ids=["1s_old", "1s_ahead", "zero"],
)
def test_tracker_frames_with_bad_stamps_are_refused(
    stack: Stack, offset_ns: int | None, reason: str
) -> None:
    _operator_attack(stack, _restamp(offset_ns), reason)


def _parent(d: dict, path: tuple[str, ...]) -> dict:
    """The map holding ``path``'s last key (through the first item of any list on the way)."""
    node: object = d
    for part in path[:-1]:
        node = node[part]  # type: ignore[index]
        if isinstance(node, list):
            node = node[0]
    return node  # type: ignore[return-value]


def _drop(*path: str):  # type: ignore[no-untyped-def]
    def mutate(d: dict) -> None:
        del _parent(d, path)[path[-1]]

    return mutate


def _set(value: object, *path: str):  # type: ignore[no-untyped-def]
    def mutate(d: dict) -> None:
        _parent(d, path)[path[-1]] = value

    return mutate


SCHEMA_ROWS = {
    "no_frame": (_drop("frame"), "missing_field"),
    "no_controllers": (_drop("controllers"), "missing_field"),
    "no_operator_grasps": (_drop("operator", "grasps"), "missing_field"),
    "no_operator_hand_lock": (_drop("operator", "hand_lock"), "missing_field"),
    "no_operator_episode": (_drop("operator", "episode"), "missing_field"),
    "negative_episode": (_set(-1, "operator", "episode"), "episode_negative"),
    "no_header_origin_ns": (_drop("header", "origin_ns"), "missing_field"),
    "no_tracker_valid": (_drop("trackers", "valid"), "missing_field"),
    "no_tracker_sensed_ns": (_drop("trackers", "sensed_ns"), "missing_field"),
    "no_controller_layout": (_drop("controllers", "layout"), "missing_field"),
    "schema_2.0": (_set(2.0, "schema"), "wrong_schema"),
    "schema_true": (_set(True, "schema"), "wrong_schema"),
    "frame_world": (_set("world", "frame"), "unknown_value"),
    "unknown_engaged_set": (
        _set(["left_arm", "tail"], "operator", "engaged_sets"),
        "unknown_value",
    ),
    "unknown_grasp_type": (_set("lasso", "operator", "grasps", "grasp_type"), "unknown_grasp_type"),
    "quaternion_1111": (
        _set([1.0, 1.0, 1.0, 1.0], "trackers", "pose", "orientation_xyzw"),
        "quaternion_not_unit",
    ),
    "quaternion_zero": (
        _set([0.0, 0.0, 0.0, 0.0], "trackers", "pose", "orientation_xyzw"),
        "quaternion_zero",
    ),
    "position_1e6_m": (
        _set([1e6, 0.0, 0.0], "trackers", "pose", "position_m"),
        "position_out_of_range",
    ),
}


@pytest.mark.parametrize("row", sorted(SCHEMA_ROWS))
def test_tracker_frames_off_the_schema_are_refused_by_reason(stack: Stack, row: str) -> None:
    mutate, reason = SCHEMA_ROWS[row]
    _operator_attack(stack, mutate, reason)


def test_a_second_ik_server_is_refused_and_flagged(stack: Stack) -> None:
    """A second ``ik`` process on the same keys (an operator error): the bridge keeps following
    the first, refuses the second's commands, names it and flags two publishers."""
    legit = stack.legit(stack.watch.commands).header  # type: ignore[attr-defined]
    before = stack.fresh_diag("bridge").counters
    q0 = stack.q_now()
    ep = stack.procs["ik"].args[stack.procs["ik"].args.index("--connect") + 1]  # type: ignore[union-attr]
    second = spawn([*CLI, "ik", "--connect", ep, "--listen", "tcp/127.0.0.1:0"])
    try:
        assert stack.watch.wait(
            lambda: any(
                c.header.source == legit.source and c.header.run_id != legit.run_id
                for c in stack.watch.commands[-50:]
            ),
            60.0,
        ), "the second IK never published"
        ticker = threading.Event()
        ticker.wait(1.0)  # both publish side by side for a second
        d = stack.fresh_diag("bridge")
    finally:
        interrupt_and_wait(second, 10.0)
    moved = float(np.max(np.abs(stack.q_now() - q0)))
    assert moved < MOVED_RAD, f"the robot moved by {moved:.3f} rad"
    assert d.counters["command_not_commander"] - before.get("command_not_commander", 0) > 100
    assert d.counters["second_publisher_joint_command"] > before.get(
        "second_publisher_joint_command", 0
    )
    assert d.leases["joint_command"].startswith(f"{legit.source} run {legit.run_id} (refused ")
    assert stack.watch.wait(lambda: stack.watch.states[-1].mode == "following"), "not following"
