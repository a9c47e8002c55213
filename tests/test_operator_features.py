"""Operator features through the real gateway, IK server and bridge over loopback Zenoh.

The gateway runs in this process with a scripted source whose poses and buttons the test sets
(the scripted layout names buttons after their actions); the IK server and the robot bridge
(simulated Astro) run as their own processes, exactly as ``astro-teleop up`` starts them. The
test watches the joint commands the IK server sends and checks them with forward kinematics.

Nothing here waits a fixed time: every step waits for the stack to act on it (the gateway has
published the change, the IK has computed commands from that frame, the hand has followed),
so a busy machine only makes the tests slower. The IK's and the bridge's staleness timeouts
are lengthened, because the harness's gateway shares the test process and its scheduling;
those timeouts have their own tests (test_ik_server_targets, test_bridge_safety).
"""

from __future__ import annotations

import itertools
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

WAIT_S = 30.0  # [s] bound on any one wait: only a stack that stopped reaches it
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
        self.changed = threading.Condition(self.lock)

    def _add(self, rec) -> None:
        with self.lock:
            self.items.append((time.perf_counter(), rec.msg))
            self.changed.notify_all()

    def __len__(self) -> int:
        with self.lock:
            return len(self.items)

    def wait_for(self, pred, timeout_s: float = WAIT_S, start: int | None = None):
        """Block (no polling) until ``pred(messages)`` is truthy and return it (None on timeout).

        ``pred`` gets the messages from index ``start`` on (default: those arriving after the
        call), on every new one."""
        with self.lock:
            start = len(self.items) if start is None else start
            result = None

            def check():
                nonlocal result
                result = pred([m for _, m in self.items[start:]])
                return result

            self.changed.wait_for(check, timeout_s)
            return result

    def last(self):
        with self.lock:
            return self.items[-1][1]

    def after(self, n: int) -> list:
        """Messages from index ``n`` on."""
        with self.lock:
            return [m for _, m in self.items[n:]]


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

    def sync(self, ik_steps: int = 3) -> TrackerFrame:
        """Wait until the gateway has published what was set and the IK has run ``ik_steps``
        steps on it; return that frame. The gateway samples its source once per frame, so the
        second frame published after a change certainly carries it."""
        frames = self.frames.wait_for(lambda f: f if len(f) >= 2 else None)
        assert frames, "the gateway stopped publishing"
        frame = frames[-1]
        seq = frame.header.seq
        done = self.commands.wait_for(
            lambda cs: sum(c.source_seq >= seq for c in cs) >= ik_steps or None
        )
        assert done, "the IK stopped commanding"
        return frame

    def step_target(self, poses: dict, ik_steps: int = 3) -> None:
        """Move the trackers one step: motion paced by the rates actually achieved."""
        self.set(poses=poses)
        self.sync(ik_steps)

    def press(self, **buttons: bool) -> None:
        """Press buttons until the gateway has seen them, then release them."""
        self.set(**dict.fromkeys(buttons, True))
        self.sync()
        self.set(**dict.fromkeys(buttons, False))
        self.sync()

    def run_ik(self, steps: int) -> list[JointCommand]:
        """Let the IK run ``steps`` more steps; return their commands."""
        got = self.commands.wait_for(lambda cs: cs if len(cs) >= steps else None)
        assert got, "the IK stopped commanding"
        return got

    def last_q(self) -> np.ndarray:
        return np.array(self.commands.last().position_rad)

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
    (tmp / "ik.toml").write_text("tracker_timeout_ms = 2000.0\njoint_state_timeout_ms = 2000.0\n")
    (tmp / "bridge.toml").write_text("watchdog_timeout_ms = 1000.0\nmax_command_age_ms = 1000.0\n")
    with loopback_router() as (_router, ep):
        flags = ["--mode", "peer", "--connect", ep, "--listen", "tcp/127.0.0.1:0"]
        procs = {
            name: spawn([*CLI, name, "--config", str(tmp / f"{name}.toml"), *flags])
            for name in ("bridge", "ik")
        }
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
                assert st.commands.wait_for(lambda cs: cs, 60.0), "the IK server never commanded"
                st.press(calibrate=True)
                st.set(enable=True)
                frame = st.sync()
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
        st.step_target({"left": _moved(left0, dp=(0.003 * i, 0.0, 0.002 * i))})
    n_cmd, n_frames = len(st.commands), len(st.frames)
    st.set(enable=False)
    off = st.frames.wait_for(
        lambda f: next((m for m in f if not m.operator.enabled), None), start=n_frames
    )
    assert off is not None, "the gateway never reported the deadman released"
    first_off = off.header.seq
    after = st.commands.wait_for(
        lambda cs: (a := [c for c in cs if c.source_seq >= first_off]) and len(a) > 20 and a,
        start=n_cmd,
    )
    assert after, "the IK stopped commanding"
    # The very first command computed from a released-deadman frame no longer moves...
    assert np.max(np.abs(after[0].velocity_rad_s)) < 1e-9
    q = np.array([c.position_rad for c in after])
    # ...and the robot is held exactly where it was.
    assert np.max(np.abs(q - q[0])) < 1e-9
    st.set(poses={"left": left0}, enable=True)
    st.sync()


