"""Adversarial suite of issue 9 on the *executed* trajectory, on Astro and twin7.

Every run feeds the IK's commands to the bridge's ``MotionLimiter`` exactly as the IK server
sends them and checks the limited reference, at every tick and tick midpoint, with the
independent checker on all pairs of bodies not joined by a joint (``test_ik_safety_checker``).
The IK is given the same pairs (``with_all_pairs``: every pair of bodies not joined by a
joint, apart at neutral), and the runs check its own list on the shipped configs too.

Each run also checks that the bridge executes what was commanded: commanded accelerations
stay within the robot's limit, and the reference stays on the commanded path to the
limiter's rounding (``REF_TOL_RAD``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pinocchio as pin
import pytest
from test_ik_safety_checker import (
    IndependentChecker,
    RobotTasks,
    RunReport,
    Scenario,
    body_points,
    in_body_targets,
    in_penetration_beyond_limits,
    lock_held_inside,
    oscillation,
    run_executed,
    swap_hands,
    teleports,
    with_all_pairs,
)

from astro_teleop.common.robot_model import CollisionConfig, RobotModel
from astro_teleop.services.ik_server.ik import TeleopIk

REF_TOL_RAD = 5e-4
"""Largest distance of the executed reference from the commanded path [rad]: the limiter's
rounding (measured 0.1-0.2 mrad; with commands at the full acceleration limit: 225 mrad)."""


def _defaults(robot: RobotModel) -> RobotModel:
    """``robot`` with the library's collision defaults (margin 0, mu 1.5), its pairs kept."""
    col = CollisionConfig(ignore=robot.config.collision.ignore)
    return dataclasses.replace(robot, config=dataclasses.replace(robot.config, collision=col))


def _weights(robot: RobotModel, scale: float) -> RobotModel:
    """``robot`` with every task weight times ``scale``."""
    tasks = {
        n: dataclasses.replace(t, weight=t.weight * scale) for n, t in robot.config.tasks.items()
    }
    return dataclasses.replace(robot, config=dataclasses.replace(robot.config, tasks=tasks))


def _check(robot: RobotModel, report: RunReport) -> None:
    """The executed trajectory never touches, and it is what was commanded."""
    assert report.failures == 0
    assert report.min_executed_m >= 0.0, (report.min_executed_m, report.closest_pair)
    assert report.max_ref_error_rad <= REF_TOL_RAD
    assert report.max_accel_rad_s2 <= float(robot.a_max.max()) * (1.0 + 1e-9)


def _run(
    robot: RobotModel,
    scenario: Callable[[RobotModel, TeleopIk], Scenario],
    steps: int,
    checker: IndependentChecker | None = None,
) -> RunReport:
    ik = TeleopIk(robot)
    return run_executed(ik, checker or IndependentChecker(robot), scenario(robot, ik), steps)


def _in_body(seed: int) -> Callable[[RobotModel, TeleopIk], Scenario]:
    return lambda robot, ik: in_body_targets(robot, ik, seed, hold_s=0.15)


@pytest.fixture(scope="module")
def robots(ik_astro: RobotModel, ik_twin7: RobotModel) -> dict[str, RobotModel]:
    """The shipped configs with every pair checked, and Astro with the library defaults."""
    astro = with_all_pairs(ik_astro)
    return {"astro": astro, "astro_defaults": _defaults(astro), "twin7": with_all_pairs(ik_twin7)}


@pytest.mark.parametrize("name", ["astro", "astro_defaults", "twin7"])
def test_random_in_body_targets_over_20_seeds(robots: dict[str, RobotModel], name: str) -> None:
    """Hands to random points inside the torso, head and other arm with random orientations
    (saturated errors), new targets every 0.15 s. On main: contact in 4-5 of 20 seeds, down to
    -6 mm (Astro), -48 mm (defaults), -27 mm (twin7)."""
    robot = robots[name]
    checker = IndependentChecker(robot)
    minima = []
    for seed in range(20):
        report = _run(robot, _in_body(seed), 125, checker)
        _check(robot, report)
        minima.append(report.min_executed_m)
    print(f"\n{name}: min executed distance over 20 seeds {min(minima) * 1e3:.1f} mm")


