"""Helpers for the robot bridge tests: a bridge in a thread on loopback Zenoh, commands, probes."""

from __future__ import annotations

import contextlib
import functools
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh
from netutil import loopback_router, peer_config

from astro_teleop.common.config import from_mapping
from astro_teleop.common.messages import (
    Diagnostics,
    GraspCommand,
    GraspIntent,
    Header,
    JointCommand,
    JointState,
    decode,
    encode,
    now_ns,
)
from astro_teleop.common.robot_model import builtin_robot_config, load_robot
from astro_teleop.common.zenoh_session import open_session
from astro_teleop.services.robot_bridge.bridge import SWITCH_INTERVAL_S, RobotBridge
from astro_teleop.services.robot_bridge.config import BridgeConfig
from astro_teleop.services.robot_bridge.spec import RobotSpec


@functools.cache
def astro_model() -> Any:
    return load_robot(builtin_robot_config("astro"))


def astro_spec(accel_limit_rad_s2: float = 10.0) -> RobotSpec:
    return RobotSpec.from_robot_model(astro_model(), accel_limit_rad_s2)


def joint_command(
    spec: RobotSpec,
    q: np.ndarray | list[float],
    seq: int,
    stamp_ns: int | None = None,
    source: str = "ik/test",
    names: list[str] | None = None,
    v: np.ndarray | list[float] | None = None,
    origin_ns: int | None = None,
) -> JointCommand:
    t = now_ns() if stamp_ns is None else stamp_ns
    q = list(map(float, q))
    return JointCommand(
        header=Header(
            seq=seq, stamp_ns=t, origin_ns=t if origin_ns is None else origin_ns, source=source
        ),
        names=list(spec.joint_names) if names is None else names,
        position_rad=q,
        velocity_rad_s=[0.0] * len(q) if v is None else list(map(float, v)),
    )


def grasp_command(seq: int, left: tuple[str, float], right: tuple[str, float]) -> GraspCommand:
    t = now_ns()
    return GraspCommand(
        header=Header(seq=seq, stamp_ns=t, origin_ns=t, source="ik/test"),
        grasps=[GraspIntent("left", *left), GraspIntent("right", *right)],
    )


