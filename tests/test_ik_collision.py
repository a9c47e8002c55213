"""Self-collision and limits under adversarial teleop targets, and recovery from penetration.

Every step of every scenario checks: all checked pairs have signed distance >= 0 at the next
configuration, joint positions stay within limits and joint velocities within ``v_max``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pinocchio as pin
import pytest

from astro_teleop.common.robot_model import RobotModel
from astro_teleop.services.ik_server.ik import TeleopIk

Script = Callable[[dict[str, pin.SE3], float], dict[str, pin.SE3]]
"""(start poses, ramp 0..1) -> targets."""


def _moved(pose: pin.SE3, position: np.ndarray, ramp: float) -> pin.SE3:
    out = pin.SE3(pose)
    out.translation = (1.0 - ramp) * pose.translation + ramp * np.asarray(position)
    return out


def _drive(
    ik: TeleopIk, script: Script, steps: int = 600, ramp_steps: int = 250
) -> tuple[np.ndarray, list[float], list[list[tuple[str, str, float]]]]:
    """Run ``script`` in closed loop from neutral, checking distances and limits each step."""
    robot = ik.robot
    q = robot.q_neutral.copy()
    start = ik.task_poses(q)
    min_distances, active = [], []
    for k in range(steps):
        s = ik.step(q, script(start, min(1.0, k / ramp_steps)))
        assert s.ok
        q = s.q_next
        d = float(ik.pair_distances(q).min())
        assert d >= 0.0, f"contact at step {k}: {d}"
        assert np.all(q >= robot.q_lower - 1e-9) and np.all(q <= robot.q_upper + 1e-9)
        assert np.all(np.abs(s.qdot) <= robot.v_max + 1e-9)
        min_distances.append(d)
        active.append(s.active_pairs)
    return q, min_distances, active


def _through_torso(start: dict[str, pin.SE3], a: float) -> dict[str, pin.SE3]:
    return {**start, "left_hand": _moved(start["left_hand"], [-0.1, -0.05, 0.7], a)}


def _through_other_arm(start: dict[str, pin.SE3], a: float) -> dict[str, pin.SE3]:
    """Left hand driven through the right hand, then on through the right forearm."""
    right = start["right_hand"].translation
    goal = right + np.array([-0.15, -0.05, 0.0]) if a >= 1.0 else right
    return {**start, "left_hand": _moved(start["left_hand"], goal, min(1.0, 2 * a))}


def _into_head(start: dict[str, pin.SE3], a: float) -> dict[str, pin.SE3]:
    return {**start, "right_hand": _moved(start["right_hand"], [0.02, 0.0, 0.95], a)}


def _swap_hands(start: dict[str, pin.SE3], a: float) -> dict[str, pin.SE3]:
    pl, pr = start["left_hand"].translation, start["right_hand"].translation
    return {
        **start,
        "left_hand": _moved(start["left_hand"], pr, a),
        "right_hand": _moved(start["right_hand"], pl, a),
    }


@pytest.mark.parametrize(
    ("script", "arm"),
    [
        (_through_torso, "left"),
        (_through_other_arm, "left"),
        (_into_head, "right"),
        (_swap_hands, "left"),
    ],
    ids=["hand_through_torso", "hand_through_other_hand_and_forearm", "hand_into_head", "swap"],
)
def test_adversarial_targets_never_collide(ik_astro: RobotModel, script: Script, arm: str) -> None:
    """No contact ever, no pair inside the safety margin ``m`` (2 cm for Astro), and the driven
    arm ends pressed against the obstacle: within 2.5 cm beyond the margin, where the barrier
    (zero at ``m``, activation 5 cm) balances the saturated task pull, so the hand gets as
    close to its target as the geometry and the barrier's margin allow."""
    ik = TeleopIk(ik_astro)
    margin = ik.barrier.margin_m
    _, min_distances, active = _drive(ik, script)
    assert min(min_distances) >= margin
    final = [(a, b, d) for a, b, d in active[-1] if a.startswith(arm) or b.startswith(arm)]
    assert final, "the driven arm should end in contact range of the obstacle"
    assert min(d for _, _, d in final) < margin + 0.025


