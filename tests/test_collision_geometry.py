"""Collision geometry from mesh URDFs: every supported shape gives a correct signed distance.

Small robots are written for each test (URDF, OBJ meshes, TOML in ``tmp_path``) and loaded
through ``load_robot``, so the whole path runs: mesh loading by pinocchio, the conversion of
``common/collision_geometry.py`` (hulls with their cache, fitted shapes), pair selection and
``PairDistances``. Shapes: sphere, capsule and box (fitted per link), convex hull (mesh).
"""

from __future__ import annotations

import logging
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest

from astro_teleop.common.collision_geometry import (
    enclosing_sphere,
    fit_shape,
    hull_cache_key,
    tightest_capsule,
)
from astro_teleop.common.config import ConfigError
from astro_teleop.common.robot_model import RobotModel, load_robot
from astro_teleop.services.ik_server.ik.distances import PairDistances

HALF = np.array([0.05, 0.05, 0.2])
"""Half extents [m] of the box mesh of each link (long along z)."""


def _box_obj(path: Path, half: np.ndarray) -> None:
    corners = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)]) * half
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
             (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]  # fmt: skip
    lines = [f"v {x} {y} {z}" for x, y, z in corners]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def _l_obj(path: Path) -> None:
    """A non-convex L-shaped prism (0.2 x 0.2 x 0.05 with a 0.1 x 0.1 notch)."""
    outline = [(0, 0), (0.2, 0), (0.2, 0.1), (0.1, 0.1), (0.1, 0.2), (0, 0.2)]
    verts = [(x, y, z) for z in (0.0, 0.05) for x, y in outline]
    lines = [f"v {x} {y} {z}" for x, y, z in verts]
    n = len(outline)
    faces = [(0, 1, 2), (0, 2, 3), (0, 3, 5), (3, 4, 5)]
    faces += [(a + n, c + n, b + n) for a, b, c in faces]
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j + n, j), (i, i + n, j + n)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


_SLIDER = """<robot name="slider">
  <link name="base"><collision><geometry><mesh filename="{base}"/></geometry></collision></link>
  <link name="mover"><collision><geometry><mesh filename="{mover}"/></geometry></collision></link>
  <joint name="slide" type="prismatic"><parent link="base"/><child link="mover"/>
    <axis xyz="1 0 0"/><limit lower="-1" upper="1" velocity="1" effort="1"/></joint>
</robot>
"""
_ARM = """<robot name="arm">
  <link name="base"><collision><origin xyz="0 0 0.2"/>
    <geometry><mesh filename="{mesh}"/></geometry></collision></link>
  <link name="upper"/>
  <link name="hand"><collision><origin xyz="0.1 0 0"/>
    <geometry><mesh filename="{mesh}"/></geometry></collision></link>
  <joint name="yaw" type="revolute"><parent link="base"/><child link="upper"/>
    <origin xyz="0.2 0 0.2"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" velocity="1" effort="1"/></joint>
  <joint name="pitch" type="revolute"><parent link="upper"/><child link="hand"/>
    <origin xyz="0.1 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" velocity="1" effort="1"/></joint>
</robot>
"""


def _write_robot(
    root: Path, urdf: str, joints: list[str], neutral: dict[str, float], collision: str
) -> Path:
    """A robot TOML (no tasks) beside ``urdf`` in ``root``; returns its path."""
    (root / "robot.urdf").write_text(urdf)
    toml = [
        'name = "test"',
        'urdf = "robot.urdf"',
        'base_frame = "base"',
        "tasks = {}",
        "[joint_sets]",
        f"all = {joints!r}".replace("'", '"'),
        "[neutral]",
        *[f"{k} = {v}" for k, v in neutral.items()],
        "[collision]",
        "activation_distance_m = 0.05",
        collision,
    ]
    path = root / "robot.toml"
    path.write_text("\n".join(toml) + "\n")
    return path


def _slider(tmp_path: Path, collision: str) -> RobotModel:
    _box_obj(tmp_path / "box.obj", HALF)
    urdf = _SLIDER.format(base=tmp_path / "box.obj", mover=tmp_path / "box.obj")
    return load_robot(_write_robot(tmp_path, urdf, ["slide"], {"slide": 0.8}, collision))


SHAPES = {
    "sphere": 'links = { base = "sphere", mover = "sphere" }\ngeometry = "convex_hull"',
    "capsule": 'links = { base = "capsule", mover = "capsule" }\ngeometry = "convex_hull"',
    "fit": 'links = { base = "fit", mover = "fit" }\ngeometry = "convex_hull"',
    "box": 'links = { base = "box", mover = "box" }\ngeometry = "convex_hull"',
    "convex_hull": 'geometry = "convex_hull"',
}