def test_unclutched_arm_holds_and_reclutch_does_not_jump(stack: Stack) -> None:
    st = stack
    names = list(st.robot.joint_names)
    arm = [names.index(j) for j in LEFT_ARM]
    left0 = st.neutral["left"]
    st.set(poses={"left": left0}, enable=True, left_clutch=True)
    st.sync()
    n0 = len(st.commands)
    for i in range(30):  # move the controller 15 cm while clutched out
        st.step_target({"left": _moved(left0, dp=(0.005 * i, 0.003 * i, 0.0))})
    held = np.array([c.position_rad for c in st.commands.after(n0)])[:, arm]
    assert len(held) > 30
    assert np.max(np.abs(held - held[0])) < 1e-9, "an unclutched arm moved"
    q_before = st.last_q()
    st.set(left_clutch=False)
    st.sync()
    cmds = st.run_ik(75)
    hand_before = st.hand(q_before, "left_hand").translation
    jumps = [
        np.linalg.norm(st.hand(np.array(c.position_rad), "left_hand").translation - hand_before)
        for c in cmds
    ]
    assert max(jumps) < 1e-3, f"re-clutch moved the hand by {max(jumps) * 1e3:.2f} mm"
    # Motion is relative after re-clutching: moving the controller moves the hand again.
    st.set(poses={"left": _moved(left0, dp=(0.15, 0.09 + 0.05, 0.0))})
    moved = st.commands.wait_for(
        lambda cs: any(
            np.linalg.norm(st.hand(np.array(c.position_rad), "left_hand").translation - hand_before)
            > 0.02
            for c in cs[-1:]
        )
    )
    assert moved, "the re-clutched arm did not follow the controller"
    st.set(poses={"left": left0})
    st.sync()
    st.run_ik(250)


def test_grasp_type_cycles_with_wrap_and_closure_follows_trigger(stack: Stack) -> None:
    st = stack
    types = list(st.robot.config.grasp_types)

    def right(grasps: list) -> object:
        return {g.side: g for g in grasps}["right"]

    seen = []
    for _ in range(len(types) + 1):
        st.axes("right", thumbstick_x=1.0)
        st.sync()
        st.axes("right", thumbstick_x=0.0)
        n = len(st.grasps)
        frame = st.sync()
        # The grasp command computed from that frame (another key: it may arrive later).
        cmd = st.grasps.wait_for(
            lambda gs, o=frame.header.origin_ns: next(
                (g for g in gs if g.header.origin_ns >= o), None
            ),
            start=n,
        )
        assert cmd is not None, "no grasp command"
        seen.append(right(cmd.grasps).grasp_type)
    start = types.index(seen[0])
    expected = [types[(start + i) % len(types)] for i in range(len(types) + 1)]
    assert seen == expected and seen[0] == seen[-1], seen  # wrapped around the list
    for closure in (0.8, 0.3):
        st.axes("right", trigger=closure)
        cmd = st.grasps.wait_for(
            lambda gs, c=closure: next(
                (g for g in gs if abs(right(g.grasps).closure - c) < 0.06), None
            )
        )
        assert cmd is not None, "the grasp command did not follow the trigger"
        target = right(cmd.grasps)
        state = st.states.wait_for(
            lambda ss, t=target: next(
                (s for s in ss if abs(right(s.grasps).closure - t.closure) < 0.05), None
            )
        )
        assert state is not None, "the simulated hand did not follow"
        assert right(state.grasps).grasp_type == target.grasp_type
    st.axes("right", trigger=0.0)
    st.sync()


