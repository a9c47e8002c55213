"""Benchmark: TeleopIk against pink on robots with few and with many collision pairs.

Two robots, each run by both IKs in the same process, interleaved step by step so that both
see the same machine load:

(a) Astro (``common/robots/astro``): its checked pairs of capsules and spheres;
(b) Romeo's upper body from example-robot-data (``tests/robots/romeo_upper``): its collision
    meshes read as convex hulls (``collision.geometry = "convex_hull"``), pairs chosen by
    geometry minus the SRDF's disabled pairs (337 hull pairs).

Same closed-loop problem for both IKs: every ``pose`` task (the hands) follows a scripted
target that swaps the hands across the chest and back, with a circle on top, so pairs come
within the activation distance; the other tasks get no target. pink (pin-pink, ``bench``
extra) gets a FrameTask per pose task (same weights), a small PostureTask, ConfigurationLimit,
VelocityLimit and its SelfCollisionBarrier over the same pairs (``d_min = 0``, default gain),
solver piqp, as in ``bench_ik_vs_pink.py``.

Printed per robot: the checked pairs, how many pairs TeleopIk's broad phase computed exactly
per step (mean, max), and per IK the median and p99 step time [ms] and the minimum signed
distance over the run (every pair exactly, after the run's steps) [mm], plus pink / TeleopIk.
A third run, TeleopIk with the broad phase off ("no broad": every pair exactly), times what
the broad phase saves.

Run:  python benchmarks/bench_many_pairs.py [--steps 1000] [--dt 0.004]
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import time
from collections.abc import Generator
from pathlib import Path

import numpy as np
import pinocchio as pin
from bench_ik_vs_pink import pink_step

from astro_teleop.common.robot_model import RobotModel, builtin_robot_config, load_robot
from astro_teleop.services.ik_server.ik import TeleopIk

Run = Generator[None, None, dict]
"""A closed-loop run: one control step per ``next()``, the results dict when exhausted."""

_ROMEO_DIR = Path(__file__).resolve().parents[1] / "tests" / "robots" / "romeo_upper"


def romeo_config() -> Path:
    """The Romeo upper-body config (example-robot-data's URDF and SRDF, legs and fingers
    locked)."""
    return _ROMEO_DIR / "romeo_upper.toml"


def pose_tasks(robot: RobotModel) -> list[str]:
    """Names of the robot's ``pose`` tasks (the hands)."""
    return [n for n, t in robot.config.tasks.items() if t.type == "pose"]


def scripted_targets(
    start: dict[str, pin.SE3], hands: list[str], t_s: float, period_s: float
) -> dict[str, pin.SE3]:
    """Base-frame targets at ``t_s``: each hand goes to the other's start and back (one
    swap per period, smoothstep) with a 4 cm circle on top."""
    u = (t_s % period_s) / period_s
    a = 0.5 - 0.5 * math.cos(2.0 * math.pi * u)  # 0 -> 1 -> 0
    phase = 4.0 * math.pi * u
    circle = 0.04 * np.array([0.0, math.cos(phase), math.sin(phase)])
    out = {}
    for name, other in zip(hands, hands[::-1], strict=True):
        target = pin.SE3(start[name])
        p0, p1 = start[name].translation, start[other].translation
        target.translation = (1.0 - a) * p0 + a * p1 + circle
        out[name] = target
    return out


def run_teleop_ik(
    robot: RobotModel, steps: int, dt_s: float, period_s: float, broad_phase: bool = True
) -> Run:
    """Closed-loop TeleopIk run; returns step times [s], kept pairs, minimum distance [m].
    ``broad_phase=False``: every pair's exact distance at every step (the ablation)."""
    ik = TeleopIk(robot, dt_s=dt_s)
    if not broad_phase:
        ik.safety.broad_phase_on = False
    hands = pose_tasks(robot)
    q = robot.q_neutral.copy()
    start = ik.task_poses(q)
    times, kept, min_d = [], [], math.inf
    for k in range(steps):
        targets = scripted_targets(start, hands, k * dt_s, period_s)
        t0 = time.perf_counter()
        out = ik.step(q, targets)
        times.append(time.perf_counter() - t0)
        q = out.q_next
        kept.append(ik.pairs.exact_count)
        min_d = min(min_d, float(ik.pair_distances(q).min()))
        yield
    return {"times": np.array(times), "kept": np.array(kept), "min_distance_m": min_d}


