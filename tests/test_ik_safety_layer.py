"""The safety layer's own math: its rows are an inner approximation of the stop clearance,
braking keeps them feasible, the reach bound holds, coal's zero normal has a fallback, the QP
obeys them whatever the task weights, and the loader refuses unsafe settings with a reason.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from astro_teleop.common.config import ConfigError
from astro_teleop.common.robot_model import RobotModel, builtin_robot_config, load_robot
from astro_teleop.services.ik_server.ik import TeleopIk, solve_qp
from astro_teleop.services.ik_server.ik import solver as solver_module
from astro_teleop.services.ik_server.ik.safety import SelfCollisionSafety

DT = 0.004


def _stop_clearance(
    safety: SelfCollisionSafety, h: float, g: np.ndarray, x: np.ndarray, dt: float
) -> float:
    """``C(x)`` of the module docstring, exactly (no chord) [m]."""
    travel = x * dt + x * np.abs(x) / (2.0 * safety.a_max)
    return float(
        safety.gain * (h - safety.floor_m) + dt * g @ x + np.minimum(g * travel, 0.0).sum()
    )


@pytest.fixture(scope="module")
def safety(ik_astro: RobotModel) -> SelfCollisionSafety:
    return TeleopIk(ik_astro).safety


vec6 = st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6).map(np.array)


@settings(max_examples=200, deadline=None)
@given(
    g=vec6,
    centre=st.lists(st.floats(-2.5, 2.5), min_size=6, max_size=6).map(np.array),
    width=st.lists(st.floats(0.0, 0.1), min_size=6, max_size=6).map(np.array),
    h=st.floats(-0.05, 0.3),
    u=st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6).map(np.array),
)
def test_a_row_that_holds_implies_the_stop_clearance(
    safety: SelfCollisionSafety,
    g: np.ndarray,
    centre: np.ndarray,
    width: np.ndarray,
    h: float,
    u: np.ndarray,
) -> None:
    """Inner approximation: every ``x`` in the bounds that satisfies the linear row has
    ``C(x) >= 0`` (the concave ``phi`` lies above its chord)."""
    nv = len(safety.a_max)
    G = np.zeros((1, nv))
    G[0, :6] = 0.3 * g
    lb, ub = np.zeros(nv), np.zeros(nv)
    lb[:6], ub[:6] = centre - width, centre + width
    rows = safety.rows(np.array([0]), np.array([h]), G, lb, ub, DT)
    x = lb + np.concatenate([u, np.zeros(nv - 6)]) * (ub - lb)
    if h - safety.floor_m < 0.0:
        return  # below the floor the demand is capped (separation), not the clearance
    # A dropped row is one no x in the bounds can violate.
    if rows.size == 0 or float(rows.A[0] @ x) >= rows.b[0]:
        assert _stop_clearance(safety, h, G[0], x, DT) >= -1e-12


@settings(max_examples=100, deadline=None)
@given(
    g=st.lists(st.lists(st.floats(-0.5, 0.5), min_size=4, max_size=4), min_size=3, max_size=3),
    x0=st.lists(st.floats(-2.0, 2.0), min_size=4, max_size=4).map(np.array),
)
def test_braking_keeps_every_row_feasible(
    safety: SelfCollisionSafety, g: list[list[float]], x0: np.ndarray
) -> None:
    """Recursive feasibility on a linear distance model (three pairs, four joints): once a
    velocity meets every row, braking every joint by ``a dt`` meets every row of the next
    step too, and so on until rest (so the QP never needs its slack for these pairs)."""
    nv = len(safety.a_max)
    G = np.zeros((3, nv))
    G[:, :4] = g
    a = safety.a_max
    x = np.zeros(nv)
    x[:4] = x0
    travel = x * DT + x * np.abs(x) / (2.0 * a)
    # Place each pair exactly where the stop from x just fits (the hardest case).
    h = safety.floor_m + (-DT * G @ x - np.minimum(G * travel, 0.0).sum(axis=1)) / safety.gain
    h = np.maximum(h, safety.floor_m)
    for _ in range(1000):
        h = h + G @ x * DT
        x = x - np.clip(x, -a * DT, a * DT)
        lb, ub = x - 1e-12, x + 1e-12
        for p in range(3):
            assert _stop_clearance(safety, h[p], G[p], x, DT) >= -1e-9
        rows = safety.rows(np.arange(3), h, G, lb, ub, DT)
        assert np.all(rows.A @ x >= rows.b - 1e-6)
        if not x.any():
            break
    assert not x.any()


def test_lever_bounds_every_gradient(ik_astro: RobotModel, ik_twin7: RobotModel) -> None:
    """``lever`` bounds ``|dh/dq|`` of every pair at random configurations, so the reach test
    never drops a pair that could come within the floor."""
    rng = np.random.default_rng(5)
    for robot in (ik_astro, ik_twin7):
        ik = TeleopIk(robot)
        data = robot.model.createData()
        for _ in range(20):
            q = rng.uniform(robot.q_lower, robot.q_upper)
            pin.computeJointJacobians(robot.model, data, q)
            ik.pairs.distances(data)
            G = ik.pairs.gradients(data, np.arange(ik.pairs.n_pairs))
            assert np.all(np.abs(G) <= ik.pairs.lever + 1e-9)


_CROSSING = """<?xml version="1.0"?>
<robot name="crossing">
  <link name="base"><collision><origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/>
    <geometry><cylinder radius="0.04" length="0.4"/></geometry></collision></link>
  <joint name="spin" type="revolute"><parent link="base"/><child link="mid"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.1" upper="0.1" velocity="1.0" effort="1"/></joint>
  <link name="mid"><collision><origin xyz="0 1.0 0" rpy="0 0 0"/>
    <geometry><sphere radius="0.01"/></geometry></collision></link>
  <joint name="slide" type="prismatic"><parent link="mid"/><child link="bar"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.5" upper="0.5" velocity="1.0" effort="1"/></joint>
  <link name="bar"><collision><origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <geometry><cylinder radius="0.04" length="0.4"/></geometry></collision></link>
