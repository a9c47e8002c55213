"""The robot bridge end to end over real Zenoh on loopback, with the simulated Astro.

Each test runs a router, the bridge (its own peer session, in a thread) and a test peer that
publishes commands and records JointState and Diagnostics.
"""

from __future__ import annotations

import threading
import time

import msgpack
import numpy as np
from helpers_bridge import (
    SetpointSpy,
    assert_within_limits,
    bridge_rig,
    grasp_command,
    joint_command,
    max_setpoint_accel_ratio,
)

from astro_teleop.common.messages import SCHEMA_VERSION, now_ns

MS = 1_000_000
# Slack for this shared 2-core machine's scheduling on top of the nominal bounds [ms].
SCHED_SLACK_MS = 50.0


def states_array(states: list) -> tuple[np.ndarray, np.ndarray]:
    return (
        np.array([s.position_rad for s in states]),
        np.array([s.velocity_rad_s for s in states]),
    )


def test_follows_commands_within_limits_and_reports_latency() -> None:
    with bridge_rig() as rig:
        spec = rig.spec
        spy = SetpointSpy(rig.bridge)
        start = np.array(rig.states.latest().position_rad)
        assert rig.states.latest().mode == "holding", "no command yet: holding"
        target = start.copy()
        target[spec.index["left_elbow"]] = 2.3
        target[spec.index["torso_yaw"]] = 0.8
        target[spec.index["right_shoulder_pitch"]] = -1.5
        origin = now_ns() - 5 * MS  # as if the trackers were sensed 5 ms before
        seq = 0
        pause = threading.Event()
        t_end = time.monotonic() + 5.0  # ~0.8 s on an idle machine
        while time.monotonic() < t_end:
            rig.send(joint_command(spec, target, seq, origin_ns=origin))
            seq += 1
            pause.wait(0.004)
            last = rig.states.latest()
            if seq > 50 and np.max(np.abs(np.array(last.position_rad) - target)) < 1e-3:
                break
        last = rig.states.latest()
        states = rig.states.snapshot()
        diag = rig.diags.wait_for(lambda d: d.counters.get("commands_applied", 0) > 50, 2.0)
    assert last.mode == "following"
    np.testing.assert_allclose(last.position_rad, target, atol=5e-3)
    q, v = states_array(states)
    assert_within_limits(spec, q, v)
    peak = np.max(np.abs(v), axis=0)
    assert peak[spec.index["torso_yaw"]] > 0.9 * spec.v_max[spec.index["torso_yaw"]]
    sq, sv = spy.arrays()[:2]
    assert_within_limits(spec, sq, sv)
    assert max_setpoint_accel_ratio(spy, spec) <= 1 + 1e-6
    assert seq - 10 <= last.last_command_seq <= seq - 1
    assert 0 < last.command_latency_ms < 50
    assert last.end_to_end_latency_ms > 5.0
    assert diag is not None
    stages = {s.stage: s for s in diag.latencies}
    assert {"command->apply", "receive->apply", "end_to_end", "tick"} <= set(stages)
    assert stages["end_to_end"].p50_ms > stages["command->apply"].p50_ms
    assert diag.service == "bridge"
    assert diag.rate_hz > 100, "500 Hz nominal; far less only on an overloaded machine"
    assert diag.counters["command_invalid"] == 0


