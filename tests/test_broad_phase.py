"""The broad phase of ``PairDistances`` never skips a pair that matters.

Sphere bounds and the bounds carried over steps are checked against coal's exhaustive
distances on random in-limit postures and walks (Astro's primitives and, when
example-robot-data is installed, Romeo's 337 hull pairs), and closed-loop IK runs with and
without the broad phase give the same commands.
"""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from astro_teleop.common.robot_model import RobotModel, builtin_robot_config, load_robot
from astro_teleop.services.ik_server.ik import TeleopIk
from astro_teleop.services.ik_server.ik.distances import PairDistances

ROMEO = Path(__file__).resolve().parent / "robots" / "romeo_upper" / "romeo_upper.toml"


def _romeo() -> RobotModel:
    try:
        importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed")
    return load_robot(ROMEO)


@pytest.fixture(scope="module", params=["astro", "romeo_upper"])
def robot(request: pytest.FixtureRequest) -> RobotModel:
    if request.param == "astro":
        return load_robot(builtin_robot_config("astro"))
    return _romeo()


def _postures(robot: RobotModel, n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(robot.q_lower, robot.q_upper) for _ in range(n)]


def test_sphere_bounds_never_exceed_the_exact_distance(robot: RobotModel) -> None:
    exhaustive, broad = PairDistances(robot), PairDistances(robot)
    data = robot.model.createData()
    activation = robot.config.collision.activation_distance_m
    slack = 0.02
    penetrating = 0
    for q in _postures(robot, 150, seed=1):
        pin.forwardKinematics(robot.model, data, q)
        h_ex = exhaustive.distances(data)
        h = broad.distances(data, activation + slack)
        bound = broad.lower_bounds()
        assert np.all(bound <= h_ex + 1e-9), "a sphere bound exceeds the exact distance"
        # Every pair the exhaustive path finds within the activation distance (and slack) is
        # computed exactly, with coal's own value.
        matters = h_ex < activation + slack
        assert broad.exact[matters].all()
        # GJK on hulls is exact to its tolerance (1e-6 m); its warm start depends on history.
        np.testing.assert_allclose(h[broad.exact], h_ex[broad.exact], atol=2e-6)
        assert np.all(h[~broad.exact] >= activation + slack)
        assert np.array_equal(broad.in_contact(h), exhaustive.in_contact(h_ex))
        penetrating += int((h_ex < 0).any())
    assert penetrating > 0, "no random posture had a contact: the test checks nothing there"


def test_levers_bound_every_gradient(robot: RobotModel) -> None:
    pairs = PairDistances(robot)
    data = robot.model.createData()
    for q in _postures(robot, 40, seed=3):
        pin.computeJointJacobians(robot.model, data, q)
        pairs.distances(data)
        G = pairs.gradients(data, np.arange(pairs.n_pairs))
        assert np.all(np.abs(G) <= pairs.lever + 1e-9)


def test_carried_bounds_never_exceed_the_exact_distance(robot: RobotModel) -> None:
    """Along a random walk (steps up to 0.1 rad per joint, clipped to the limits), the bound
    carried over from each pair's last exact distance stays below the exact distance, and
    every pair that matters is computed exactly."""
    exhaustive, carried = PairDistances(robot), PairDistances(robot)
    data = robot.model.createData()
    threshold = robot.config.collision.activation_distance_m + 0.02
    rng = np.random.default_rng(5)
    q = robot.q_neutral.copy()
    skipped = 0
    for _ in range(300):
        q = np.clip(q + rng.uniform(-0.1, 0.1, q.size), robot.q_lower, robot.q_upper)
        pin.forwardKinematics(robot.model, data, q)
        h_ex = exhaustive.distances(data)
        h = carried.distances(data, threshold, q)
        assert np.all(h <= h_ex + 2e-6), "a carried bound exceeds the exact distance"
        matters = h_ex < threshold
        assert carried.exact[matters].all()
        np.testing.assert_allclose(h[carried.exact], h_ex[carried.exact], atol=2e-6)
        assert np.all(h[~carried.exact] >= threshold)
        skipped += int((~carried.exact).sum())
    assert skipped > 0, "no pair was ever skipped: the carried bound was not exercised"


def test_broad_phase_keeps_few_pairs_at_neutral(robot: RobotModel) -> None:
    pairs = PairDistances(robot)
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, robot.q_neutral)
    pairs.distances(data, robot.config.collision.activation_distance_m)
    assert pairs.exact_count < pairs.n_pairs / 2


class _Exhaustive(TeleopIk):
    """TeleopIk with the broad phase off (every pair's exact distance at every step): the
    reference the fast path must reproduce."""

    def __init__(self, robot: RobotModel, dt_s: float) -> None:
        super().__init__(robot, dt_s)
        self.safety.broad_phase_on = False


def test_ik_commands_are_the_same_with_and_without_broad_phase(robot: RobotModel) -> None:
    dt = 0.004
    fast, slow = TeleopIk(robot, dt), _Exhaustive(robot, dt)
    q_fast = q_slow = robot.q_neutral.copy()
    start = fast.task_poses(robot.q_neutral)
    rng = np.random.default_rng(7)
    kept, active, rows = [], 0, 0
    hands = [n for n, t in robot.config.tasks.items() if t.type == "pose"]
    for k in range(150):
        if k % 30 == 0:  # hands swapped (+ noise) every 120 ms: the arms cross, pairs close
            targets = {}
            for name, other in zip(hands, hands[::-1], strict=True):
                target = pin.SE3(start[name])
                target.translation = start[other].translation + rng.normal(0.0, 0.05, 3)
                targets[name] = target
        a, b = fast.step(q_fast, targets), slow.step(q_slow, targets)
        np.testing.assert_allclose(a.qdot, b.qdot, atol=1e-4)
        assert a.safety_rows == b.safety_rows
        assert [p[:2] for p in a.active_pairs] == [p[:2] for p in b.active_pairs]
        q_fast, q_slow = a.q_next, b.q_next
        kept.append(fast.pairs.exact_count)
        active += len(a.active_pairs)
        rows += a.safety_rows
    assert active > 0, "no pair ever came within the activation distance"
    assert rows > 0, "no safety row in the run: the reach test was not exercised"
    assert np.mean(kept) < fast.pairs.n_pairs