</robot>
"""


def _crossing_robot(tmp_path: Path) -> RobotModel:
    """Two capsules, one along x (fixed), one along y on a vertical slide: at ``slide = -0.3``
    their axes cross (a small sphere on a middle link keeps them from being adjacent)."""
    (tmp_path / "crossing.urdf").write_text(_CROSSING)
    (tmp_path / "crossing.toml").write_text(
        'name = "crossing"\nurdf = "crossing.urdf"\nbase_frame = "base"\n'
        '[joint_sets]\nall = ["spin", "slide"]\n[tasks]\n'
    )
    return load_robot(tmp_path / "crossing.toml")


def test_zero_normal_falls_back_to_a_separating_direction(tmp_path: Path) -> None:
    """Crossed capsule axes: coal's normal is zero; the gradient uses the common
    perpendicular instead, moving along it separates, and the IK pulls the bodies apart."""
    robot = _crossing_robot(tmp_path)
    ik = TeleopIk(robot)
    pair = ik.pair_names.index(("base_0", "bar_0"))
    q = np.array([0.0, -0.3])
    data = robot.model.createData()
    pin.computeJointJacobians(robot.model, data, q)
    h = ik.pairs.distances(data)[pair]
    assert h == pytest.approx(-0.08, abs=1e-6)
    assert np.allclose(ik.pairs.results[pair].normal, 0.0), "coal gives no normal here"
    g = ik.pairs.gradients(data, np.array([pair]))[0]
    assert ik.pairs.fallback_normals == 1
    assert abs(g[1]) == pytest.approx(1.0) and g[0] == pytest.approx(0.0, abs=1e-12)
    assert ik.pair_distances(q + 1e-3 * g)[pair] > h + 0.9e-3
    for _ in range(500):
        q = ik.step(q, {}).q_next
    assert ik.pair_distances(q)[pair] > 0.0


def test_no_task_weight_overpowers_the_rows(
    ik_astro: RobotModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Hand targets inside the torso with every task weight times 10^4: no pair goes below
    the floor, and the slack is exact: it is nonzero only in steps whose hard constraint
    (rows and bounds, without slack) has no solution."""
    cfg = ik_astro.config
    heavy = dataclasses.replace(
        cfg,
        tasks={n: dataclasses.replace(t, weight=t.weight * 1e4) for n, t in cfg.tasks.items()},
    )
    ik = TeleopIk(dataclasses.replace(ik_astro, config=heavy))
    qp: dict[str, np.ndarray] = {}

    def capture(P, c, lb, ub, G=None, h=None, backend="piqp_dense"):  # type: ignore[no-untyped-def]
        # With rows, z = (x, s) and G = [-A, -I]: keep the rows and bounds on x alone.
        if G is not None:
            n = P.shape[0] - G.shape[0]
            qp.update(lb=lb[:n], ub=ub[:n], A=-G[:, :n], b=-h)
        return solve_qp(P, c, lb, ub, G, h, backend)

    monkeypatch.setattr(solver_module, "solve_qp", capture)
    q = ik_astro.q_neutral.copy()
    targets = ik.task_poses(q)
    for name in ("left_hand", "right_hand"):
        targets[name] = pin.SE3(targets[name].rotation, np.array([0.0, 0.0, 0.75]))
    rows_seen = 0
    for _ in range(300):
        s = ik.step(q, targets)
        assert s.ok
        rows_seen += s.safety_rows
        if s.max_slack_m_s > 1e-6:
            n = qp["lb"].size
            hard = solve_qp(np.eye(n), np.zeros(n), qp["lb"], qp["ub"], -qp["A"], -qp["b"])
            assert hard is None, "slack used although the rows could hold"
        q = s.q_next
        assert ik.pair_distances(q).min() >= ik.safety.floor_m
    assert rows_seen > 0, "the rows must have been exercised"