@pytest.mark.parametrize("name", ["astro", "twin7"])
def test_shipped_pair_list_is_kept_too(
    name: str, ik_astro: RobotModel, ik_twin7: RobotModel
) -> None:
    """With the robot's own checked list (as shipped), no listed pair is ever in contact."""
    robot = {"astro": ik_astro, "twin7": ik_twin7}[name]
    checker = IndependentChecker(robot)
    for seed in range(5):
        report = _run(robot, _in_body(seed), 125, checker)
        assert report.min_listed_m >= 0.0
        assert report.max_ref_error_rad <= REF_TOL_RAD


@pytest.mark.parametrize("name", ["astro", "twin7"])
@pytest.mark.parametrize(
    ("scenario", "steps"),
    [
        (lambda r, ik: swap_hands(r, ik, 3.0), 250),
        (lambda r, ik: teleports(r, ik, 2), 375),
        (lambda r, ik: oscillation(r, ik, 5.0), 250),
    ],
    ids=["swap_3m_s", "teleport_180deg", "oscillation_5hz"],
)
def test_fast_targets(
    robots: dict[str, RobotModel],
    name: str,
    scenario: Callable[[RobotModel, TeleopIk], Scenario],
    steps: int,
) -> None:
    """Hands swapped at 3 m/s, 0.5 m teleports with 180 deg flips, 5 Hz oscillation through
    the chest. On main the executed reference of each entered contact on one robot or both."""
    robot = robots[name]
    report = _run(robot, scenario, steps)
    print(f"\n{name}: min executed {report.min_executed_m * 1e3:.1f} mm {report.closest_pair}")
    _check(robot, report)


def _lock_at_neutral(robot: RobotModel, ik: TeleopIk) -> tuple[Scenario, np.ndarray]:
    """:func:`lock_held_inside` from the neutral posture."""
    return lock_held_inside(robot, ik), robot.q_neutral.copy()


def _lock_rotated(robot: RobotModel, ik: TeleopIk) -> tuple[Scenario, np.ndarray]:
    """The lock engaged with the hands in front, then the rigid pair's targets yawed by 72 deg
    and centred inside the chest (the lock and the hand tasks both pull into the body)."""
    names = RobotTasks.of(robot)
    start = ik.task_poses(robot.q_neutral)
    pre = dict(start)
    for hand, side in ((names.left, 1.0), (names.right, -1.0)):
        offset = np.array([0.15, -0.05 * side, 0.15])
        pre[hand] = pin.SE3(start[hand].rotation, start[hand].translation + offset)
    q = robot.q_neutral.copy()
    for _ in range(300):
        q = ik.step(q, pre).q_next
    ik.reset_motion()
    relative, poses = ik.relative_poses(q)[names.lock], ik.task_poses(q)
    chest = next(
        c for g, c in body_points(robot, q).items() if g.startswith(("torso_link_1", "chest"))
    )
    centre = 0.5 * (poses[names.left].translation + poses[names.right].translation)
    R = pin.rpy.rpyToMatrix(0.0, 0.0, 1.25)
    held = dict(poses)
    for hand in (names.left, names.right):
        held[hand] = pin.SE3(
            R @ poses[hand].rotation, chest + R @ (poses[hand].translation - centre)
        )
    held[names.lock] = relative
    return (lambda k, t: held), q


