"""The bridge's collision guard against a commander that ignores the barrier.

The commander drives Astro's left forearm through the torso (``left_shoulder_roll`` and
``left_shoulder_yaw`` inwards, in limits, at 0.08 and 0.2 rad/s); every clearance here is
computed by an independent pinocchio + coal model that reads every checked pair (no pruning).
The bound checked is the guard's promise: the reference's clearance stays at or above
``floor - sum_j R_j v_j^2 / (2 a_j)``, ``v`` the reference velocity when braking started.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from helpers_bridge import (
    assert_within_limits,
    astro_model,
    astro_spec,
    bridge_rig,
    joint_command,
)

from astro_teleop.common.config import ConfigError, from_mapping
from astro_teleop.common.messages import encode, now_ns
from astro_teleop.common.robot_model import RobotModel, builtin_robot_config, load_robot
from astro_teleop.common.runtime import Received
from astro_teleop.services.mr_preview.status import StatusBoard
from astro_teleop.services.robot_bridge import bridge as bridge_module
from astro_teleop.services.robot_bridge.bridge import RobotBridge
from astro_teleop.services.robot_bridge.collision_guard import CollisionGuard, lever_arms
from astro_teleop.services.robot_bridge.config import BridgeConfig

FLOOR_M, RELEASE_M = 0.005, 0.010
DT_S = 0.002
MS = 1_000_000
ROLL, YAW = "left_shoulder_roll", "left_shoulder_yaw"
S_RATE_PER_S = 1.0 / 6.0
"""Speed along the path [1/s]: yaw 0.2 rad/s, roll 0.083 rad/s (braking ~1.6 mm at most)."""
PAIR = "torso_link_0 vs left_forearm_0"


class Independent:
    """Clearance [m] by a separately loaded model, every checked pair read (no pruning)."""

    def __init__(self) -> None:
        self.robot = load_robot(builtin_robot_config("astro"))
        self.data = self.robot.model.createData()
        self.gdata = pin.GeometryData(self.robot.collision_model)

    def distances(self, q: np.ndarray) -> np.ndarray:
        r = self.robot
        pin.computeDistances(r.model, self.data, r.collision_model, self.gdata, np.asarray(q))
        return np.array([res.min_distance for res in self.gdata.distanceResults])

    def __call__(self, q: np.ndarray) -> float:
        return float(self.distances(q).min())


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return astro_model()


@pytest.fixture(scope="module")
def clearance() -> Independent:
    return Independent()


def path_q(robot: RobotModel, s: float) -> np.ndarray:
    """The commander's path: s = 0 neutral (121 mm), 0.6: 33 mm, ~0.74: 5 mm, 1: -44 mm."""
    q = robot.q_neutral.copy()
    q[robot.joint_names.index(ROLL)] = 0.2 - 0.5 * s
    q[robot.joint_names.index(YAW)] = -1.2 * s
    return q


def path_dq_ds(robot: RobotModel) -> np.ndarray:
    return path_q(robot, 1.0) - path_q(robot, 0.0)


def path_s_at(robot: RobotModel, clearance: Independent, c_m: float) -> float:
    """The path parameter where the clearance is ``c_m`` [m] (it decreases along s > 0.3)."""
    lo, hi = 0.3, 1.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if clearance(path_q(robot, mid)) > c_m else (lo, mid)
    return 0.5 * (lo + hi)


def initial(robot: RobotModel, s: float) -> dict[str, float]:
    q = path_q(robot, s)
    return {j: float(q[robot.joint_names.index(j)]) for j in (ROLL, YAW)}


def braking_bound_m(robot: RobotModel, v: np.ndarray) -> float:
    """How much closer a reference braking from ``v`` [rad/s] can come [m]."""
    return float(np.sum(lever_arms(robot) * v**2 / (2.0 * robot.a_max)))