def _analytic(shape: object, x: float) -> float:
    """Signed distance [m] of two copies of ``shape`` (same placement) offset by ``x`` along
    the world x axis (the box meshes' short side)."""
    if isinstance(shape, coal.Sphere):
        return abs(x) - 2.0 * shape.radius
    if isinstance(shape, coal.Capsule):  # parallel axes (along z), offset across them
        return abs(x) - 2.0 * shape.radius
    return abs(x) - 2.0 * HALF[0]  # boxes and the hull of the box mesh: faces along x


@pytest.mark.parametrize("kind", list(SHAPES))
def test_signed_distance_is_negative_in_penetration_and_exact(tmp_path: Path, kind: str) -> None:
    robot = _slider(tmp_path, SHAPES[kind])
    expected_type = {"sphere": coal.Sphere, "capsule": coal.Capsule, "fit": coal.Capsule,
                     "box": coal.Box, "convex_hull": coal.ConvexBase}[kind]  # fmt: skip
    shapes = [o.geometry for o in robot.collision_model.geometryObjects]
    assert all(isinstance(s, expected_type) for s in shapes)
    assert robot.collision_pairs, "the pair was not checked"
    pairs = PairDistances(robot)
    data = robot.model.createData()
    for x in (-0.6, -0.09, -0.02, 0.0, 0.03, 0.07, 0.12, 0.5):
        pin.forwardKinematics(robot.model, data, np.array([x]))
        h = float(pairs.distances(data)[0])
        expected = _analytic(shapes[0], x)
        assert np.sign(h) == np.sign(expected) or abs(expected) < 1e-9, (x, h, expected)
        assert h == pytest.approx(expected, abs=2e-4), (kind, x)


def _volume(radius: float, length: float) -> float:
    """Capsule volume [m^3]."""
    return np.pi * radius * radius * length + 4.0 / 3.0 * np.pi * radius**3


def test_fitted_shapes_enclose_the_points() -> None:
    rng = np.random.default_rng(0)
    points = rng.normal(size=(300, 3)) * [0.03, 0.05, 0.2] + [0.1, -0.2, 0.3]
    for kind in ("sphere", "capsule", "box", "fit"):
        shape, placement = fit_shape(points, kind)
        local = (points - placement.translation) @ placement.rotation
        if isinstance(shape, coal.Sphere):
            inside = np.linalg.norm(local, axis=1) <= shape.radius + 1e-9
        elif isinstance(shape, coal.Capsule):
            z = np.clip(local[:, 2], -shape.halfLength, shape.halfLength)
            gap = local - np.column_stack([np.zeros_like(z), np.zeros_like(z), z])
            inside = np.linalg.norm(gap, axis=1) <= shape.radius + 1e-9
        else:
            inside = np.all(np.abs(local) <= np.asarray(shape.halfSide) + 1e-9, axis=1)
        assert inside.all(), kind
    centre, radius = enclosing_sphere(points)
    assert np.linalg.norm(points - centre, axis=1).max() <= radius + 1e-12
    # "fit" is never larger than the principal-axis capsule.
    cap, _ = fit_shape(points, "capsule")
    r, length, _ = tightest_capsule(points)
    assert _volume(r, length) <= _volume(cap.radius, 2.0 * cap.halfLength) + 1e-12


def _arm(tmp_path: Path, collision: str) -> RobotModel:
    _box_obj(tmp_path / "box.obj", HALF * [1.0, 1.0, 0.5])
    urdf = _ARM.format(mesh=tmp_path / "box.obj")
    return load_robot(
        _write_robot(tmp_path, urdf, ["yaw", "pitch"], {"yaw": 1.5, "pitch": 0.0}, collision)
    )


