"""Operator features through the real gateway, IK server and bridge over loopback Zenoh.

The gateway runs in this process with a scripted source whose poses and buttons the test sets
(the scripted layout names buttons after their actions); the IK server and the robot bridge
(simulated Astro) run as their own processes, exactly as ``astro-teleop up`` starts them. The
test watches the joint commands the IK server sends and checks them with forward kinematics.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from netutil import loopback_router, peer_config
from stackutil import CLI, interrupt_and_wait, spawn

from astro_teleop.common.config import load_toml
from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import (
    DropCounter,
    GraspCommand,
    JointCommand,
    JointState,
    Pose,
    TrackerFrame,
)
from astro_teleop.common.robot_model import builtin_robot_config, load_robot
from astro_teleop.common.runtime import Inbox
from astro_teleop.common.zenoh_session import open_session
from astro_teleop.services.ik_server.ik import TeleopIk
from astro_teleop.services.tracker_gateway.config import GatewayConfig
from astro_teleop.services.tracker_gateway.gateway import TrackerGateway
from astro_teleop.services.tracker_gateway.sources.scripted import (
    ScriptedMotion,
    ScriptedSource,
    ScriptedSourceConfig,
)

LEFT_ARM = [
    f"left_{j}"
    for j in (
        "shoulder_pitch",
        "shoulder_roll",
        "shoulder_yaw",
        "elbow",
        "wrist_roll",
        "wrist_pitch",
    )
]


@dataclass
class Recorder:
    """Every message of one type with its arrival time [s, perf_counter]."""

    cls: type
    items: list[tuple[float, object]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        self.inbox = Inbox(self.cls, DropCounter(), on_message=self._add)

    def _add(self, rec) -> None:
        with self.lock:
            self.items.append((time.perf_counter(), rec.msg))

    def since(self, t0: float) -> list:
        with self.lock:
            return [m for t, m in self.items if t >= t0]


@dataclass
class Stack:
    source: ScriptedSource
    neutral: dict[str, Pose]
    commands: Recorder
    frames: Recorder
    grasps: Recorder
    states: Recorder
    ik: TeleopIk
    robot: object
    endpoint: str

    def set(self, poses: dict | None = None, **buttons: bool) -> None:
        """Set tracker poses (VR frame) and scripted buttons (both sides unless prefixed)."""
        b: dict[str, dict[str, bool]] = {"left": {}, "right": {}}
        for name, value in buttons.items():
            side, _, button = (
                name.partition("_") if name.startswith(("left_", "right_")) else ("both", "", name)
            )
            for s in ("left", "right") if side == "both" else (side,):
                b[s][button] = value
        self.source.override(poses=poses, buttons=b)

    def axes(self, side: str, **values: float) -> None:
        self.source.override(axes={side: values})

    def settle(self, seconds: float) -> float:
        threading.Event().wait(seconds)
        return time.perf_counter()

    def last_q(self) -> np.ndarray:
        with self.commands.lock:
            return np.array(self.commands.items[-1][1].position_rad)

    def hand(self, q: np.ndarray, task: str) -> pin.SE3:
        return self.ik.task_poses(q)[task]


def _moved(p: Pose, dp=(0.0, 0.0, 0.0), yaw_rad: float = 0.0, about=None) -> Pose:
    """Pose translated by ``dp`` and yawed about the point ``about`` (VR world frame)."""
    R0 = pin.Quaternion(p.orientation_xyzw[3], *p.orientation_xyzw[:3]).matrix()
    Rz = pin.rpy.rpyToMatrix(0.0, 0.0, yaw_rad)
    c = np.asarray(about if about is not None else p.position_m)
    pos = c + Rz @ (np.asarray(p.position_m) - c) + np.asarray(dp)
    q = pin.Quaternion(Rz @ R0)
    return Pose(position_m=pos.tolist(), orientation_xyzw=[q.x, q.y, q.z, q.w])


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    tmp = Path(tmp_path_factory.mktemp("operator"))
    keys = Keys()
    robot = load_robot(builtin_robot_config("astro"))
    with loopback_router() as (_router, ep):
        flags = ["--mode", "peer", "--connect", ep]
        procs = {name: spawn([*CLI, name, *flags]) for name in ("bridge", "ik")}
        src_cfg = ScriptedSourceConfig(seed=1, motion=False, inputs="none")
        source = ScriptedSource(src_cfg)
        neutral = ScriptedMotion(src_cfg).poses_at(0.0)
        config = load_toml(
            GatewayConfig,
            None,
            {
                "zenoh": {"mode": "peer", "connect": [ep]},
                "source": {"type": "scripted"},
                "calibration": {"file": str(tmp / "cal.json"), "load_on_start": False},
            },
        )
        gateway = TrackerGateway(config, source=source)
        stop = threading.Event()
        thread = threading.Thread(target=gateway.run, args=(stop,), daemon=True)
        with open_session(peer_config(ep)) as session:
            st = Stack(
                source=source,
                neutral=neutral,
                commands=Recorder(JointCommand),
                frames=Recorder(TrackerFrame),
                grasps=Recorder(GraspCommand),
                states=Recorder(JointState),
                ik=TeleopIk(robot),
                robot=robot,
                endpoint=ep,
            )
            subs = [
                session.declare_subscriber(keys.joint_command, st.commands.inbox.on_sample),
                session.declare_subscriber(keys.trackers, st.frames.inbox.on_sample),
                session.declare_subscriber(keys.grasp_command, st.grasps.inbox.on_sample),
                session.declare_subscriber(keys.joint_state, st.states.inbox.on_sample),
            ]
            thread.start()
            try:
                t0 = time.perf_counter()
                while not st.commands.items and time.perf_counter() - t0 < 60.0:
                    st.settle(0.1)
                assert st.commands.items, "the IK server never commanded"
                st.set(calibrate=True)
                st.settle(0.3)
                st.set(calibrate=False, enable=True)
                st.settle(0.5)
                frame = st.frames.since(0.0)[-1]
                assert frame.operator.calibrated and frame.operator.enabled
                yield st
            finally:
                stop.set()
                thread.join(3.0)
                for s in subs:
                    s.undeclare()
                for p in procs.values():
                    interrupt_and_wait(p, 5.0)


def test_deadman_release_holds_within_one_control_step(stack: Stack) -> None:
    st = stack
    st.set(enable=True)
    left0 = st.neutral["left"]
    for i in range(40):  # the left controller moves, the robot follows
        st.set(poses={"left": _moved(left0, dp=(0.003 * i, 0.0, 0.002 * i))})
        st.settle(0.011)
    st.set(enable=False)
    t_release = st.settle(0.4)
    disabled = [f for f in st.frames.since(t_release - 0.4) if not f.operator.enabled]
    assert disabled, "the gateway never reported the deadman released"
    first_off = disabled[0].header.seq
    after = [c for c in st.commands.since(t_release - 0.4) if c.source_seq >= first_off]
    assert len(after) > 20
    # The very first command computed from a released-deadman frame no longer moves...
    assert np.max(np.abs(after[0].velocity_rad_s)) < 1e-9
    q = np.array([c.position_rad for c in after])
    # ...and the robot is held exactly where it was.
    assert np.max(np.abs(q - q[0])) < 1e-9
    st.set(poses={"left": left0}, enable=True)
    st.settle(0.5)


def test_unclutched_arm_holds_and_reclutch_does_not_jump(stack: Stack) -> None:
    st = stack
    names = list(st.robot.joint_names)
    arm = [names.index(j) for j in LEFT_ARM]
    left0 = st.neutral["left"]
    st.set(poses={"left": left0}, enable=True, left_clutch=True)
    t0 = st.settle(0.3)
    for i in range(30):  # move the controller 15 cm while clutched out
        st.set(poses={"left": _moved(left0, dp=(0.005 * i, 0.003 * i, 0.0))})
        st.settle(0.01)
    st.settle(0.2)
    held = np.array([c.position_rad for c in st.commands.since(t0)])[:, arm]
    assert np.max(np.abs(held - held[0])) < 1e-9, "an unclutched arm moved"
    q_before = st.last_q()
    st.set(left_clutch=False)
    t1 = st.settle(0.3)
    cmds = st.commands.since(t1 - 0.3)
    hand_before = st.hand(q_before, "left_hand").translation
    jumps = [
        np.linalg.norm(st.hand(np.array(c.position_rad), "left_hand").translation - hand_before)
        for c in cmds
    ]
    assert max(jumps) < 1e-3, f"re-clutch moved the hand by {max(jumps) * 1e3:.2f} mm"
    # Motion is relative after re-clutching: moving the controller moves the hand again.
    st.set(poses={"left": _moved(left0, dp=(0.15, 0.09 + 0.05, 0.0))})
    st.settle(1.0)
    moved = np.linalg.norm(st.hand(st.last_q(), "left_hand").translation - hand_before)
    assert moved > 0.02
    st.set(poses={"left": left0})
    st.settle(1.0)


def test_grasp_type_cycles_with_wrap_and_closure_follows_trigger(stack: Stack) -> None:
    st = stack
    types = list(st.robot.config.grasp_types)
    seen = []
    for _ in range(len(types) + 1):
        st.axes("right", thumbstick_x=1.0)
        st.settle(0.15)
        st.axes("right", thumbstick_x=0.0)
        t = st.settle(0.25)
        cmd = st.grasps.since(t - 0.1)[-1]
        seen.append({g.side: g.grasp_type for g in cmd.grasps}["right"])
    start = types.index(seen[0])
    expected = [types[(start + i) % len(types)] for i in range(len(types) + 1)]
    assert seen == expected and seen[0] == seen[-1], seen  # wrapped around the list
    for closure in (0.8, 0.3):
        st.axes("right", trigger=closure)
        t = st.settle(1.5)
        cmd = st.grasps.since(t - 0.2)[-1]
        right = {g.side: g for g in cmd.grasps}["right"]
        assert abs(right.closure - closure) < 0.06
        state = st.states.since(t - 0.1)[-1]
        hand = {g.side: g for g in state.grasps}["right"]
        assert abs(hand.closure - right.closure) < 0.05, "the simulated hand did not follow"
        assert hand.grasp_type == right.grasp_type
    st.axes("right", trigger=0.0)


def test_hand_lock_keeps_relative_pose_while_pair_moves_and_rotates(stack: Stack) -> None:
    st = stack
    L0, R0 = st.neutral["left"], st.neutral["right"]
    centre = 0.5 * (np.asarray(L0.position_m) + np.asarray(R0.position_m))
    st.set(poses={"left": L0, "right": R0}, enable=True)
    st.settle(0.5)
    st.set(hand_lock=True)
    st.settle(0.2)
    st.set(hand_lock=False)
    t0 = st.settle(0.3)
    assert st.frames.since(t0 - 0.2)[-1].operator.hand_lock
    q_lock = st.last_q()
    rel0 = st.hand(q_lock, "left_hand").inverse() * st.hand(q_lock, "right_hand")
    n = 150
    for i in range(n + 1):  # translate 12 cm forward / 6 cm up and yaw the pair by 20 deg
        s = i / n
        kw = {"dp": (0.12 * s, 0.0, 0.06 * s), "yaw_rad": np.radians(20.0) * s, "about": centre}
        # The controllers also wobble independently: the lock follows their mean motion.
        wob = 0.01 * np.sin(7.0 * s)
        st.set(
            poses={
                "left": _moved(L0, **kw),
                "right": _moved(R0, **kw | {"dp": (0.12 * s, wob, 0.06 * s - wob)}),
            }
        )
        st.settle(0.012)
    t1 = st.settle(1.0)
    cmds = st.commands.since(t0)
    assert len(cmds) > 200
    errs_m, errs_rad, min_d = [], [], np.inf
    for c in cmds[::5]:
        q = np.array(c.position_rad)
        poses = st.ik.task_poses(q)
        d = rel0.inverse() * (poses["left_hand"].inverse() * poses["right_hand"])
        errs_m.append(np.linalg.norm(d.translation))
        errs_rad.append(np.linalg.norm(pin.log3(d.rotation)))
        min_d = min(min_d, float(np.min(st.ik.pair_distances(q))))
    moved = np.linalg.norm(
        st.hand(st.last_q(), "left_hand").translation - st.hand(q_lock, "left_hand").translation
    )
    print(
        f"\nhand lock: pair moved {moved * 100:.1f} cm, relative error max "
        f"{max(errs_m) * 1e3:.2f} mm / {np.degrees(max(errs_rad)):.2f} deg, min distance "
        f"{min_d * 1e3:.1f} mm"
    )
    assert moved > 0.05, "the locked pair did not follow the controllers"
    assert max(errs_m) < 5e-3 and np.degrees(max(errs_rad)) < 2.0
    assert min_d >= 0.0
    # Releasing the lock causes no jump.
    q_before = st.last_q()
    st.set(hand_lock=True)
    st.settle(0.2)
    st.set(hand_lock=False)
    t2 = st.settle(0.3)
    assert not st.frames.since(t2 - 0.2)[-1].operator.hand_lock
    hand_before = st.hand(q_before, "left_hand").translation
    jump = max(
        np.linalg.norm(st.hand(np.array(c.position_rad), "left_hand").translation - hand_before)
        for c in st.commands.since(t1)
    )
    assert jump < 2e-3


def test_ik_diagnostics_report_solve_time_pairs_and_latency(stack: Stack) -> None:
    from astro_teleop.common.messages import Diagnostics

    rec = Recorder(Diagnostics)
    with open_session(peer_config(stack.endpoint)) as session:
        sub = session.declare_subscriber(Keys().diagnostics("ik"), rec.inbox.on_sample)
        # Bring the hands together so barrier pairs between them come in range.
        st = stack
        L0, R0 = st.neutral["left"], st.neutral["right"]
        st.set(poses={"left": L0, "right": R0}, enable=False)  # re-anchor at neutral trackers
        st.settle(0.3)
        st.set(enable=True)
        st.settle(0.3)
        st.set(
            poses={
                "left": _moved(L0, dp=(0.0, -0.3, 0.0)),
                "right": _moved(R0, dp=(0.0, 0.3, 0.0)),
            },
            enable=True,
        )
        t = st.settle(2.5)
        sub.undeclare()
    diag = rec.since(t - 1.0)[-1]
    stages = {lat.stage for lat in diag.latencies}
    assert {"ik_solve", "ik_step", "trackers->ik", "sensed->ik"} <= stages
    assert diag.counters["ik_failures"] == 0 and diag.counters["steps"] > 0
    pairs = {k: v for k, v in diag.values.items() if k.startswith("pair:")}
    assert pairs and diag.values["active_pairs"] == len(pairs)
    # The closest of all checked pairs is among those in range.
    assert min(pairs.values()) == pytest.approx(diag.values["min_distance_m"], abs=1e-12)
    st.set(poses={"left": L0, "right": R0})
    st.settle(1.5)
