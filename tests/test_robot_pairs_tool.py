"""Pairs done the way robotics does it: SRDF disabled pairs, the MoveIt-style proposal tool
(``astro-teleop robot pairs``), and the loader's report of pairs in contact at neutral."""

from __future__ import annotations

import subprocess
import tomllib
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from stackutil import CLI

from astro_teleop.common.config import ConfigError
from astro_teleop.common.robot_model import load_robot
from astro_teleop.services.robot_info import run_pairs

TWIN7 = Path(__file__).parent / "robots" / "twin7"


def _twin7_copy(tmp_path: Path, extra: str = "", replace: tuple[str, str] = ("", "")) -> Path:
    (tmp_path / "twin7.urdf").write_text((TWIN7 / "twin7.urdf").read_text())
    text = (TWIN7 / "twin7.toml").read_text()
    if replace[0]:
        text = text.replace(*replace)
    path = tmp_path / "twin7.toml"
    path.write_text(text + extra)
    return path


def _links_with_geometry(robot) -> list[str]:
    return sorted(
        {robot.model.frames[o.parentFrame].name for o in robot.collision_model.geometryObjects}
    )


def test_srdf_disabled_pairs_are_ignored_with_their_reason(tmp_path: Path) -> None:
    base = load_robot(TWIN7 / "twin7.toml")
    checked = {frozenset(p) for p in base.collision_pairs}
    link = {
        o.name: base.model.frames[o.parentFrame].name for o in base.collision_model.geometryObjects
    }
    a, b = sorted(base.collision_pairs)[0]
    bare = next(
        f.name
        for f in base.model.frames
        if f.type == pin.FrameType.BODY and f.name not in set(link.values())
    )
    srdf = tmp_path / "twin7.srdf"
    srdf.write_text(
        '<robot name="twin7">\n'
        f'  <disable_collisions link1="{link[a]}" link2="{link[b]}" reason="Never"/>\n'
        f'  <disable_collisions link1="{bare}" link2="{link[a]}" reason="no geometry: skipped"/>\n'
        "</robot>\n"
    )
    path = _twin7_copy(tmp_path, replace=("[collision]", '[collision]\nsrdf = "twin7.srdf"'))
    robot = load_robot(path)
    assert frozenset((a, b)) not in {frozenset(p) for p in robot.collision_pairs}
    assert frozenset((a, b)) in checked
    reasons = {frozenset((p.a, p.b)): p.reason for p in robot.ignored_pairs}
    assert reasons[frozenset((a, b))] == "srdf: Never"
    # pinocchio's own reader removes the same pair from the pairs we check.
    geom = robot.collision_model.copy()
    geom.removeAllCollisionPairs()
    index = {o.name: i for i, o in enumerate(geom.geometryObjects)}
    for x, y in base.collision_pairs:
        geom.addCollisionPair(pin.CollisionPair(index[x], index[y]))
    pin.removeCollisionPairs(robot.model, geom, str(srdf))
    names = {
        frozenset((geom.geometryObjects[p.first].name, geom.geometryObjects[p.second].name))
        for p in geom.collisionPairs
    }
    assert names == {frozenset(p) for p in robot.collision_pairs}


def test_srdf_with_an_unknown_link_is_a_config_error(tmp_path: Path) -> None:
    (tmp_path / "bad.srdf").write_text(
        '<robot name="x"><disable_collisions link1="nope" link2="mount"/></robot>'
    )
    path = _twin7_copy(tmp_path, replace=("[collision]", '[collision]\nsrdf = "bad.srdf"'))
    with pytest.raises(ConfigError) as err:
        load_robot(path)
    assert err.value.key == "collision.srdf" and "nope" in err.value.reason


def _posture_with_contacts(robot, at_least: int) -> np.ndarray:
    """A seeded random posture where >= ``at_least`` pairs of bodies not joined by a joint
    penetrate."""
    model, geom = robot.model, robot.collision_model
    gdata, data = pin.GeometryData(geom), model.createData()
    rng = np.random.default_rng(11)
    objects = geom.geometryObjects
    for _ in range(2000):
        q = rng.uniform(robot.q_lower, robot.q_upper)
        pin.computeDistances(model, data, geom, gdata, q)
        hits = 0
        for pair, res in zip(geom.collisionPairs, gdata.distanceResults, strict=True):
            ja, jb = objects[pair.first].parentJoint, objects[pair.second].parentJoint
            joined = model.parents[ja] == jb or model.parents[jb] == ja
            hits += int(res.min_distance < -1e-3 and not joined)
        if hits >= at_least:
            return q
    raise AssertionError("no posture with contacts found")


def test_every_pair_in_contact_at_neutral_is_reported_at_once(tmp_path: Path) -> None:
    robot = load_robot(TWIN7 / "twin7.toml")
    q = _posture_with_contacts(robot, 2)
    text = (TWIN7 / "twin7.toml").read_text()
    start = text.index("[neutral]")
    end = text.index("\n\n", start)
    lines = "\n".join(f"{n} = {float(v)!r}" for n, v in zip(robot.joint_names, q, strict=True))
    path = _twin7_copy(tmp_path)
    path.write_text(text[:start] + "[neutral]\n" + lines + text[end:])
    with pytest.raises(ConfigError) as err:
        load_robot(path)
    count = int(err.value.reason.split(" pair(s)")[0])
    assert count >= 2 and err.value.reason.count(" mm") == count


def test_pairs_tool_proposes_moveit_rules_and_writes_them(tmp_path: Path, capsys) -> None:
    path = _twin7_copy(tmp_path)
    before = tomllib.loads(path.read_text())
    assert run_pairs(path, 300, write=True) == 0
    out = capsys.readouterr().out
    for rule in ("Adjacent", "Never"):
        assert f": {rule}" in out
    after = tomllib.loads(path.read_text())
    ignore = after["collision"]["ignore"]
    assert ignore[: len(before["collision"].get("ignore", []))] == before["collision"].get(
        "ignore", []
    )
    assert all(len(e) == 3 for e in ignore[len(before["collision"].get("ignore", [])) :])
    assert {k: v for k, v in after.items() if k != "collision"} == {
        k: v for k, v in before.items() if k != "collision"
    }
    assert {k: v for k, v in after["collision"].items() if k != "ignore"} == {
        k: v for k, v in before["collision"].items() if k != "ignore"
    }
    robot = load_robot(path)  # still loads, with fewer checked pairs
    assert len(robot.collision_pairs) < len(load_robot(TWIN7 / "twin7.toml").collision_pairs)
    # Running it again adds nothing.
    text = path.read_text()
    run_pairs(path, 300, write=True)
    assert path.read_text() == text


def test_pairs_tool_on_the_command_line_and_robot_still_works(tmp_path: Path) -> None:
    path = _twin7_copy(tmp_path)
    out = subprocess.run(
        [*CLI, "robot", "pairs", str(path), "--samples", "50"],
        capture_output=True, text=True, timeout=120, check=True,
    ).stdout  # fmt: skip
    assert "proposed to ignore" in out and "Adjacent" in out
    plain = subprocess.run(
        [*CLI, "robot", "--robot-config", str(path)],
        capture_output=True, text=True, timeout=120, check=True,
    ).stdout  # fmt: skip
    assert "collision pairs checked" in plain