@pytest.mark.parametrize("kind", list(SHAPES))
def test_signed_distance_gradient_matches_finite_differences(tmp_path: Path, kind: str) -> None:
    robot = _arm(tmp_path, SHAPES[kind].replace("mover", "hand"))
    assert len(robot.collision_pairs) == 1
    pairs = PairDistances(robot)
    data = robot.model.createData()
    rng = np.random.default_rng(5)
    eps, agree, total, penetrating = 1e-6, 0, 0, 0
    while total < 40:
        q = rng.uniform([-3.0, -2.0], [3.0, 2.0])
        pin.computeJointJacobians(robot.model, data, q)
        h = pairs.distances(data)
        if h[0] > 0.1:
            continue  # far apart: fewer interesting samples
        g = pairs.gradients(data, np.array([0]))[0]
        fd = np.zeros(2)
        for k in range(2):
            dq = np.zeros(2)
            dq[k] = eps
            pin.forwardKinematics(robot.model, data, q + dq)
            hp = pairs.distances(data)[0]
            pin.forwardKinematics(robot.model, data, q - dq)
            hm = pairs.distances(data)[0]
            fd[k] = (hp - hm) / (2.0 * eps)
        total += 1
        penetrating += int(h[0] < 0.0)
        agree += int(np.allclose(g, fd, atol=2e-3, rtol=1e-2))
    assert penetrating >= 5, "too few samples in penetration"
    # Spheres and capsules are smooth; boxes and hulls are not at edges and vertices, where
    # finite differences straddle a switch of the witness features (field notes: 10-20 %).
    smooth = kind in ("sphere", "capsule", "fit")
    assert agree >= (total if smooth else 0.7 * total), f"{agree}/{total} agree"


def test_primitives_mode_refuses_a_mesh_and_says_why(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as err:
        _slider(tmp_path, "")
    assert err.value.key == "collision.geometry"
    for words in ("unsigned", "penetration", "24 ms", "convex_hull", "mesh_as_hull"):
        assert words in err.value.reason


def test_mesh_as_hull_refuses_a_concave_mesh_and_takes_a_convex_one(tmp_path: Path) -> None:
    robot = _slider(tmp_path, 'geometry = "mesh_as_hull"')
    assert all(
        isinstance(o.geometry, coal.ConvexBase) for o in robot.collision_model.geometryObjects
    )
    _l_obj(tmp_path / "l.obj")
    urdf = _SLIDER.format(base=tmp_path / "l.obj", mover=tmp_path / "box.obj")
    path = _write_robot(tmp_path, urdf, ["slide"], {"slide": 0.8}, 'geometry = "mesh_as_hull"')
    with pytest.raises(ConfigError, match="not convex") as err:
        load_robot(path)
    assert err.value.key == "collision.geometry"
    path.write_text(path.read_text().replace("mesh_as_hull", "convex_hull"))
    assert load_robot(path).collision_pairs


def test_bad_link_override_names_the_key_and_choices(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as err:
        _slider(tmp_path, 'geometry = "convex_hull"\nlinks = { mover = "cone" }')
    assert err.value.key == "collision.links.mover"
    assert "capsule" in err.value.reason and "fit" in err.value.reason
    with pytest.raises(ConfigError) as err:
        _slider(tmp_path, 'geometry = "convex_hull"\nlinks = { elbow = "fit" }')
    assert err.value.key == "collision.links.elbow" and "mover" in err.value.reason
    with pytest.raises(ConfigError) as err:
        _slider(tmp_path, 'geometry = "hulls"')
    assert err.value.key == "collision.geometry" and "convex_hull" in err.value.reason


def test_hulls_are_cached_beside_the_config_by_mesh_hash(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "user-cache"))
    first = _slider(tmp_path, 'geometry = "convex_hull"')
    key = hull_cache_key(str(tmp_path / "box.obj"), np.ones(3))
    cached = tmp_path / ".hull-cache" / f"{key}.coal"
    assert cached.is_file()
    again = load_robot(first.config_path)
    a, b = (m.collision_model.geometryObjects[0].geometry for m in (first, again))
    assert a.num_points == b.num_points
    # A changed mesh gets a new key; an unwritable config-dir cache (here a file in its
    # place, which stops root too) falls back to the user cache dir.
    _box_obj(tmp_path / "box.obj", HALF * 1.1)
    for f in (tmp_path / ".hull-cache").iterdir():
        f.unlink()
    (tmp_path / ".hull-cache").rmdir()
    (tmp_path / ".hull-cache").write_text("not a directory")
    load_robot(first.config_path)
    new_key = hull_cache_key(str(tmp_path / "box.obj"), np.ones(3))
    assert new_key != key
    user = tmp_path / "user-cache" / "astro-teleop" / "hull-cache"
    assert (user / f"{new_key}.coal").is_file()


def test_neutral_pairs_closer_than_margin_plus_relaxation_are_warned(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    _box_obj(tmp_path / "box.obj", HALF)
    urdf = _SLIDER.format(base=tmp_path / "box.obj", mover=tmp_path / "box.obj")
    path = _write_robot(
        tmp_path, urdf, ["slide"], {"slide": 0.105}, 'geometry = "convex_hull"'
    )  # 5 mm apart; margin 0 + relaxation 10 mm
    with caplog.at_level(logging.WARNING):
        load_robot(path)
    assert any("closer at the neutral posture" in r.getMessage() for r in caplog.records)