@pytest.mark.parametrize(
    ("name", "scale", "scenario"),
    [
        ("astro", 1.0, _lock_at_neutral),
        ("astro", 100.0, _lock_at_neutral),
        ("astro_defaults", 100.0, _lock_at_neutral),
        ("twin7", 1.0, _lock_rotated),
        ("twin7", 100.0, _lock_at_neutral),
    ],
    ids=["astro", "astro_weights_x100", "astro_defaults_x100", "twin7_rotated", "twin7_x100"],
)
def test_hand_offset_lock_with_targets_held_inside(
    robots: dict[str, RobotModel],
    name: str,
    scale: float,
    scenario: Callable[[RobotModel, TeleopIk], tuple[Scenario, np.ndarray]],
) -> None:
    """The lock (``hand_pair``, weight 50 times ``scale``) engaged, the hands held at targets
    inside the head and the other forearm (or the rigid pair turned into the chest), for 1.2 s.
    On main: -13 mm (Astro x100), -20 mm (twin7 x100), -2 mm (twin7 rotated)."""
    robot = _weights(robots[name], scale)
    ik = TeleopIk(robot)
    targets, q0 = scenario(robot, ik)
    report = run_executed(ik, IndependentChecker(robot), targets, 300, q0=q0)
    print(f"\n{name} x{scale:g}: min executed {report.min_executed_m * 1e3:.1f} mm")
    _check(robot, report)


def test_push_through_the_torso_is_executed_as_commanded(robots: dict[str, RobotModel]) -> None:
    """A hand target pushed through the torso in 240 ms. On main the command kept 35 mm while
    the reference the bridge executed went to contact: here they agree to 0.1 mm."""
    robot = robots["astro"]
    names = RobotTasks.of(robot)
    ik = TeleopIk(robot)
    start = ik.task_poses(robot.q_neutral)
    through = np.array([-0.05, -0.05, 0.65])
    p0 = start[names.left].translation

    def targets(k: int, t: float) -> dict[str, pin.SE3]:
        a = min(1.0, t / 0.24)
        return {
            **start,
            names.left: pin.SE3(start[names.left].rotation, (1 - a) * p0 + a * through),
        }

    report = run_executed(ik, IndependentChecker(robot), targets, 250)
    _check(robot, report)
    assert abs(report.min_executed_m - report.min_commanded_m) < 1e-4


@pytest.mark.parametrize("name", ["astro", "twin7"])
def test_start_in_penetration_beyond_limits_separates(
    robots: dict[str, RobotModel], name: str
) -> None:
    """Every joint of the right arm 0.05 rad beyond its upper limit, deep in the torso (on
    main: -103 mm after 10 s, the gradient pointing into the limit corner). The joints come
    back at the recovery speed, the bodies separate within 3 s and stay apart."""
    robot = robots[name]
    ik = TeleopIk(robot)
    checker = IndependentChecker(robot)
    q = q0 = in_penetration_beyond_limits(robot, "right")
    assert checker.closest(np.clip(q, robot.q_lower, robot.q_upper))[0] < -0.04
    v_rec = robot.config.ik.recovery_speed_rad_s
    distances = []
    for _ in range(750):
        s = ik.step(q, {})
        outside = (q > robot.q_upper) | (q < robot.q_lower)
        assert np.all(np.abs(s.qdot[outside]) <= 1.01 * v_rec)  # bounded recovery
        q = s.q_next
        distances.append(checker.closest(q)[0])
    d = np.array(distances)
    apart = np.flatnonzero(d >= 0.0)
    assert apart.size, f"never separated ({d[-1] * 1e3:.1f} mm)"
    print(f"\n{name}: separated after {apart[0] * ik.dt_s:.2f} s")
    assert np.all(d[apart[0] :] >= 0.0)
    assert np.all(q >= robot.q_lower - 1e-9) and np.all(q <= robot.q_upper + 1e-9)
    # The same start through the bridge's limiter: apart from 2.4 s on, and as commanded.
    report = run_executed(TeleopIk(robot), checker, lambda k, t: {}, 700, q0=q0, skip_until=600)
    _check(robot, report)