@dataclass
class Probe:
    """Collects decoded messages of one type from one key (thread-safe)."""

    msg_type: type
    items: list[tuple[int, Any]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    event: threading.Event = field(default_factory=threading.Event)

    def on_sample(self, sample: zenoh.Sample) -> None:
        msg = decode(sample.payload.to_bytes(), self.msg_type)
        with self.lock:
            self.items.append((now_ns(), msg))
        self.event.set()

    def snapshot(self) -> list[Any]:
        with self.lock:
            return [m for _, m in self.items]

    def clear(self) -> None:
        with self.lock:
            self.items.clear()

    def latest(self) -> Any:
        with self.lock:
            return self.items[-1][1] if self.items else None

    def wait_for(self, pred: Any, timeout_s: float) -> Any:
        """Block until a message satisfying ``pred`` arrives; return it (None on timeout)."""
        deadline = time.monotonic() + timeout_s
        seen = 0
        while True:
            with self.lock:
                new = [m for _, m in self.items[seen:]]
                seen = len(self.items)
                self.event.clear()
            for m in new:
                if pred(m):
                    return m
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.event.wait(min(left, 0.05))


@dataclass
class BridgeRig:
    bridge: RobotBridge
    session: zenoh.Session
    spec: RobotSpec
    states: Probe
    diags: Probe
    endpoint: str
    _cmd_pub: Any = None
    _grasp_pub: Any = None

    def send(self, cmd: JointCommand) -> None:
        self._cmd_pub.put(encode(cmd))

    def send_raw(self, payload: bytes) -> None:
        self._cmd_pub.put(payload)

    def send_grasp(self, cmd: GraspCommand) -> None:
        self._grasp_pub.put(encode(cmd))

    def stream(
        self,
        q_of_t: Any,
        duration_s: float,
        rate_hz: float = 250.0,
        seq0: int = 0,
        v_of_t: Any = None,
    ) -> int:
        """Publish ``q_of_t(t)`` at ``rate_hz`` for ``duration_s``; return the next seq."""
        period = 1.0 / rate_hz
        t0 = time.monotonic()
        seq = seq0
        pause = threading.Event()
        while (t := time.monotonic() - t0) < duration_s:
            v = None if v_of_t is None else v_of_t(t)
            self.send(joint_command(self.spec, q_of_t(t), seq, v=v))
            seq += 1
            pause.wait(max(0.0, t0 + (seq - seq0) * period - time.monotonic()))
        return seq

    def counters(self) -> dict[str, int]:
        return self.bridge.counter_snapshot()


@contextlib.contextmanager
def bridge_rig(
    overrides: dict[str, Any] | None = None,
    spec: RobotSpec | None = None,
    robot_model: Any = None,
) -> Iterator[BridgeRig]:
    """A router, a bridge (own peer session, in a thread) and a test peer session.

    The bridge gets ``robot_model`` (a loaded robot: its collision guard is on, as with
    ``astro-teleop bridge``) if given, else ``spec`` (default: Astro's; no collision guard).
    The GIL switch interval is shortened while it runs (as ``astro-teleop bridge`` does), since
    here the bridge loop shares its process with the test's publisher and probes.
    """
    old_interval = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        with _bridge_rig(overrides, spec, robot_model) as rig:
            yield rig
    finally:
        sys.setswitchinterval(old_interval)


@contextlib.contextmanager
def _bridge_rig(
    overrides: dict[str, Any] | None, spec: RobotSpec | None, robot_model: Any = None
) -> Iterator[BridgeRig]:
    with loopback_router() as (_router, endpoint):
        data = {"zenoh": {"mode": "peer", "connect": [endpoint]}, **(overrides or {})}
        config = from_mapping(BridgeConfig, data)
        bridge = RobotBridge(
            config, robot_model if robot_model is not None else spec or astro_spec()
        )
        spec = bridge.spec
        with open_session(peer_config(endpoint)) as session:
            keys = config.network.keys()
            states, diags = Probe(JointState), Probe(Diagnostics)
            subs = [
                session.declare_subscriber(keys.joint_state, states.on_sample),
                session.declare_subscriber(keys.diagnostics("bridge"), diags.on_sample),
            ]
            rig = BridgeRig(
                bridge=bridge,
                session=session,
                spec=spec,
                states=states,
                diags=diags,
                endpoint=endpoint,
                _cmd_pub=session.declare_publisher(keys.joint_command),
                _grasp_pub=session.declare_publisher(keys.grasp_command),
            )
            stop = threading.Event()
            errors: list[BaseException] = []

            def target() -> None:
                try:
                    rig.bridge.run(stop)
                except BaseException as exc:
                    errors.append(exc)
                    raise

            thread = threading.Thread(target=target, name="bridge", daemon=True)
            thread.start()
            try:
                if not rig.bridge.started.wait(5.0) or states.wait_for(lambda m: True, 5.0) is None:
                    raise RuntimeError(f"bridge did not start: {errors}")
                yield rig
            finally:
                stop.set()
                thread.join(5.0)
                for sub in subs:
                    sub.undeclare()
            if thread.is_alive():
                raise RuntimeError("bridge thread did not stop within 5 s")
            if errors:
                raise errors[0]


def velocities_and_accels(states: list[JointState]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Measured positions, velocities [rad/s] and finite-difference accelerations [rad/s^2]."""
    q = np.array([s.position_rad for s in states])
    v = np.array([s.velocity_rad_s for s in states])
    t = np.array([s.header.origin_ns for s in states]) * 1e-9
    dt = np.diff(t)
    keep = dt > 1e-4
    a = np.diff(v, axis=0)[keep] / dt[keep, None]
    return q, v, a


class SetpointSpy:
    """Records every setpoint the bridge hands to its (real, simulated) driver."""

    def __init__(self, bridge: RobotBridge) -> None:
        self.bridge = bridge
        self.lock = threading.Lock()
        self.items: list[Any] = []
        self._send = bridge.driver.send_command
        bridge.driver.send_command = self._record  # type: ignore[method-assign]

    def _record(self, command: Any) -> None:
        with self.lock:
            self.items.append(command)
        self._send(command)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Setpoint positions [rad], velocities [rad/s] and the limiter's time steps [s]."""
        with self.lock:
            items = list(self.items)
        q = np.array([c.q for c in items])
        v = np.array([c.qd for c in items])
        period = 1.0 / self.bridge.config.rate_hz
        dt = np.diff(np.array([c.stamp_ns for c in items])) * 1e-9
        return q, v, np.clip(dt, 0.1 * period, 10 * period)


def assert_within_limits(spec: RobotSpec, q: np.ndarray, v: np.ndarray, tol: float = 1e-9) -> None:
    """Every sample of ``q`` [rad] and ``v`` [rad/s] (rows) within the robot's limits."""
    lo_bad = q < spec.q_lower - tol
    hi_bad = q > spec.q_upper + tol
    v_bad = np.abs(v) > spec.v_max * (1 + 1e-9) + tol
    for name, bad in (("below q_lower", lo_bad), ("above q_upper", hi_bad), ("over v_max", v_bad)):
        if bad.any():
            k, j = np.argwhere(bad)[0]
            raise AssertionError(
                f"{spec.joint_names[j]} {name} at sample {k}: q={q[k, j]}, v={v[k, j]}"
            )


def max_setpoint_accel_ratio(spy: SetpointSpy, spec: RobotSpec) -> float:
    """Largest |dv/dt| / a_max over consecutive setpoints."""
    _, v, dt = spy.arrays()
    if len(v) < 2:
        return 0.0
    return float(np.max(np.abs(np.diff(v, axis=0)) / dt[:, None] / spec.a_max))
