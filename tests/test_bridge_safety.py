"""The bridge's command validation and watchdog, without Zenoh (the service tests cover both
end to end)."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from helpers_bridge import astro_spec, joint_command

from astro_teleop.common.config import from_mapping
from astro_teleop.common.messages import GraspCommand, GraspIntent, Header, encode, now_ns
from astro_teleop.services.robot_bridge.bridge import RobotBridge
from astro_teleop.services.robot_bridge.config import BridgeConfig
from astro_teleop.services.robot_bridge.safety import (
    CommandRejectedError,
    CommandValidator,
    RejectionCounter,
    Watchdog,
)

SPEC = astro_spec()
MS = 1_000_000


def validator() -> CommandValidator:
    return CommandValidator(SPEC, max_command_age_ms=50.0, position_tolerance_rad=1e-6)


def rejected(cmd: object, kind: str = "joint") -> CommandRejectedError:
    v = validator()
    with pytest.raises(CommandRejectedError) as info:
        (v.joint_command if kind == "joint" else v.grasp_command)(cmd)  # type: ignore[arg-type]
    return info.value


def test_valid_command_in_any_joint_order_maps_to_robot_order() -> None:
    q = SPEC.q_neutral.copy()
    q[3] = 1.1
    names = list(reversed(SPEC.joint_names))
    cmd = joint_command(SPEC, q[::-1], seq=0, names=names)
    v = validator()
    v.joint_command(cmd)
    q_robot, v_robot = v.joint_targets(cmd)
    np.testing.assert_allclose(q_robot, q)
    np.testing.assert_allclose(v_robot, 0.0)


@pytest.mark.parametrize(
    ("names", "match"),
    [
        (list(SPEC.joint_names[:-1]), "missing"),
        ([*SPEC.joint_names[:-1], "tail_wag"], "unknown \\['tail_wag'\\]"),
        ([*SPEC.joint_names, "extra"], "18 given for 17"),
    ],
)
def test_wrong_joint_names_are_rejected(names: list[str], match: str) -> None:
    cmd = joint_command(SPEC, [0.0] * len(names), seq=0, names=names)
    err = rejected(cmd)
    assert err.category == "invalid"
    assert err.field == "names"
    assert re.search(match, str(err))


def test_out_of_limits_is_rejected_not_clipped() -> None:
    i = SPEC.index["left_elbow"]
    q = SPEC.q_neutral.copy()
    q[i] = SPEC.q_upper[i] + 0.01
    err = rejected(joint_command(SPEC, q, seq=0))
    assert err.category == "invalid"
    assert err.field == "position_rad[left_elbow]"
    # Within the numerical tolerance it is accepted and clipped to the limit.
    q[i] = SPEC.q_upper[i] + 5e-7
    v = validator()
    cmd = joint_command(SPEC, q, seq=0)
    v.joint_command(cmd)
    assert v.joint_targets(cmd)[0][i] == SPEC.q_upper[i]


def test_non_finite_and_too_fast_are_rejected() -> None:
    q = SPEC.q_neutral.copy()
    q[0] = float("nan")
    assert rejected(joint_command(SPEC, q, seq=0)).reason == "non-finite value"
    vel = np.zeros(SPEC.n)
    vel[2] = SPEC.v_max[2] * 1.5
    err = rejected(joint_command(SPEC, SPEC.q_neutral, seq=0, v=vel))
    assert err.field == "velocity_rad_s[left_shoulder_pitch]"


def test_stale_and_future_stamps_are_rejected() -> None:
    old = joint_command(SPEC, SPEC.q_neutral, seq=0, stamp_ns=now_ns() - 80 * MS)
    err = rejected(old)
    assert err.category == "stale"
    assert "ms old" in str(err)
    future = joint_command(SPEC, SPEC.q_neutral, seq=0, stamp_ns=now_ns() + 80 * MS)
    assert "not in sync" in str(rejected(future))
    validator().joint_command(
        joint_command(SPEC, SPEC.q_neutral, seq=0, stamp_ns=now_ns() - 10 * MS)
    )


def test_grasp_validation() -> None:
    def grasp(*intents: GraspIntent) -> GraspCommand:
        return GraspCommand(Header(seq=0, stamp_ns=now_ns()), list(intents))

    validator().grasp_command(grasp(GraspIntent("left", "pinch", 0.5), GraspIntent("right")))
    err = rejected(grasp(GraspIntent("left", "hook", 0.5)), "grasp")
    assert "'hook' not one of ['power', 'pinch']" in str(err)
    assert rejected(grasp(GraspIntent("left", "power", 1.5)), "grasp").field == "grasps[0].closure"
    assert "twice" in str(rejected(grasp(GraspIntent("left"), GraspIntent("left")), "grasp"))


def test_rejection_counter_files_by_category() -> None:
    drops = RejectionCounter()
    drops.drop("malformed_joint_command", CommandRejectedError("stale", "header", "old"))
    drops.drop("malformed_joint_command", ValueError("not msgpack"))
    drops.drop("out_of_order")
    assert drops.counts == {"stale": 1, "malformed_joint_command": 1, "out_of_order": 1}


def test_watchdog_trips_after_timeout_and_resumes_only_on_a_newer_command() -> None:
    w = Watchdog(timeout_ms=100.0)
    t0 = 1_000 * MS
    assert not w.update(None, t0), "no command yet: holding"
    assert w.update(t0, t0 + 1 * MS)
    assert w.update(t0, t0 + 100 * MS), "exactly at the timeout still follows"
    assert not w.update(t0, t0 + 101 * MS)
    assert w.trips == 1
    assert w.tripped_at_ns == t0 + 101 * MS
    # The same (expired) command cannot resume it, even if the clock went back.
    assert not w.update(t0, t0 + 50 * MS)
    assert w.trips == 1
    # A newer command resumes it.
    assert w.update(t0 + 150 * MS, t0 + 151 * MS)
    assert not w.update(t0 + 150 * MS, t0 + 260 * MS)
    assert w.trips == 2


def test_a_command_too_old_when_applied_is_not_executed() -> None:
    """The age limit holds at application: a command valid on arrival (40 ms old) that waited
    past 50 ms is not executed; the bridge holds and counts it, once."""
    bridge = RobotBridge(from_mapping(BridgeConfig, {}), SPEC)
    with bridge.driver:
        bridge.step(0.002)
        q = np.clip(SPEC.q_neutral + 0.2, SPEC.q_lower, SPEC.q_upper)
        for seq in range(100):  # retried only if this machine took > 10 ms to take it in
            t = now_ns()
            cmd = joint_command(SPEC, q, seq, stamp_ns=t - 40 * MS)
            if bridge.commands.receive(encode(cmd), now_ns()) is not None:
                break
        bridge.step(0.002, now_ns())
        fresh = bridge.joint_state()
        assert fresh is not None and fresh.mode == "following"
        while now_ns() - cmd.header.stamp_ns <= 55 * MS:
            time.sleep(max((cmd.header.stamp_ns + 55 * MS - now_ns()) * 1e-9, 0.001))
        bridge.step(0.002, now_ns())
        bridge.step(0.002, now_ns())
        held = bridge.joint_state()
        assert held is not None and held.mode == "holding"
        assert bridge.counter_snapshot()["command_stale_at_apply"] == 1
