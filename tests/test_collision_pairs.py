"""Collision pairs are chosen by geometry: every pair of bodies is checked unless in contact at
neutral, always in contact, or configured away with a reason (issue 9's pair row)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from astro_teleop.common.collision_pairs import select_pairs
from astro_teleop.common.config import ConfigError
from astro_teleop.common.robot_model import RobotModel, builtin_robot_config, load_robot
from astro_teleop.services.robot_info import describe

TWIN7 = Path(__file__).parent / "robots" / "twin7" / "twin7.toml"


@pytest.fixture(scope="module", params=["astro", "twin7"])
def robot(request: pytest.FixtureRequest) -> RobotModel:
    return load_robot(builtin_robot_config("astro") if request.param == "astro" else TWIN7)


def _neutral_distances(robot: RobotModel) -> dict[frozenset[str], float]:
    """Signed distance at neutral of every pair of geometries on different bodies, computed
    apart from the loader (a fresh geometry model with all such pairs)."""
    geom = robot.collision_model.copy()
    geom.removeAllCollisionPairs()
    objs = list(geom.geometryObjects)
    pairs = [
        (a, b)
        for a, b in itertools.combinations(range(len(objs)), 2)
        if objs[a].parentJoint != objs[b].parentJoint
    ]
    for a, b in pairs:
        geom.addCollisionPair(pin.CollisionPair(a, b))
    gd = pin.GeometryData(geom)
    pin.computeDistances(robot.model, robot.model.createData(), geom, gd, robot.q_neutral)
    return {
        frozenset((objs[a].name, objs[b].name)): r.min_distance
        for (a, b), r in zip(pairs, gd.distanceResults, strict=True)
    }


def test_every_pair_of_bodies_is_checked_or_ignored_with_a_true_reason(robot: RobotModel) -> None:
    at_neutral = _neutral_distances(robot)
    checked = {frozenset(p) for p in robot.collision_pairs}
    ignored = {frozenset((p.a, p.b)): p.reason for p in robot.ignored_pairs}
    assert checked | ignored.keys() == at_neutral.keys(), "a pair is neither checked nor ignored"
    assert not checked & ignored.keys()
    for pair in checked:
        assert at_neutral[pair] > 0.0, f"{sorted(pair)} is checked but in contact at neutral"
    for pair, reason in ignored.items():
        if reason.startswith("in contact at the neutral posture"):
            assert at_neutral[pair] <= 0.0, f"{sorted(pair)}: {reason}"
        else:
            assert reason.startswith(("configured: ", "always in contact")), reason


def test_astro_checks_the_lower_torso_against_the_upper_arms() -> None:
    """The adjacency rule used to drop torso_link_0 - upper arm (reachable at -12.7 mm)."""
    robot = load_robot(builtin_robot_config("astro"))
    checked = {frozenset(p) for p in robot.collision_pairs}
    for side in ("left", "right"):
        assert frozenset(("torso_link_0", f"{side}_upper_arm_0")) in checked


def _forearm_in_torso(robot: RobotModel) -> np.ndarray:
    return robot.q_from_dict(
        {"left_shoulder_roll": -0.3, "left_shoulder_yaw": -1.5, "left_elbow": 2.0}
    )


def test_a_pair_in_contact_in_every_posture_is_ignored() -> None:
    """With the joint range pinned to a posture that puts the left forearm in the torso, that
    pair is in contact in every sample (but not at neutral): ignored as always in contact."""
    robot = load_robot(builtin_robot_config("astro"))
    geom = robot.collision_model.copy()
    geom.removeAllCollisionPairs()
    q = _forearm_in_torso(robot)
    _, ignored = select_pairs(robot.model, geom, robot.q_neutral, q, q, [])
    always = {frozenset((p.a, p.b)) for p in ignored if p.reason.startswith("always in contact")}
    assert frozenset(("torso_link_1", "left_forearm_0")) in always


def test_bodies_not_joined_in_contact_at_neutral_are_all_reported_at_once() -> None:
    robot = load_robot(builtin_robot_config("astro"))
    geom = robot.collision_model.copy()
    geom.removeAllCollisionPairs()
    q = _forearm_in_torso(robot)
    with pytest.raises(ConfigError) as err:
        select_pairs(robot.model, geom, q, robot.q_lower, robot.q_upper, [])
    assert err.value.key == "collision.ignore"
    assert "left_forearm_0" in err.value.reason and "pair(s) of bodies" in err.value.reason


def test_a_bad_ignore_entry_names_the_key() -> None:
    robot = load_robot(builtin_robot_config("astro"))
    geom = robot.collision_model.copy()
    q = robot.q_neutral
    with pytest.raises(ConfigError) as err:
        select_pairs(robot.model, geom, q, robot.q_lower, robot.q_upper, [("base_link", "tail")])
    assert err.value.key == "collision.ignore[0][1]"
    with pytest.raises(ConfigError) as err:
        select_pairs(robot.model, geom, q, robot.q_lower, robot.q_upper, [("base_link",)])
    assert err.value.key == "collision.ignore[0]"


def test_robot_info_reports_the_ignored_pairs_with_reasons(robot: RobotModel) -> None:
    text = describe(robot)
    assert f"collision pairs ignored: {len(robot.ignored_pairs)}" in text
    for p in robot.ignored_pairs:
        assert f"  {p.a} - {p.b}: {p.reason}" in text
    assert np.isfinite(robot.q_neutral).all()