def test_hand_lock_keeps_relative_pose_while_pair_moves_and_rotates(stack: Stack) -> None:
    st = stack
    L0, R0 = st.neutral["left"], st.neutral["right"]
    centre = 0.5 * (np.asarray(L0.position_m) + np.asarray(R0.position_m))
    st.set(poses={"left": L0, "right": R0}, enable=True)
    st.sync()
    st.run_ik(125)  # the hands settle at the neutral targets
    st.press(hand_lock=True)
    assert st.frames.last().operator.hand_lock
    n0 = len(st.commands)
    q_lock = st.last_q()
    rel0 = st.hand(q_lock, "left_hand").inverse() * st.hand(q_lock, "right_hand")
    n = 150
    for i in range(n + 1):  # translate 12 cm forward / 6 cm up and yaw the pair by 20 deg
        s = i / n
        kw = {"dp": (0.12 * s, 0.0, 0.06 * s), "yaw_rad": np.radians(20.0) * s, "about": centre}
        # The controllers also wobble independently: the lock follows their mean motion.
        wob = 0.01 * np.sin(7.0 * s)
        st.step_target(
            {
                "left": _moved(L0, **kw),
                "right": _moved(R0, **kw | {"dp": (0.12 * s, wob, 0.06 * s - wob)}),
            }
        )
    st.run_ik(250)
    cmds = st.commands.after(n0)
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
    # Releasing the lock causes no jump: the hands re-anchor where they are; a pair still
    # converging brakes within the acceleration limit (a few mm), step by step.
    q_before = st.last_q()
    n1 = len(st.commands)
    st.press(hand_lock=True)
    assert not st.frames.last().operator.hand_lock
    st.run_ik(75)
    path = [st.hand(q_before, "left_hand").translation] + [
        st.hand(np.array(c.position_rad), "left_hand").translation for c in st.commands.after(n1)
    ]
    steps = [float(np.linalg.norm(b - a)) for a, b in itertools.pairwise(path)]
    drift = max(float(np.linalg.norm(p - path[0])) for p in path)
    assert max(steps) < 1.5e-3, f"a {max(steps) * 1e3:.1f} mm step after release"
    assert drift < 1e-2, f"the hand drifted {drift * 1e3:.1f} mm after release"


def test_ik_diagnostics_report_solve_time_pairs_and_latency(stack: Stack) -> None:
    from astro_teleop.common.messages import Diagnostics

    rec = Recorder(Diagnostics)
    with open_session(peer_config(stack.endpoint)) as session:
        sub = session.declare_subscriber(Keys().diagnostics("ik"), rec.inbox.on_sample)
        # Bring the hands together so barrier pairs between them come in range.
        st = stack
        L0, R0 = st.neutral["left"], st.neutral["right"]
        st.set(poses={"left": L0, "right": R0}, enable=False)  # re-anchor at neutral trackers
        st.sync()
        st.set(enable=True)
        st.sync()
        st.set(
            poses={
                "left": _moved(L0, dp=(0.0, -0.3, 0.0)),
                "right": _moved(R0, dp=(0.0, 0.3, 0.0)),
            },
            enable=True,
        )
        # Wait for the pairs to come in range however slowly the machine runs.
        diag = rec.wait_for(
            lambda ds: next((d for d in ds if d.values.get("active_pairs", 0.0) > 0), None)
        )
        sub.undeclare()
    assert diag is not None, "the IK never reported a barrier pair in range"
    stages = {lat.stage for lat in diag.latencies}
    assert {"ik_solve", "ik_step", "trackers->ik", "sensed->ik", "sensed->command"} <= stages
    assert diag.counters["ik_failures"] == 0 and diag.counters["steps"] > 0
    pairs = {k: v for k, v in diag.values.items() if k.startswith("pair:")}
    assert pairs and diag.values["active_pairs"] == len(pairs)
    # The closest of all checked pairs is among those in range.
    assert min(pairs.values()) == pytest.approx(diag.values["min_distance_m"], abs=1e-12)
    st.set(poses={"left": L0, "right": R0})
    st.sync()