def test_watchdog_holds_within_timeout_and_brakes_within_limits() -> None:
    # Commands may be 150 ms old when applied: the watchdog (100 ms) holds first, not the age.
    with bridge_rig({"max_command_age_ms": 150.0}) as rig:
        spec = rig.spec
        spy = SetpointSpy(rig.bridge)
        j = spec.index["left_shoulder_pitch"]
        target = np.array(rig.states.latest().position_rad)
        target[j] = -2.8
        rig.stream(lambda t: target, 0.3)
        moving = rig.states.latest()
        t_last = rig.bridge.commands.latest().received_ns
        hold = rig.states.wait_for(
            lambda m: m.mode == "holding" and m.header.stamp_ns > t_last, 1.0
        )
        rest = rig.states.wait_for(
            lambda m: m.mode == "holding" and np.max(np.abs(m.velocity_rad_s)) < 1e-3, 2.0
        )
        states = rig.states.snapshot()
        diag = rig.diags.wait_for(lambda d: d.counters.get("watchdog_trips", 0) >= 1, 2.0)
    assert moving.mode == "following"
    assert abs(moving.velocity_rad_s[j]) > 1.0, "the robot was moving when commands stopped"
    assert hold is not None and rest is not None
    reaction_ms = (hold.header.stamp_ns - t_last) / MS
    before = [s for s in states if s.header.stamp_ns < hold.header.stamp_ns][-1]
    tick_gap_ms = (hold.header.stamp_ns - before.header.stamp_ns) / MS
    print(f"watchdog reaction {reaction_ms:.1f} ms (tick gap {tick_gap_ms:.1f} ms)")
    assert before.mode == "following"
    # Holding from the first tick after the timeout: 100 ms + one (here: the actual) period.
    assert 100.0 <= reaction_ms <= 100.0 + tick_gap_ms + 0.5
    assert reaction_ms <= 100.0 + 2.0 + SCHED_SLACK_MS
    braking_s = (rest.header.stamp_ns - hold.header.stamp_ns) * 1e-9
    assert braking_s < spec.v_max[j] / spec.a_max[j] + 0.2
    q, v = states_array(states)
    assert_within_limits(spec, q, v)
    assert max_setpoint_accel_ratio(spy, spec) <= 1 + 1e-6
    # It stopped short of the target: it braked, it did not carry on.
    assert rest.position_rad[j] > target[j] + 0.1
    after = [s for s in states if s.header.stamp_ns >= hold.header.stamp_ns]
    assert all(s.mode == "holding" for s in after)
    assert diag is not None and diag.counters["watchdog_trips"] == 1
    assert "watchdog" in diag.status


def test_stale_out_of_order_and_malformed_commands_do_not_resume_fresh_ones_do() -> None:
    with bridge_rig({"max_command_age_ms": 50.0}) as rig:
        spec = rig.spec
        spy = SetpointSpy(rig.bridge)
        here = np.array(rig.states.latest().position_rad)
        seq = rig.stream(lambda t: here, 0.1)
        t_last = rig.bridge.commands.latest().received_ns
        assert rig.states.wait_for(
            lambda m: m.mode == "holding" and m.header.stamp_ns > t_last, 1.0
        )
        before = rig.counters()
        far = here.copy()
        far[spec.index["right_elbow"]] = 0.3
        rig.send(joint_command(spec, far, seq + 10, stamp_ns=now_ns() - 200 * MS))  # stale
        rig.send(joint_command(spec, far, seq - 5))  # out of order
        rig.send_raw(b"\xc1 not msgpack")  # malformed
        nan = joint_command(spec, far, seq + 11)
        body = {
            "type": "joint_command",
            "schema": SCHEMA_VERSION,
            "header": vars(nan.header),
            "names": nan.names,
            "position_rad": [float("nan")] * spec.n,
            "velocity_rad_s": nan.velocity_rad_s,
            "source_seq": -1,
            "state_seq": -1,
        }
        rig.send_raw(msgpack.packb(body))  # NaN: does not decode
        rig.send(joint_command(spec, far[:-1], seq + 12, names=list(spec.joint_names[:-1])))
        beyond = far.copy()
        beyond[spec.index["neck_roll"]] = spec.q_upper[spec.index["neck_roll"]] + 0.2
        rig.send(joint_command(spec, beyond, seq + 13))  # out of limits
        time.sleep(0.2)
        during = rig.states.snapshot()
        after = rig.counters()
        # A fresh, in-order command far away resumes, without a jump.
        t_resume = now_ns()
        rig.stream(lambda t: far, 0.4, seq0=seq + 20)
        resumed = rig.states.wait_for(
            lambda m: m.mode == "following" and m.header.stamp_ns > t_resume, 1.0
        )
        states = rig.states.snapshot()
    delta = {k: after[k] - before.get(k, 0) for k in after}
    assert delta["command_stale"] == 1
    assert delta["command_out_of_order"] == 1
    assert delta["command_dropped_malformed"] == 2
    assert delta["command_invalid"] == 2
    assert delta["commands_applied"] == 0
    assert all(s.mode == "holding" for s in during if s.header.stamp_ns > t_last + 110 * MS)
    assert resumed is not None
    resume_ms = (resumed.header.stamp_ns - t_resume) / MS
    assert resume_ms < 10.0 + SCHED_SLACK_MS
    assert max_setpoint_accel_ratio(spy, spec) <= 1 + 1e-6
    q, v = states_array(states)
    assert_within_limits(spec, q, v)
    j = spec.index["right_elbow"]
    assert abs(states[-1].position_rad[j] - 0.3) < abs(here[j] - 0.3), "it moved towards it"


