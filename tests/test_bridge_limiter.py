"""The bridge's motion limiter: position, velocity and acceleration limits hold at every step,
whatever the commands (steps, jumps beyond the limits, reversals), and it converges."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from astro_teleop.services.robot_bridge.limiter import (
    MotionLimiter,
    limit_envelope,
    stopping_speed,
)
from astro_teleop.services.robot_bridge.spec import RobotSpec

TINY = RobotSpec(
    joint_names=("a", "b", "c"),
    q_lower=np.array([-1.0, 0.0, -0.2]),
    q_upper=np.array([1.0, 2.5, 0.2]),
    v_max=np.array([2.0, 3.0, 1.0]),
    a_max=np.array([10.0, 5.0, 20.0]),
    q_neutral=np.array([0.0, 1.0, 0.0]),
)


def run(limiter: MotionLimiter, targets: list[np.ndarray | None], dts: list[float]) -> None:
    """Step through the targets, asserting the limits after every step."""
    s = limiter.spec
    v_prev = limiter.v.copy()
    for target, dt in zip(targets, dts, strict=True):
        q, v = limiter.step(dt, target)
        assert np.all(q >= s.q_lower - 1e-12) and np.all(q <= s.q_upper + 1e-12), q
        assert np.all(np.abs(v) <= s.v_max * (1 + 1e-12)), v
        accel = np.abs(v - v_prev) / dt
        assert np.all(accel <= s.a_max * (1 + 1e-9)), (accel, dt)
        v_prev = v


target_strategy = st.one_of(
    st.none(),
    st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3).map(np.array),
)


@settings(max_examples=40, deadline=None)
@given(
    targets=st.lists(target_strategy, min_size=1, max_size=8),
    hold_steps=st.integers(1, 40),
    dt_ms=st.sampled_from([1.0, 2.0]),
)
def test_limits_hold_for_adversarial_targets(
    targets: list[np.ndarray | None], hold_steps: int, dt_ms: float
) -> None:
    """Random targets (beyond the limits too) and brakes, with steps of irregular length."""
    limiter = MotionLimiter(TINY, max_dt_s=0.005)
    limiter.reset(TINY.q_neutral)
    seq = [t for t in targets for _ in range(hold_steps)]
    dts = [dt_ms * 1e-3 * (0.2 + 1.8 * ((k * 7919) % 13) / 12) for k in range(len(seq))]
    run(limiter, seq, dts)


def test_steps_converge_without_overshoot_at_the_limits() -> None:
    """A step to each position limit arrives exactly there, at rest, without crossing it."""
    limiter = MotionLimiter(TINY)
    limiter.reset(TINY.q_neutral)
    dt = 0.002
    for target in (TINY.q_upper, TINY.q_lower, TINY.q_neutral):
        run(limiter, [target] * 900, [dt] * 900)
        np.testing.assert_allclose(limiter.q, target, atol=1e-9)
        assert limiter.at_rest


def test_reaches_full_speed_and_time_is_near_optimal() -> None:
    """A long move reaches v_max and takes about d/v + v/a (bang-coast-bang)."""
    spec = RobotSpec(
        ("j",),
        np.array([-10.0]),
        np.array([10.0]),
        np.array([2.0]),
        np.array([8.0]),
        np.array([-5.0]),
    )
    limiter = MotionLimiter(spec)
    limiter.reset(spec.q_neutral)
    dt, steps, peak = 0.002, 0, 0.0
    while not (abs(limiter.q[0] - 5.0) < 1e-9 and limiter.at_rest) and steps < 10_000:
        limiter.step(dt, np.array([5.0]))
        peak = max(peak, abs(limiter.v[0]))
        steps += 1
    optimal_s = 10.0 / 2.0 + 2.0 / 8.0
    assert peak == pytest.approx(2.0)
    assert optimal_s <= steps * dt <= optimal_s + 0.05


def test_brake_from_full_speed_stops_within_the_stopping_distance() -> None:
    spec = TINY
    limiter = MotionLimiter(spec)
    limiter.reset(np.array([-1.0, 0.0, -0.2]), v=spec.v_max)
    dt = 0.002
    start = limiter.q.copy()
    run(limiter, [None] * 400, [dt] * 400)
    assert limiter.at_rest
    travelled = limiter.q - start
    expected = spec.v_max**2 / (2 * spec.a_max)
    # Position limits win over the braking distance (joint c starts 0.4 rad from its limit).
    np.testing.assert_array_less(travelled, np.minimum(expected, spec.q_upper - start) + 0.01)
    assert np.all(limiter.q <= spec.q_upper)


def test_moving_towards_a_limit_brakes_in_time() -> None:
    """Commanded far beyond the upper limit at full speed: it stops at the limit, not past."""
    limiter = MotionLimiter(TINY)
    limiter.reset(TINY.q_lower, v=TINY.v_max)
    run(limiter, [np.full(3, 100.0)] * 1000, [0.002] * 1000)
    np.testing.assert_allclose(limiter.q, TINY.q_upper, atol=1e-6)


def test_stopping_speed_matches_the_discrete_stop() -> None:
    """From v_stop(d) the discrete scheme stops after exactly d (the formula's derivation)."""
    a, dt = np.array([7.0]), 0.002
    for n in (1, 5, 40):
        v = n * a * dt
        d = a * dt**2 * n * (n + 1) / 2
        np.testing.assert_allclose(stopping_speed(d, a, dt), v, rtol=1e-12)


def test_dt_must_be_positive() -> None:
    limiter = MotionLimiter(TINY)
    limiter.reset(TINY.q_neutral)
    with pytest.raises(ValueError, match="dt_s"):
        limiter.step(0.0, TINY.q_neutral)


@settings(max_examples=200, deadline=None)
@given(
    d=st.floats(0.0, 3.0),
    frac=st.floats(0.0, 1.0),
    dt=st.floats(1e-4, 0.02),
    dt_next=st.floats(1e-4, 0.02),
    a=st.floats(0.5, 50.0),
)
def test_limit_envelope_never_needs_more_than_a_max(
    d: float, frac: float, dt: float, dt_next: float, a: float
) -> None:
    """From any speed within the envelope, the next step (of any length) can decelerate by
    at most a_max and still be within the envelope, and the limit is not crossed."""
    acc = np.array([a])
    v = frac * limit_envelope(np.array([d]), acc, dt)
    d_next = d - v * dt
    assert d_next >= -1e-12
    v_next = np.maximum(v - a * dt_next, 0.0)
    assert v_next <= limit_envelope(d_next, acc, dt_next) + 1e-9