def run_pink(robot: RobotModel, steps: int, dt_s: float, period_s: float) -> Run:
    """Closed-loop pink run on the same problem and pairs."""
    import pink
    from pink.barriers import SelfCollisionBarrier
    from pink.limits import ConfigurationLimit, VelocityLimit
    from pink.tasks import FrameTask, PostureTask

    cfg, model = robot.config, robot.model
    geom_model = robot.collision_model
    q = robot.q_neutral.copy()
    configuration = pink.Configuration(
        model,
        model.createData(),
        q,
        collision_model=geom_model,
        collision_data=pin.GeometryData(geom_model),
    )
    metric = TeleopIk(robot, dt_s=dt_s)  # shared targets and the exact distance metric
    hands = pose_tasks(robot)
    start = metric.task_poses(q)
    tasks = {
        name: FrameTask(
            cfg.tasks[name].frame,
            position_cost=math.sqrt(cfg.tasks[name].weight),
            orientation_cost=math.sqrt(cfg.tasks[name].weight * cfg.tasks[name].orientation_weight),
            gain=min(1.0, cfg.tasks[name].gain_per_s * dt_s),
        )
        for name in hands
    }
    posture = PostureTask(cost=1e-3)
    posture.set_target(robot.q_neutral)
    barrier = SelfCollisionBarrier(n_collision_pairs=len(geom_model.collisionPairs), d_min=0.0)
    limits = [ConfigurationLimit(model), VelocityLimit(model, robot.v_max)]
    times, failures, min_d = [], 0, math.inf
    for k in range(steps):
        targets = scripted_targets(start, hands, k * dt_s, period_s)
        t0 = time.perf_counter()
        configuration.update(q)
        velocity = pink_step(
            configuration, tasks, posture, limits, barrier, robot.base_placement, targets, dt_s
        )
        if velocity is None:
            velocity = np.zeros(model.nv)
            failures += 1
        q = pin.integrate(model, q, velocity * dt_s)
        times.append(time.perf_counter() - t0)
        min_d = min(min_d, float(metric.pair_distances(q).min()))
        yield
    return {"times": np.array(times), "failures": failures, "min_distance_m": min_d}


def interleave(*runs: Run) -> list[dict]:
    """Step all runs in turn until they finish; their results in order."""
    results: list[dict | None] = [None] * len(runs)
    live = list(enumerate(runs))
    while live:
        for i, run in list(live):
            try:
                next(run)
            except StopIteration as stop:
                results[i] = stop.value
                live.remove((i, run))
    return [r for r in results if r is not None]


def bench(label: str, robot: RobotModel, steps: int, dt_s: float, period_s: float) -> dict:
    """Both IKs on ``robot``, interleaved; prints and returns the figures."""
    gc.collect()
    gc.disable()
    try:
        ours, theirs, exhaustive = interleave(
            run_teleop_ik(robot, steps, dt_s, period_s),
            run_pink(robot, steps, dt_s, period_s),
            run_teleop_ik(robot, steps, dt_s, period_s, broad_phase=False),
        )
    finally:
        gc.enable()
    n_pairs = len(robot.collision_pairs)
    rows = {}
    runs = (("TeleopIk", ours), ("pink", theirs), ("no broad", exhaustive))
    for name, res in runs:
        t_ms = res["times"] * 1e3
        rows[name] = (
            float(np.median(t_ms)),
            float(np.percentile(t_ms, 99)),
            res["min_distance_m"] * 1e3,
        )
    print(f"\n({label}) {robot.config.name}: {robot.nv} joints, {n_pairs} checked pairs")
    print(
        f"  broad phase: {ours['kept'].mean():.1f} pairs computed exactly per step (mean), "
        f"max {int(ours['kept'].max())}, of {n_pairs}"
    )
    print(f"  {'':10s} {'median [ms]':>12s} {'p99 [ms]':>10s} {'min distance [mm]':>18s}")
    for name, (med, p99, dmin) in rows.items():
        print(f"  {name:10s} {med:12.3f} {p99:10.3f} {dmin:18.1f}")
    ratio = rows["pink"][0] / rows["TeleopIk"][0]
    print(
        f"  pink / TeleopIk: median {ratio:.1f}x, p99 {rows['pink'][1] / rows['TeleopIk'][1]:.1f}x"
    )
    if theirs["failures"]:
        print(f"  pink failed solves: {theirs['failures']}")
    return {"rows": rows, "ratio": ratio, "kept": float(ours["kept"].mean()), "pairs": n_pairs}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000, help="control steps per IK and robot")
    parser.add_argument("--dt", type=float, default=0.004, help="control period [s]")
    parser.add_argument("--period", type=float, default=2.0, help="script period [s]")
    args = parser.parse_args()
    print(f"load average (1 min): {os.getloadavg()[0]:.2f}")
    bench("a", load_robot(builtin_robot_config("astro")), args.steps, args.dt, args.period)
    bench("b", load_robot(romeo_config()), args.steps, args.dt, args.period)
    print(f"\nload average (1 min): {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