class GuardSpy:
    """Every setpoint the bridge sends, with its mode decision (guard latched or not)."""

    def __init__(self, bridge: RobotBridge) -> None:
        self.bridge = bridge
        self.lock = threading.Lock()
        self.q: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        self.t_ns: list[int] = []
        self.latched: list[bool] = []
        self._send = bridge.driver.send_command
        bridge.driver.send_command = self._record  # type: ignore[method-assign]

    def _record(self, command: Any) -> None:
        guard = self.bridge.guard
        with self.lock:
            self.q.append(np.array(command.q))
            self.v.append(np.array(command.qd))
            self.t_ns.append(command.stamp_ns)
            self.latched.append(guard is not None and guard.latched)
        self._send(command)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Setpoints ``q`` [rad], ``v`` [rad/s], time steps between them [s] (int ns differenced
        first: wall-clock seconds in float64 have ~0.2 µs resolution) and latched flags."""
        with self.lock:
            return (
                np.array(self.q),
                np.array(self.v),
                np.diff(np.array(self.t_ns, dtype=np.int64)) * 1e-9,
                np.array(self.latched),
            )


def check_limits(robot: RobotModel, bridge: RobotBridge, q: np.ndarray, v: np.ndarray) -> None:
    """Positions, velocities and the accelerations between setpoints within the limits."""
    assert_within_limits(bridge.spec, q, v)
    a = np.abs(np.diff(v, axis=0)) / DT_S if len(v) > 1 else np.zeros((1, len(q[0])))
    assert np.max(a / robot.a_max) <= 1 + 1e-6


def transitions(modes: list[str]) -> list[str]:
    return [m for i, m in enumerate(modes) if i == 0 or m != modes[i - 1]]


class SimClock:
    """Simulated wall-clock time [ns], advanced by the test."""

    def __init__(self) -> None:
        self.t_ns = now_ns()

    def __call__(self) -> int:
        return self.t_ns


@pytest.fixture
def sim_clock(monkeypatch: pytest.MonkeyPatch) -> SimClock:
    """The bridge's clock (command ages, watchdog) on simulated time: a busy machine that
    preempts the test for 50 ms does not make its commands stale."""
    clock = SimClock()
    monkeypatch.setattr(bridge_module, "now_ns", clock)
    return clock


class Stepper:
    """Drives ``RobotBridge.step`` on simulated time, one fresh command per tick."""

    def __init__(self, bridge: RobotBridge, clock: SimClock) -> None:
        self.bridge = bridge
        self.clock = clock
        bridge.validator.clock = clock
        self.seq = 0
        self.modes: list[str] = []

    def run(self, q_of_t: Any, v_of_t: Any, duration_s: float) -> None:
        for k in range(round(duration_s / DT_S)):
            t = k * DT_S
            if q_of_t is not None:
                cmd = joint_command(
                    self.bridge.spec, q_of_t(t), self.seq, stamp_ns=self.clock(), v=v_of_t(t)
                )
                self.seq += 1
                if self.bridge.commands.receive(encode(cmd), self.clock()) is None:
                    raise AssertionError(f"command refused: {self.bridge.command_drops.counts}")
            self.clock.t_ns += int(DT_S * 1e9)
            self.bridge.step(DT_S, self.clock())
            msg = self.bridge.joint_state()
            assert msg is not None
            self.modes.append(msg.mode)


def along(robot: RobotModel, s0: float, s1: float, rate: float = S_RATE_PER_S) -> tuple[Any, Any]:
    """Commands moving along the path from ``s0`` to ``s1`` at ``rate`` [1/s], then holding."""
    dq = path_dq_ds(robot)
    sign = 1.0 if s1 >= s0 else -1.0
    t_end = abs(s1 - s0) / rate

    def q_of_t(t: float) -> np.ndarray:
        return path_q(robot, s0 + sign * rate * min(t, t_end))

    def v_of_t(t: float) -> np.ndarray:
        return dq * sign * rate if t < t_end else np.zeros_like(dq)

    return q_of_t, v_of_t


def towards(q0: np.ndarray, q1: np.ndarray, duration_s: float) -> tuple[Any, Any]:
    """Commands moving linearly from ``q0`` to ``q1`` [rad] in ``duration_s`` [s], then holding
    (a re-anchored IK pulling the arm out from where the robot stopped)."""

    def q_of_t(t: float) -> np.ndarray:
        return q0 + (q1 - q0) * min(t / duration_s, 1.0)

    def v_of_t(t: float) -> np.ndarray:
        return (q1 - q0) / duration_s if t < duration_s else np.zeros_like(q0)

    return q_of_t, v_of_t


def dither(robot: RobotModel, clearance: Independent, c_lo_m: float, c_hi_m: float) -> Any:
    """Commands oscillating at 2 Hz along the path between clearances ``c_lo_m`` and ``c_hi_m``
    [m], from the middle outwards (within the velocity and acceleration limits)."""
    s_lo, s_hi = path_s_at(robot, clearance, c_lo_m), path_s_at(robot, clearance, c_hi_m)
    mid, amp, w = 0.5 * (s_lo + s_hi), 0.5 * (s_lo - s_hi), 2 * np.pi * 2.0
    dq = path_dq_ds(robot)
    return (
        path_q(robot, mid),
        lambda t: path_q(robot, mid - amp * np.sin(w * t)),
        lambda t: -dq * amp * w * np.cos(w * t),
    )


def make_bridge(robot: RobotModel, s0: float, **overrides: Any) -> RobotBridge:
    config = from_mapping(
        BridgeConfig,
        {"driver": {"options": {"initial_position_rad": initial(robot, s0)}}, **overrides},
    )
    return RobotBridge(config, robot)


# ---------------------------------------------------------------------- the guard alone


def test_lever_arm_bound_holds_for_every_pair_and_is_tight_for_the_arms(
    clearance: Independent,
) -> None:
    """|h_p(q2) - h_p(q1)| <= R . |q2 - q1| for every checked pair, for motions of all joints
    (large and small) and of one joint at a time, anywhere in the limits (in penetration too):
    the guard's pruning rests on it. One-joint motions of the arm joints reach up to ~95 % of it
    (not vacuous: half the lever arms would be violated); a shoulder yaw, about the upper arm's
    axis, reaches about half."""
    robot = clearance.robot
    reach = lever_arms(robot)
    rng = np.random.default_rng(9)
    ratio = np.zeros(robot.nv)
    for k in range(150):
        q1 = rng.uniform(robot.q_lower, robot.q_upper)
        h1 = clearance.distances(q1)
        step = rng.normal(size=robot.nv) * (0.5 if k % 2 else 0.01)
        q2 = np.clip(q1 + step, robot.q_lower, robot.q_upper)
        moves = [q2] + [q1 + np.eye(robot.nv)[j] * 1e-4 for j in range(robot.nv)]
        for q in moves:
            q = np.clip(q, robot.q_lower, robot.q_upper)
            change = np.abs(clearance.distances(q) - h1)
            dq = np.abs(q - q1)
            bound = float(reach @ dq)
            assert np.all(change <= bound + 1e-9), (k, change.max(), bound)
            j = int(np.argmax(dq))
            if bound > 0 and np.count_nonzero(dq) == 1:
                ratio[j] = max(ratio[j], float(change.max() / bound))
    arms = [i for i, n in enumerate(robot.joint_names) if n.startswith(("left_", "right_"))]
    seen = dict(zip(robot.joint_names, ratio.round(2), strict=True))
    assert ratio[arms].max() >= 0.85 and ratio[arms].min() >= 0.4, seen


def test_pruned_clearance_is_exact_below_release_and_a_bound_above(
    robot: RobotModel, clearance: Independent
) -> None:
    """On a random walk towards and through the torso: below ``release`` the guard's clearance
    is the true one (to 1e-12 m); above it a lower bound >= release; most checks far from
    contact skip the full evaluation."""
    guard = CollisionGuard(robot, FLOOR_M, RELEASE_M)
    rng = np.random.default_rng(3)
    q = robot.q_neutral.copy()
    exact = 0
    n = 1500
    evaluations = guard.evaluations
    for k in range(n):
        goal = path_q(robot, 0.9) if (k // 300) % 2 == 0 else robot.q_neutral
        step = 0.01 * (goal - q) / max(float(np.linalg.norm(goal - q)), 0.01)
        q = np.clip(q + step + rng.normal(size=robot.nv) * 1e-3, robot.q_lower, robot.q_upper)
        c = guard.clearance(q)
        true = clearance(q)
        if true < RELEASE_M:
            assert c.exact and abs(c.distance_m - true) < 1e-12, (k, c, true)
            exact += 1
        else:
            assert RELEASE_M <= c.distance_m <= true + 1e-12, (k, c, true)
    assert exact > 50, "the walk went below the release distance"
    assert guard.evaluations - evaluations < 0.8 * n, "far from contact it skips evaluations"


def test_guard_config_errors(robot: RobotModel) -> None:
    with pytest.raises(ConfigError, match="collision_release_m"):
        from_mapping(BridgeConfig, {"collision_floor_m": 0.01, "collision_release_m": 0.01})
    with pytest.raises(ConfigError, match="collision_floor_m"):
        from_mapping(BridgeConfig, {"collision_floor_m": -0.001})
    with pytest.raises(ConfigError, match="neutral posture"):
        RobotBridge(from_mapping(BridgeConfig, {"collision_release_m": 0.2}), robot)


def test_guard_is_off_with_a_spec_or_a_zero_floor_and_says_so(
    robot: RobotModel, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.INFO, logger="astro_teleop.bridge"):
        spec_bridge = RobotBridge(from_mapping(BridgeConfig, {}), astro_spec())
        off = RobotBridge(from_mapping(BridgeConfig, {"collision_floor_m": 0.0}), robot)
        on = RobotBridge(from_mapping(BridgeConfig, {}), robot)
    assert spec_bridge.guard is None and off.guard is None and on.guard is not None
    msgs = [(r.levelno, r.getMessage()) for r in caplog.records]
    assert any(lvl == logging.INFO and "collision guard off" in m for lvl, m in msgs)
    assert any(lvl == logging.WARNING and "collision_floor_m = 0" in m for lvl, m in msgs)
    assert "floor 5.0 mm" in on.guard.summary()


# ---------------------------------------------------------------------- the bridge, stepped


def test_guard_trips_brakes_holds_releases_on_pull_out_and_does_not_chatter(
    robot: RobotModel, clearance: Independent, sim_clock: SimClock
) -> None:
    bridge = make_bridge(robot, 0.6)
    spy = GuardSpy(bridge)
    run = Stepper(bridge, sim_clock)
    with bridge.driver:
        # Push through the torso (to -44 mm), and keep pushing while held.
        run.run(*along(robot, 0.6, 1.0), duration_s=2.4)
        q, v, _, latched = spy.arrays()
        assert bridge.mode == "fault"
        assert bridge.counter_snapshot()["collision_guard_trips"] == 1
        status = bridge.diagnostics().status
        assert status.startswith("fault: collision_guard: ") and PAIR in status, status
        k_trip = int(np.argmax(latched))
        bound = braking_bound_m(robot, v[k_trip - 1])
        assert bound < 0.5 * FLOOR_M, "commands slow enough for a meaningful bound"
        c = np.array([clearance(x) for x in q])
        assert c[:k_trip].min() >= FLOOR_M - 1e-12
        assert c.min() >= FLOOR_M - bound - 1e-9, (c.min(), bound)
        # Braked to rest within the limits and held still, however hard it is pushed.
        held = v[k_trip + 100 :]
        assert len(held) > 500 and np.max(np.abs(held)) == 0.0
        np.testing.assert_array_equal(q[-1], q[k_trip + 100])
        assert bridge.counter_snapshot()["collision_guard_refused"] > 500
        # A commander oscillating across the floor (3 mm <-> 8 mm): still one trip, the mode
        # stays "fault" (no chatter), the reference only ratchets outwards, within the band.
        n_osc = len(q)
        _, q_osc, v_osc = dither(robot, clearance, 0.003, 0.008)
        run.run(q_osc, v_osc, duration_s=1.5)
        q, v, _, latched = spy.arrays()
        c_osc = np.array([clearance(x) for x in q[n_osc:]])
        assert latched[n_osc:].all() and bridge.counter_snapshot()["collision_guard_trips"] == 1
        assert np.all(np.diff(c_osc) >= -1e-12) and c_osc[-1] < RELEASE_M
        assert c_osc[-1] > c_osc[0] + 0.002, "it followed the outward halves"
        # Pull out from where it stopped: followed at once, never closer; released at 10 mm.
        n_held = len(q)
        run.run(*towards(q[-1], path_q(robot, 0.6), 0.6), duration_s=0.8)
        q, v, _, latched = spy.arrays()
        c_out = np.array([clearance(x) for x in q[n_held:]])
        still = latched[n_held:]
        assert np.all(np.diff(c_out[still]) >= -1e-12), "pulled apart only while latched"
        k_release = int(np.argmin(still))
        assert k_release > 0 and c_out[k_release] >= RELEASE_M > c_out[k_release - 1]
        assert bridge.mode == "following"
        # Released, it follows an operator working close to the body (6 mm <-> 14 mm).
        q_mid, q_dither, v_dither = dither(robot, clearance, 0.006, 0.014)
        run.run(*towards(q[-1], q_mid, 0.3), duration_s=0.4)
        n_dither = len(spy.arrays()[0])
        run.run(q_dither, v_dither, duration_s=1.0)
        q, v, _, latched = spy.arrays()
        c_dither = np.array([clearance(x) for x in q[n_dither:]])
        assert FLOOR_M < c_dither.min() < 0.007 and c_dither.max() > 0.013
        assert not latched[n_dither:].any()
        # Push in again: the guard is armed again.
        run.run(*towards(q[-1], path_q(robot, 1.0), 1.5), duration_s=1.0)
        q, v, _, latched = spy.arrays()
    assert bridge.counter_snapshot()["collision_guard_trips"] == 2
    assert transitions(run.modes) == [
        "following",
        "fault",
        "following",
        "fault",
    ], transitions(run.modes)
    check_limits(robot, bridge, q, v)


def test_without_the_guard_the_same_commander_drives_through_the_torso(
    robot: RobotModel, clearance: Independent, sim_clock: SimClock
) -> None:
    """Control: the commander of the test above really ignores the barrier."""
    bridge = make_bridge(robot, 0.6, collision_floor_m=0.0)
    spy = GuardSpy(bridge)
    with bridge.driver:
        Stepper(bridge, sim_clock).run(*along(robot, 0.6, 1.0), duration_s=2.0)
    q = spy.arrays()[0]
    assert min(clearance(x) for x in q) < -0.03
    assert bridge.mode == "following"


def test_a_robot_started_in_contact_is_in_fault_until_pulled_out(
    robot: RobotModel, clearance: Independent, sim_clock: SimClock
) -> None:
    bridge = make_bridge(robot, 0.8)  # -6.5 mm
    spy = GuardSpy(bridge)
    run = Stepper(bridge, sim_clock)
    with bridge.driver:
        run.run(None, None, duration_s=0.02)
        assert bridge.mode == "fault" and bridge.counter_snapshot()["collision_guard_trips"] == 1
        start = spy.arrays()[0][-1]
        # A command further in is not followed; one out is.
        run.run(*towards(start, path_q(robot, 0.9), 0.5), duration_s=0.2)
        np.testing.assert_array_equal(spy.arrays()[0][-1], start)
        run.run(*towards(start, path_q(robot, 0.6), 1.0), duration_s=1.5)
        q, v, _, _ = spy.arrays()
    assert bridge.mode == "following"
    assert clearance(q[-1]) > 0.03
    assert bridge.counter_snapshot()["collision_guard_trips"] == 1
    check_limits(robot, bridge, q, v)


def test_at_rest_far_from_contact_the_guard_costs_no_evaluation(
    robot: RobotModel, sim_clock: SimClock
) -> None:
    bridge = RobotBridge(from_mapping(BridgeConfig, {}), robot)
    guard = bridge.guard
    assert guard is not None
    run = Stepper(bridge, sim_clock)
    with bridge.driver:
        run.run(lambda t: robot.q_neutral, lambda t: np.zeros(robot.nv), 0.2)
        n = guard.evaluations
        run.run(lambda t: robot.q_neutral, lambda t: np.zeros(robot.nv), 1.0)
    assert guard.evaluations == n
    assert bridge.mode == "following"


# ---------------------------------------------------------------------- over Zenoh


def test_over_zenoh_the_guard_holds_a_barrier_ignoring_commander_and_the_preview_shows_it(
    robot: RobotModel, clearance: Independent
) -> None:
    overrides = {"driver": {"options": {"initial_position_rad": initial(robot, 0.6)}}}
    with bridge_rig(overrides, robot_model=robot) as rig:
        spy = GuardSpy(rig.bridge)
        q_of_t, v_of_t = along(robot, 0.6, 1.0)
        seq = rig.stream(q_of_t, 2.4, v_of_t=v_of_t)  # reaches the floor after ~0.85 s
        fault_state = rig.states.wait_for(lambda m: m.mode == "fault", 2.0)
        fault_diag = rig.diags.wait_for(lambda d: d.status.startswith("fault: collision"), 3.0)
        # Pull out from where the robot is (the IK re-anchors on the measured state).
        q_meas = np.array(rig.states.latest().position_rad)
        q_of_t, v_of_t = towards(q_meas, path_q(robot, 0.6), 0.6)
        seq = rig.stream(q_of_t, 1.0, seq0=seq, v_of_t=v_of_t)
        back = rig.states.wait_for(lambda m: m.mode == "following", 2.0)
        diag = rig.diags.wait_for(
            lambda d: (
                d.counters.get("collision_guard_trips") == 1
                and d.values.get("collision_guard_latched") == 0.0
            ),
            3.0,
        )
        states = rig.states.snapshot()
        q, v, dt, latched = spy.arrays()
    assert fault_state is not None and back is not None and diag is not None
    assert fault_diag is not None and PAIR in fault_diag.status, fault_diag
    assert diag.counters["collision_guard_trips"] == 1
    assert {s.stage for s in diag.latencies} >= {"collision_guard"}
    modes = transitions([s.mode for s in states])
    # One fault, between following before and after. (A watchdog hold may come in between
    # too: with a core busy, this test's own commander once paused past the watchdog.)
    assert modes.count("fault") == 1 and modes[-1] == "following", modes
    i = modes.index("fault")
    assert modes[i - 1 : i + 2] == ["following", "fault", "following"], modes
    # The reference (the setpoints sent to the driver) and the measured state.
    k_trip = int(np.argmax(latched))
    bound = braking_bound_m(robot, v[k_trip - 1])
    assert bound < 0.6 * FLOOR_M, "commands slow enough for a meaningful bound"
    c_ref = min(clearance(x) for x in q)
    assert c_ref >= FLOOR_M - bound - 1e-9, (c_ref, bound)
    qs = np.array([s.position_rad for s in states])
    c_meas = min(clearance(x) for x in qs)
    assert c_meas >= FLOOR_M - bound - 1e-9, (c_meas, bound)
    assert_within_limits(rig.spec, qs, np.array([s.velocity_rad_s for s in states]))
    assert_within_limits(rig.spec, q, v)
    dt = np.clip(dt, 0.1 * DT_S, 10 * DT_S)  # the bridge's clamp of its time step
    assert np.max(np.abs(np.diff(v, axis=0)) / dt[:, None] / robot.a_max) <= 1 + 1e-6
    # The preview's status panel shows the fault and the pair.
    board = StatusBoard()
    t_now = time.time_ns()
    board.on_diagnostics(Received(fault_diag, t_now))
    text = board.markdown(t_now, Received(fault_state, t_now), None, None, 1000.0)
    assert "fault: collision_guard: " + PAIR in text and "**bridge mode:** fault" in text