def _toml(data: dict[str, Any], prefix: str = "") -> str:
    """Minimal TOML writer for the robot config (strings, numbers, arrays, tables)."""

    def value(v: Any) -> str:
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\") + '"'
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    out = "".join(f"{k} = {value(v)}\n" for k, v in data.items() if not isinstance(v, dict))
    for k, v in data.items():
        if isinstance(v, dict):
            out += f"\n[{prefix}{k}]\n" + _toml(v, f"{prefix}{k}.")
    return out


def _variant(tmp_path: Path, table: str, key: str, value: float) -> Path:
    """astro.toml with ``[table] key = value`` (URDF path made absolute)."""
    src = builtin_robot_config("astro")
    data = tomllib.loads(src.read_text())
    data["urdf"] = str(src.parent / data["urdf"])
    data[table][key] = value
    path = tmp_path / "variant.toml"
    path.write_text(_toml(data))
    return path


@pytest.mark.parametrize(
    ("table", "key", "value", "reason"),
    [
        ("ik", "max_acceleration_rad_s2", 10.0, "acceleration_limit_rad_s2"),
        ("ik", "acceleration_share", 1.5, "must be in (0, 1]"),
        ("ik", "recovery_speed_rad_s", 0.0, "must be > 0"),
        ("collision", "safety_floor_m", 0.0, "at 0 the robot would touch"),
        ("collision", "safety_gain", 0.0, "must be in (0, 1]"),
        ("collision", "safety_penalty_factor", 0.5, "could outweigh the safety constraint"),
        ("collision", "separation_speed_m_s", 0.0, "must be > 0"),
    ],
)
def test_loader_refuses_unsafe_settings_with_the_reason(
    tmp_path: Path, table: str, key: str, value: float, reason: str
) -> None:
    with pytest.raises(ConfigError) as info:
        load_robot(_variant(tmp_path, table, key, value))
    assert info.value.key == f"{table}.{key}"
    assert reason in info.value.reason


def test_the_variant_writer_is_faithful(tmp_path: Path, ik_astro: RobotModel) -> None:
    """Control for the test above: an unchanged value loads the shipped config as is."""
    robot = load_robot(_variant(tmp_path, "ik", "backend", "piqp_dense"))
    assert robot.config.ik == ik_astro.config.ik
    assert robot.config.collision == ik_astro.config.collision