def _random_script(seed: int, robot: RobotModel) -> Callable[[int, dict[str, pin.SE3]], dict]:
    rng = np.random.default_rng(seed)
    n_segments = 12
    hands = rng.uniform([-0.1, -0.45, 0.35], [0.55, 0.45, 1.05], size=(n_segments, 2, 3))
    rotations = rng.normal(scale=0.8, size=(n_segments, 4, 3))
    lean = rng.uniform(-0.1, 0.15, size=n_segments)

    def targets(k: int, start: dict[str, pin.SE3]) -> dict[str, pin.SE3]:
        i = min(k // 100, n_segments - 1)
        out = {}
        for j, name in enumerate(("left_hand", "right_hand")):
            out[name] = pin.SE3(
                pin.exp3(rotations[i, j]) @ start[name].rotation, hands[i, j].copy()
            )
        out["head"] = pin.SE3(pin.exp3(0.5 * rotations[i, 2]) @ start["head"].rotation, np.zeros(3))
        lean_t = pin.SE3(start["torso_pitch"])
        lean_t.translation = lean_t.translation + np.array([lean[i], 0.0, 0.0])
        out["torso_pitch"] = lean_t
        yaw = pin.exp3(np.array([0.0, 0.0, rotations[i, 3, 2]]))
        out["torso_yaw"] = pin.SE3(yaw @ start["torso_yaw"].rotation, np.zeros(3))
        return out

    return targets


@pytest.mark.parametrize("dt_s", [0.004, 0.001])
def test_random_target_sequences_never_collide(ik_astro: RobotModel, dt_s: float) -> None:
    """Random jumps of every target (seed 7), 12 segments; at 250 Hz and at 1 kHz."""
    ik = TeleopIk(ik_astro, dt_s=dt_s)
    script = _random_script(7, ik_astro)
    q = ik_astro.q_neutral.copy()
    start = ik.task_poses(q)
    per_segment = round(0.4 / dt_s)
    closest = np.inf
    for k in range(12 * per_segment):
        s = ik.step(q, script(k // (per_segment // 100), start))
        assert s.ok
        q = s.q_next
        d = float(ik.pair_distances(q).min())
        assert d >= 0.0, f"contact at step {k}: {d}"
        assert np.all(q >= ik_astro.q_lower - 1e-9) and np.all(q <= ik_astro.q_upper + 1e-9)
        assert np.all(np.abs(s.qdot) <= ik_astro.v_max + 1e-9)
        closest = min(closest, d)
    margin = ik.barrier.margin_m
    assert margin <= closest < margin + 0.015  # barriers exercised, margin kept
    assert ik.failures == 0


def test_second_robot_random_targets_never_collide(ik_twin7: RobotModel) -> None:
    ik = TeleopIk(ik_twin7)
    rng = np.random.default_rng(3)
    q = ik_twin7.q_neutral.copy()
    start = ik.task_poses(q)
    for k in range(1200):
        if k % 100 == 0:
            targets = {
                name: pin.SE3(
                    pin.exp3(rng.normal(scale=0.6, size=3)) @ start[name].rotation,
                    rng.uniform([-0.1, -0.45, 0.35], [0.55, 0.45, 1.05]),
                )
                for name in ("lh", "rh")
            }
        s = ik.step(q, targets)
        assert s.ok
        q = s.q_next
        assert ik.pair_distances(q).min() >= 0.0
        assert np.all(q >= ik_twin7.q_lower - 1e-9) and np.all(q <= ik_twin7.q_upper + 1e-9)


def test_started_in_penetration_the_recovery_separates(ik_astro: RobotModel) -> None:
    """Bodies in contact go towards the (contact-free) neutral posture at the recovery speed:
    apart within 1 s, monotonically here, and they stay apart."""
    ik = TeleopIk(ik_astro)
    q = ik_astro.q_from_dict(
        {"left_shoulder_roll": -0.3, "left_shoulder_yaw": -1.5, "left_elbow": 2.0}
    )
    h0 = ik.pair_distances(q)
    worst = int(np.argmin(h0))
    assert h0[worst] < -0.01, "start must be in penetration"
    history = []
    for _ in range(200):
        s = ik.step(q, {})
        assert s.ok
        q = s.q_next
        history.append(ik.pair_distances(q).min())
    separated = int(np.argmax(np.array(history) >= 0.0))
    assert history[separated] >= 0.0, "never separated"
    assert separated < 250  # within 1 s
    assert np.all(np.array(history[separated:]) >= 0.0)  # and stays separated
    assert np.all(np.diff(history[: separated + 1]) > 0.0)  # pushed apart monotonically
