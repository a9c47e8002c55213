"""Robot drivers (simulated Astro, hardware placeholder), the registry and the bridge config."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers_bridge import astro_spec

from astro_teleop.common.config import ConfigError, from_mapping, load_toml
from astro_teleop.common.messages import GraspIntent, now_ns
from astro_teleop.services.robot_bridge.bridge import RobotBridge
from astro_teleop.services.robot_bridge.config import BridgeConfig
from astro_teleop.services.robot_bridge.drivers import (
    DRIVERS,
    DriverCommand,
    DriverError,
    DriverUnavailableError,
    RobotDriver,
    make_driver,
)
from astro_teleop.services.robot_bridge.drivers.sim_astro import SimAstro, SimAstroConfig
from astro_teleop.services.robot_bridge.limiter import MotionLimiter

SPEC = astro_spec()
BRIDGE_TOML = Path(__file__).resolve().parents[1] / "services" / "robot_bridge" / "bridge.toml"


def drive(sim: SimAstro, targets: np.ndarray, duration_s: float, period_s: float = 0.002) -> list:
    """Stream rate-limited setpoints towards ``targets`` like the bridge; return the states."""
    limiter = MotionLimiter(SPEC)
    limiter.reset(sim.read_state().q)
    pause = threading.Event()
    states = []
    offset = now_ns() - time.monotonic_ns()
    t_end = time.monotonic() + duration_s
    last = time.monotonic_ns()
    while time.monotonic() < t_end:
        t = time.monotonic_ns()
        states.append(sim.read_state())
        q, v = limiter.step(max((t - last) * 1e-9, 1e-4), targets)
        last = t
        sim.send_command(DriverCommand(q, v, None, t + offset))
        pause.wait(period_s)
    return states


def test_registry_has_both_drivers_with_their_configs() -> None:
    assert set(DRIVERS) >= {"sim_astro", "astro_hardware"}
    for name, entry in DRIVERS.items():
        assert issubclass(entry.driver_cls, RobotDriver)  # type: ignore[arg-type]
        assert entry.driver_cls.name == name  # type: ignore[attr-defined]


def test_sim_follows_setpoints_within_limits_and_settles() -> None:
    cfg = SimAstroConfig(initial_position_rad={"left_elbow": 0.2})
    with make_driver("sim_astro", cfg, SPEC) as sim:
        assert sim.is_connected
        start = sim.read_state()
        assert start.q[SPEC.index["left_elbow"]] == pytest.approx(0.2)
        target = SPEC.q_neutral.copy()
        target[SPEC.index["left_elbow"]] = 2.2
        target[SPEC.index["torso_yaw"]] = -0.6
        states = drive(sim, target, 1.4)  # type: ignore[arg-type]
    q = np.array([s.q for s in states])
    v = np.array([s.qd for s in states])
    assert np.all(q >= SPEC.q_lower) and np.all(q <= SPEC.q_upper)
    assert np.all(np.abs(v) <= SPEC.v_max)
    np.testing.assert_allclose(q[-1], target, atol=2e-3)
    assert np.max(np.abs(v[-1])) < 0.05
    assert not sim.is_connected


def test_sim_command_latency_delays_the_response() -> None:
    """A setpoint takes effect only after command_latency_ms."""
    cfg = SimAstroConfig(command_latency_ms=80.0, max_interpolation_ms=10.0)
    with make_driver("sim_astro", cfg, SPEC) as sim:
        q0 = sim.read_state().q
        target = q0.copy()
        target[0] += 0.01
        sim.send_command(DriverCommand(target, np.zeros(SPEC.n), None, now_ns()))
        time.sleep(0.03)  # the servo starts moving 80 - 10 ms after the send
        assert np.max(np.abs(sim.read_state().q - q0)) == 0.0, "moved before the latency"
        time.sleep(0.2)
        assert sim.read_state().q[0] == pytest.approx(target[0], abs=1e-4)


def test_sim_grasp_closes_at_its_rate_and_switches_type_only_when_open() -> None:
    cfg = SimAstroConfig(command_latency_ms=0.0, closure_rate_per_s=4.0)
    with make_driver("sim_astro", cfg, SPEC) as sim:
        q = sim.read_state().q
        hold_still = np.zeros(SPEC.n)

        def grasp(kind: str, closure: float) -> None:
            cmd = DriverCommand(q, hold_still, [GraspIntent("left", kind, closure)], now_ns())
            sim.send_command(cmd)

        grasp("power", 1.0)
        time.sleep(0.1)
        left = sim.read_state().grasps[0]
        assert left.side == "left"
        assert 0.2 < left.closure < 0.6, "closure rate 4/s: about 0.4 after 0.1 s"
        time.sleep(0.25)
        assert sim.read_state().grasps[0].closure == pytest.approx(1.0)
        grasp("pinch", 1.0)
        seen = []
        t_end = time.monotonic() + 0.8
        while time.monotonic() < t_end:
            g = sim.read_state().grasps[0]
            seen.append((g.grasp_type, g.closure))
            time.sleep(0.005)
        switched = [c for kind, c in seen if kind == "pinch"]
        assert switched, "the type never switched"
        first_pinch = seen.index(next(s for s in seen if s[0] == "pinch"))
        assert seen[first_pinch][1] <= cfg.grasp_open_threshold + 0.05
        assert all(kind == "power" for kind, _ in seen[:first_pinch])
        assert seen[-1] == ("pinch", pytest.approx(1.0))
        right = sim.read_state().grasps[1]
        assert (right.side, right.closure) == ("right", 0.0), "the other hand did not move"


def test_sim_hold_stops_following() -> None:
    with make_driver("sim_astro", SimAstroConfig(command_latency_ms=20.0), SPEC) as sim:
        q0 = sim.read_state().q
        far = q0.copy()
        far[1] += 0.5
        sim.send_command(DriverCommand(far, np.zeros(SPEC.n), None, now_ns()))
        sim.hold()  # before the setpoint took effect: it never does
        time.sleep(0.08)
        np.testing.assert_allclose(sim.read_state().q, q0, atol=1e-12)


def test_sim_refuses_use_before_connect_and_bad_options() -> None:
    sim = make_driver("sim_astro", SimAstroConfig(), SPEC)
    with pytest.raises(DriverError, match="not connected"):
        sim.read_state()
    with pytest.raises(ConfigError) as info:
        make_driver("sim_astro", SimAstroConfig(initial_position_rad={"knee": 0.1}), SPEC)
    assert info.value.key == "driver.options.initial_position_rad.knee"
    assert "left_elbow" in info.value.reason


def test_hardware_driver_fails_with_a_clear_message() -> None:
    hw = make_driver("astro_hardware", from_mapping(DRIVERS["astro_hardware"].config_cls, {}), SPEC)
    with pytest.raises(DriverUnavailableError) as info:
        hw.connect()
    msg = str(info.value)
    for needle in ("Apptronik", "sdk_module", "address", 'type = "sim_astro"'):
        assert needle in msg
    assert not hw.is_connected
    with pytest.raises(DriverError):
        hw.read_state()
    configured = make_driver(
        "astro_hardware",
        from_mapping(
            DRIVERS["astro_hardware"].config_cls,
            {"sdk_module": "json", "address": "10.0.0.2"},
        ),
        SPEC,
    )
    with pytest.raises(DriverUnavailableError, match="not wired in yet"):
        configured.connect()


def test_unknown_driver_type_names_the_key_and_the_registered_drivers() -> None:
    with pytest.raises(ConfigError) as info:
        from_mapping(BridgeConfig, {"driver": {"type": "astro_v2"}})
    assert info.value.key == "driver.type"
    assert "'astro_hardware', 'sim_astro'" in info.value.reason


def test_driver_options_are_checked_by_the_chosen_driver() -> None:
    with pytest.raises(ConfigError) as info:
        from_mapping(BridgeConfig, {"driver": {"options": {"latency_ms": 3.0}}})
    assert info.value.key == "driver.options.latency_ms"
    assert "command_latency_ms" in info.value.reason
    with pytest.raises(ConfigError) as info:
        from_mapping(BridgeConfig, {"driver": {"options": {"servo_bandwidth_hz": -1}}})
    assert info.value.key == "driver.options.servo_bandwidth_hz"
    cfg = from_mapping(BridgeConfig, {"driver": {"options": {"command_latency_ms": 3}}})
    assert isinstance(cfg.driver.parsed, SimAstroConfig)
    assert cfg.driver.parsed.command_latency_ms == 3.0


def test_bridge_config_checks_its_own_values() -> None:
    with pytest.raises(ConfigError) as info:
        from_mapping(BridgeConfig, {"watchdog_timeout_ms": 0})
    assert info.value.key == "watchdog_timeout_ms"
    with pytest.raises(ConfigError) as info:
        from_mapping(BridgeConfig, {"rate_hz": 500, "watchdog_timeout_ms": 3})
    assert "two loop periods" in info.value.reason
    with pytest.raises(ConfigError) as info:
        from_mapping(BridgeConfig, {"watchdog_timeout": 100})
    assert "watchdog_timeout_ms" in info.value.reason


def test_shipped_example_config_loads_with_the_defaults() -> None:
    cfg = load_toml(BridgeConfig, BRIDGE_TOML)
    default = BridgeConfig()
    assert cfg.rate_hz == default.rate_hz == 500.0
    assert cfg.watchdog_timeout_ms == 100.0
    assert cfg.driver.type == "sim_astro"
    assert cfg.driver.parsed == SimAstroConfig()


class FlakySim(SimAstro):
    """The simulated Astro with a switchable communication fault (a dropped link)."""

    fail = False

    def read_state(self):  # type: ignore[no-untyped-def]
        if self.fail:
            raise DriverError("link to the controller lost")
        return super().read_state()


def test_bridge_reports_a_driver_fault_holds_and_recovers() -> None:
    bridge = RobotBridge(from_mapping(BridgeConfig, {}), SPEC)
    bridge.driver = sim = FlakySim(SimAstroConfig(), SPEC)
    with sim:
        bridge.step(0.002)
        assert bridge.joint_state().mode == "holding"  # type: ignore[union-attr]
        sim.fail = True
        bridge.step(0.002)
        bridge.step(0.002)
        msg = bridge.joint_state()
        assert msg is not None and msg.mode == "fault"
        assert bridge.counter_snapshot()["driver_errors"] == 2
        assert bridge.diagnostics().status == "fault: link to the controller lost"
        sim.fail = False
        bridge.step(0.002)
        assert bridge.joint_state().mode == "holding"  # type: ignore[union-attr]
        np.testing.assert_allclose(bridge.limiter.q, sim.read_state().q, atol=1e-9)