def test_adversarial_commands_never_exceed_position_or_velocity_limits() -> None:
    rng = np.random.default_rng(7)
    with bridge_rig() as rig:
        spec = rig.spec
        spy = SetpointSpy(rig.bridge)
        span = spec.q_upper - spec.q_lower
        seq, target = 0, spec.q_neutral.copy()
        pause = threading.Event()
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            if seq % 12 == 0:  # a new random jump every ~50 ms, often to a limit
                target = spec.q_lower + span * rng.choice([0.0, 1.0, rng.random()], spec.n)
            v_ff = rng.uniform(-1, 1, spec.n) * spec.v_max
            cmd_q = target
            if seq % 25 == 0:  # now and then far beyond a limit: rejected
                cmd_q = target + rng.choice([-1.0, 1.0], spec.n) * span
            rig.send(joint_command(spec, cmd_q, seq, v=v_ff))
            seq += 1
            pause.wait(0.004)
        states = rig.states.snapshot()
        counters = rig.counters()
    q, v = states_array(states)
    assert len(states) > 100
    assert_within_limits(spec, q, v)
    sq, sv = spy.arrays()[:2]
    assert_within_limits(spec, sq, sv)
    assert max_setpoint_accel_ratio(spy, spec) <= 1 + 1e-6
    assert np.max(np.abs(v) / spec.v_max) > 0.5, "the commands did move the robot"
    assert counters["command_invalid"] >= seq // 25 - 1


def test_grasps_follow_commands_and_freeze_on_watchdog() -> None:
    with bridge_rig() as rig:
        spec = rig.spec
        here = np.array(rig.states.latest().position_rad)
        pause = threading.Event()
        seq = 0
        t_end = time.monotonic() + 0.3
        while time.monotonic() < t_end:
            rig.send(joint_command(spec, here, seq))
            if seq % 10 == 0:
                rig.send_grasp(grasp_command(seq // 10, ("power", 1.0), ("pinch", 0.0)))
            seq += 1
            pause.wait(0.004)
        t_last = rig.bridge.commands.latest().received_ns
        hold = rig.states.wait_for(
            lambda m: m.mode == "holding" and m.header.stamp_ns > t_last, 1.0
        )
        time.sleep(0.05)
        a = rig.states.latest().grasps
        time.sleep(0.15)
        b = rig.states.latest().grasps
    assert hold is not None
    left_a, right_a = a
    assert (left_a.side, left_a.grasp_type) == ("left", "power")
    assert 0.3 < left_a.closure < 0.95, "closing at 2/s for about 0.3 s"
    assert (right_a.grasp_type, right_a.closure) == ("pinch", 0.0), "switched while open"
    assert b[0].closure == left_a.closure, "the hand froze when the commands stopped"


def test_liveliness_token_and_stop_publish_disconnected() -> None:
    with bridge_rig({"network": {"robot_id": "astro-7"}}) as rig:
        key = rig.bridge.keys.alive("bridge")
        assert key.endswith("astro-7/alive/bridge")
        # A subscriber with history sees the token however late the bridge declared it (a
        # one-shot get can miss it on a busy machine).
        seen: list[str] = []
        up = threading.Event()

        def on_token(sample) -> None:
            seen.append(str(sample.key_expr))
            up.set()

        sub = rig.session.liveliness().declare_subscriber(key, on_token, history=True)
        assert up.wait(30.0), "the bridge declared no liveliness token"
        sub.undeclare()
        assert set(seen) == {key}
        states = rig.states
    final = states.wait_for(lambda m: m.mode == "disconnected", 2.0)
    assert final is not None, "the bridge announces it stopped"
