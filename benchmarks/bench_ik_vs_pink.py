"""Benchmark: astro-teleop's TeleopIk against pink, placo and mink on the same teleop problem.

Same robot (the 17-DoF Astro model, all checked collision pairs of capsules and spheres),
same tasks (both hands 6-D, head orientation, torso lean and yaw, posture regularisation),
same scripted target trajectory, same control period, each IK in closed loop on its own
configuration. The script drives the left hand through the torso, the right hand into the head,
both hands across the chest (swapped) and turns head and torso, so the self-collision
constraints matter.

Part 1, the references (``benchmarks/ik_refs``): every solver, ours included, runs in a worker
process of its own (placo and mink each in a private venv built on demand from PyPI, since
they pin their own pinocchio / MuJoCo; pink and ours in this one) and is driven through the
same msgpack protocol, in two modes: warm blocks of ``--block-steps`` steps run closed loop
inside the worker, and lock-step (one request per step with the measured ``q``), the solvers
taking turns block by block and step by step so that all see the same machine load. Each
worker times its solver step alone. One pinocchio + coal scorer checks every trajectory:
minimum signed distance, joint-limit and velocity-limit excess, acceleration, mean
palm-to-target distance, failed solves. A reference whose venv cannot be built (no network)
is skipped with the reason. How each reference is configured: ``docs/ik.md`` ("References:
placo, mink, pink") and each worker's docstring. The ``floor`` row is our IK again, timed on
the pinocchio, coal and piqp calls of each step only (``ik_refs/floor_worker.py``): what any
Python step over those libraries costs at least.

Part 2, in process (``--no-in-process`` skips it): TeleopIk and pink as before, interleaved
step by step in this process, their commands also fed, as the IK server sends them
(``position_rad = q_next``, ``velocity_rad_s = qdot``), through the bridge's
``MotionLimiter`` with the robot's limits: the *executed* reference is what the robot does.
It reports its minimum signed distance, the largest commanded acceleration, and how far the
executed reference left the commanded path. A third run, TeleopIk with its safety rows
switched off (an ablation), gives the step time the safety layer costs. pink there is set up
by :func:`make_pink`: FrameTasks for the hands, an orientation-only FrameTask for the head, a
FrameTask on the head frame with position cost on x only (lean) and one on the torso with
orientation cost on z only (yaw), a small PostureTask, ConfigurationLimit, VelocityLimit and a
SelfCollisionBarrier over all checked pairs, solver piqp. Differences pink cannot express:
its tasks move all joints (no per-task joint sets), its costs are in the frame's local axes,
its barrier is a CBF inequality rather than a cost.

Run:  python benchmarks/bench_ik_vs_pink.py [--refs floor,pink,placo,mink] [--steps 1500]
      [--block-steps 300] [--dt 0.004] [--safety-margin-m 0.02] [--no-in-process]
Prints the references' table (step times of both modes and the ratios to ours, the scorer's
checks), each solver's versions and configuration notes, then the in-process table, plus
the 1-minute load average. ``--safety-margin-m`` and ``--barrier-weight`` override
TeleopIk's barrier for trade-off studies (in both parts).
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import time
from collections.abc import Generator
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from ik_refs.client import WORKERS
from ik_refs.compare import format_details, format_table, run_comparison
from ik_refs.problem import world_targets

from astro_teleop.common.robot_model import RobotModel, builtin_robot_config, load_robot
from astro_teleop.services.ik_server.ik import TeleopIk
from astro_teleop.services.robot_bridge.limiter import MotionLimiter
from astro_teleop.services.robot_bridge.spec import RobotSpec

Run = Generator[None, None, dict]
"""A closed-loop run: one control step per ``next()``, the results dict when exhausted."""


def _smooth(t: float) -> float:
    """Smoothstep 0 -> 1 on [0, 1]."""
    t = min(max(t, 0.0), 1.0)
    return t * t * (3.0 - 2.0 * t)


def scripted_targets(start: dict[str, pin.SE3], t_s: float, period_s: float) -> dict[str, pin.SE3]:
    """Targets (base frame) at time ``t_s`` of a script that repeats every ``period_s``.

    Phases (fractions of the period): 0-0.25 left hand through the torso, 0.25-0.5 right
    hand into the head, 0.5-0.75 hands swapped across the chest, 0.75-1 back home; head and
    torso turn and lean all along.
    """
    u = (t_s % period_s) / period_s
    left = pin.SE3(start["left_hand"])
    right = pin.SE3(start["right_hand"])
    pl, pr = start["left_hand"].translation.copy(), start["right_hand"].translation.copy()
    torso_target = np.array([-0.05, -0.05, 0.65])
    head_target = np.array([0.05, 0.0, 0.95])
    if u < 0.25:
        a = _smooth(u / 0.125)
        left.translation = (1 - a) * pl + a * torso_target
    elif u < 0.5:
        a = _smooth((u - 0.25) / 0.125)
        right.translation = (1 - a) * pr + a * head_target
    elif u < 0.75:
        a = _smooth((u - 0.5) / 0.125)
        swap_l, swap_r = pl.copy(), pr.copy()
        swap_l[1], swap_r[1] = pr[1], pl[1]
        left.translation = (1 - a) * pl + a * swap_l
        right.translation = (1 - a) * pr + a * swap_r
    phase = 2.0 * math.pi * u
    head = pin.SE3(start["head"])
    head.rotation = (
        pin.rpy.rpyToMatrix(0.2 * math.sin(2 * phase), 0.3 * math.sin(phase), 0.6 * math.sin(phase))
        @ head.rotation
    )
    lean = pin.SE3(start["torso_pitch"])
    lean.translation = lean.translation + np.array([0.08 * math.sin(phase), 0.0, 0.0])
    yaw = pin.SE3(start["torso_yaw"])
    yaw.rotation = pin.rpy.rpyToMatrix(0.0, 0.0, 0.5 * math.sin(phase)) @ yaw.rotation
    return {
        "left_hand": left,
        "right_hand": right,
        "head": head,
        "torso_pitch": lean,
        "torso_yaw": yaw,
    }


def _hand_error_m(ik: TeleopIk, q: np.ndarray, targets: dict[str, pin.SE3]) -> float:
    """Mean distance [m] of the two palms from their targets (tracking, for context)."""
    poses = ik.task_poses(q)
    return float(
        np.mean(
            [
                np.linalg.norm(poses[h].translation - targets[h].translation)
                for h in ("left_hand", "right_hand")
            ]
        )
    )


class Executed:
    """The bridge's limiter fed with an IK's commands: the executed reference and its errors."""

    def __init__(self, robot: RobotModel, ik: TeleopIk, dt_s: float) -> None:
        self.ik, self.dt_s = ik, dt_s
        self.limiter = MotionLimiter(RobotSpec.from_robot_model(robot))
        self.limiter.reset(robot.q_neutral)
        self.qdot_prev = np.zeros(robot.nv)
        self.min_distance_m = math.inf
        self.max_accel_rad_s2 = 0.0
        self.max_deviation_rad = 0.0

    def command(self, q_next: np.ndarray, qdot: np.ndarray) -> None:
        """One command (as the IK server sends it) through the limiter, then checked."""
        dt = self.dt_s
        self.max_accel_rad_s2 = max(
            self.max_accel_rad_s2, float(np.max(np.abs(qdot - self.qdot_prev))) / dt
        )
        self.qdot_prev = qdot
        ref, _ = self.limiter.step(dt, q_next, qdot)
        deviation = float(np.max(np.abs(ref - q_next - qdot * dt)))
        self.max_deviation_rad = max(self.max_deviation_rad, deviation)
        self.min_distance_m = min(self.min_distance_m, float(self.ik.pair_distances(ref).min()))

    def results(self) -> dict:
        return {
            "executed_min_distance_m": self.min_distance_m,
            "max_accel_rad_s2": self.max_accel_rad_s2,
            "max_deviation_rad": self.max_deviation_rad,
        }


class _NoSafetyRows(TeleopIk):
    """Ablation: TeleopIk without its safety rows (benchmark only, to time their cost)."""

    def _classify_pairs(
        self, h: np.ndarray, reach_m: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        contact, near, _, _, _, _ = super()._classify_pairs(h, reach_m)
        none = np.zeros(0, dtype=np.intp)
        return contact, near, np.arange(near.size), none, none, near


def run_teleop_ik(
    robot: RobotModel, steps: int, dt_s: float, period_s: float, safety: bool = True
) -> Run:
    """Closed-loop run of TeleopIk, one step per ``next()``; returns times [s], distances [m]."""
    ik = TeleopIk(robot, dt_s=dt_s) if safety else _NoSafetyRows(robot, dt_s)
    executed = Executed(robot, ik, dt_s)
    q = robot.q_neutral.copy()
    start = ik.task_poses(q)
    times, min_d, hand_errors = [], math.inf, []
    row_steps, max_slack = 0, 0.0
    for k in range(steps):
        targets = scripted_targets(start, k * dt_s, period_s)
        t0 = time.perf_counter()
        out = ik.step(q, targets)
        times.append(time.perf_counter() - t0)
        q = out.q_next
        row_steps += out.safety_rows > 0
        max_slack = max(max_slack, out.max_slack_m_s)
        executed.command(out.q_next, out.qdot)
        min_d = min(min_d, float(ik.pair_distances(q).min()))
        hand_errors.append(_hand_error_m(ik, q, targets))
        yield
    return {
        "times": np.array(times),
        "min_distance_m": min_d,
        "failures": ik.failures,
        "hand_error_m": float(np.mean(hand_errors)),
        "safety_row_steps": row_steps,
        "max_slack_m_s": max_slack,
        **executed.results(),
    }


def pink_step(  # type: ignore[no-untyped-def]
    configuration, tasks: dict, posture, limits: list, barrier, base: pin.SE3, targets, dt_s
) -> np.ndarray | None:
    """One pink step at ``configuration``: each task's target (base frame, moved to pink's
    world by ``base``), ``solve_ik`` with piqp, the posture task, the limits and the barrier;
    None when pink finds no solution."""
    import pink
    from pink.exceptions import NoSolutionFound

    for name, task in tasks.items():
        task.set_target(base * targets[name])
    try:
        return pink.solve_ik(
            configuration,
            [*tasks.values(), posture],
            dt_s,
            solver="piqp",
            limits=limits,
            barriers=[barrier],
            safety_break=False,
        )
    except NoSolutionFound:
        return None


@dataclass
class PinkSetup:
    """pink configured on the benchmark's problem: what ``pink_step`` needs."""

    configuration: object
    """``pink.Configuration`` (with the robot's collision model and its own data)."""
    tasks: dict
    """Task name -> pink ``FrameTask``, keyed like the targets."""
    posture: object
    """``PostureTask`` towards the neutral posture (regularisation)."""
    limits: list
    """``ConfigurationLimit`` and ``VelocityLimit``."""
    barrier: object
    """``SelfCollisionBarrier`` over all checked pairs."""


def make_pink(robot: RobotModel, dt_s: float) -> PinkSetup:
    """pink set up as closely to TeleopIk's problem as it allows (see the module docstring)."""
    import pink
    from pink.barriers import SelfCollisionBarrier
    from pink.limits import ConfigurationLimit, VelocityLimit
    from pink.tasks import FrameTask, PostureTask

    cfg = robot.config
    model = robot.model
    geom_model = robot.collision_model
    geom_data = pin.GeometryData(geom_model)
    configuration = pink.Configuration(
        model,
        model.createData(),
        robot.q_neutral.copy(),
        collision_model=geom_model,
        collision_data=geom_data,
    )

    def frame_task(name: str, position_cost: object, orientation_cost: object) -> FrameTask:
        task_cfg = cfg.tasks[name]
        return FrameTask(
            task_cfg.frame,
            position_cost=position_cost,
            orientation_cost=orientation_cost,
            gain=min(1.0, task_cfg.gain_per_s * dt_s),
        )

    hands = {
        name: frame_task(
            name,
            math.sqrt(cfg.tasks[name].weight),
            math.sqrt(cfg.tasks[name].weight * cfg.tasks[name].orientation_weight),
        )
        for name in ("left_hand", "right_hand")
    }
    head = frame_task("head", 0.0, math.sqrt(cfg.tasks["head"].weight))
    lean = frame_task("torso_pitch", [math.sqrt(cfg.tasks["torso_pitch"].weight), 0.0, 0.0], 0.0)
    yaw = frame_task("torso_yaw", 0.0, [0.0, 0.0, math.sqrt(cfg.tasks["torso_yaw"].weight)])
    posture = PostureTask(cost=1e-3)
    posture.set_target(robot.q_neutral)
    # pink's default CBF gain (1.0): with gain 1 / horizon_s (20 /s, our look-ahead) its QP
    # was infeasible in most steps of this script and the robot ended in collision.
    barrier = SelfCollisionBarrier(n_collision_pairs=len(geom_model.collisionPairs), d_min=0.0)
    return PinkSetup(
        configuration=configuration,
        tasks={**hands, "head": head, "torso_pitch": lean, "torso_yaw": yaw},
        posture=posture,
        limits=[ConfigurationLimit(model), VelocityLimit(model, robot.v_max)],
        barrier=barrier,
    )


def run_pink(robot: RobotModel, steps: int, dt_s: float, period_s: float) -> Run:
    """Closed-loop run of pink on the same problem, one step per ``next()``."""
    model = robot.model
    setup = make_pink(robot, dt_s)
    q = robot.q_neutral.copy()
    ik = TeleopIk(robot, dt_s=dt_s)  # only for the shared targets and distance metric
    start = ik.task_poses(q)
    base = robot.base_placement
    executed = Executed(robot, ik, dt_s)
    times, min_d, failures, hand_errors = [], math.inf, 0, []
    for k in range(steps):
        targets = scripted_targets(start, k * dt_s, period_s)
        t0 = time.perf_counter()
        setup.configuration.update(q)
        velocity = pink_step(
            setup.configuration,
            setup.tasks,
            setup.posture,
            setup.limits,
            setup.barrier,
            base,
            targets,
            dt_s,
        )
        if velocity is None:
            velocity = np.zeros(model.nv)  # same policy as TeleopIk: hold, count
            failures += 1
        q = pin.integrate(model, q, velocity * dt_s)
        times.append(time.perf_counter() - t0)
        executed.command(q, velocity)
        min_d = min(min_d, float(ik.pair_distances(q).min()))
        hand_errors.append(_hand_error_m(ik, q, targets))
        yield
    return {
        "times": np.array(times),
        "min_distance_m": min_d,
        "failures": failures,
        "hand_error_m": float(np.mean(hand_errors)),
        "safety_row_steps": math.nan,
        "max_slack_m_s": math.nan,
        **executed.results(),
    }


def _load_1min() -> float:
    """1-minute load average (the machine is shared: p99 depends on it)."""
    return os.getloadavg()[0]


def reference_targets(
    robot: RobotModel, steps: int, dt_s: float, period_s: float
) -> tuple[np.ndarray, list[str]]:
    """``(steps, n_tasks, 4, 4)`` world-frame targets of the script, and the task names."""
    start = TeleopIk(robot).task_poses(robot.q_neutral)
    names = list(scripted_targets(start, 0.0, period_s))
    targets = np.stack(
        [
            world_targets(robot.base_placement, scripted_targets(start, k * dt_s, period_s), names)
            for k in range(steps)
        ]
    )
    return targets, names


def run_references(robot: RobotModel, args: argparse.Namespace, refs: list[str]) -> None:
    """Part 1: ours and the references in their workers, interleaved; prints the tables."""
    targets, names = reference_targets(robot, args.steps, args.dt, args.period)
    options = {
        key: float(value)
        for key, value in (
            ("safety_margin_m", args.safety_margin_m),
            ("barrier_weight", args.barrier_weight),
        )
        if value is not None
    }
    print(
        f"Part 1: references in worker processes ({', '.join(['ours', *refs])}), "
        f"{args.steps} steps, warm blocks of {args.block_steps} and lock-step, interleaved"
    )
    comparison = run_comparison(
        robot, ["ours", *refs], targets, names, args.dt, args.block_steps, options
    )
    print(
        f"load average (1 min): {comparison.load_before:.2f} before, "
        f"{comparison.load_after:.2f} after"
    )
    for line in format_table(comparison):
        print(line)
    for line in format_details(comparison):
        print(line)


def main() -> None:
    references = [n for n in WORKERS if n != "ours"]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1500, help="control steps per IK")
    parser.add_argument("--dt", type=float, default=0.004, help="control period [s]")
    parser.add_argument("--period", type=float, default=6.0, help="script period [s]")
    parser.add_argument(
        "--refs",
        default=",".join(references),
        help=f"comma-separated references to compare with ours ({', '.join(references)}; "
        "'' for none)",
    )
    parser.add_argument(
        "--block-steps", type=int, default=300, help="steps per warm block (part 1)"
    )
    parser.add_argument(
        "--no-in-process",
        action="store_true",
        help="skip part 2 (TeleopIk and pink in this process, with the bridge's limiter)",
    )
    parser.add_argument(
        "--safety-margin-m",
        type=float,
        default=None,
        help="override collision.safety_margin_m of TeleopIk [m] (trade-off studies)",
    )
    parser.add_argument(
        "--barrier-weight",
        type=float,
        default=None,
        help="override collision.barrier.weight of TeleopIk [cost] (trade-off studies)",
    )
    args = parser.parse_args()
    refs = [r.strip() for r in args.refs.split(",") if r.strip()]
    unknown = [r for r in refs if r not in references]
    if unknown:
        parser.error(f"unknown references {unknown}; valid choices: {', '.join(references)}")
    if args.steps < 1 or args.block_steps < 1:
        parser.error("--steps and --block-steps must be >= 1")
    robot = load_robot(builtin_robot_config("astro"))
    col = robot.config.collision
    if args.safety_margin_m is not None:
        col.safety_margin_m = args.safety_margin_m
    if args.barrier_weight is not None:
        col.barrier.weight = args.barrier_weight
    n_tasks = len(scripted_targets(TeleopIk(robot).task_poses(robot.q_neutral), 0.0, 1.0))
    print(
        f"robot {robot.config.name}: {robot.nv} DoF, {len(robot.collision_pairs)} collision "
        f"pairs, {n_tasks} tasks, {args.steps} steps at dt = {args.dt * 1e3:g} ms; TeleopIk "
        f"barrier: safety margin {col.safety_margin_m * 1e3:g} mm, weight {col.barrier.weight:g},"
        f" activation {col.activation_distance_m * 1e3:g} mm, look-ahead "
        f"{col.barrier.horizon_s * 1e3:g} ms"
    )
    run_references(robot, args, refs)
    if args.no_in_process:
        return
    print()
    print("Part 2: TeleopIk and pink in this process, interleaved step by step")
    load_before = _load_1min()
    # Interleaved step by step, so all see the same machine load (these VMs are shared).
    runs = [
        run_teleop_ik(robot, args.steps, args.dt, args.period),
        run_pink(robot, args.steps, args.dt, args.period),
        run_teleop_ik(robot, args.steps, args.dt, args.period, safety=False),
    ]
    results: list[dict] = [{}, {}, {}]
    gc.disable()
    try:
        while not all(results):
            for i, run in enumerate(runs):
                if results[i]:
                    continue
                try:
                    next(run)
                except StopIteration as done:
                    results[i] = done.value
    finally:
        gc.enable()
    stats = []
    for res in results:
        t_ms = res["times"] * 1e3
        stats.append(
            {
                "median step [ms]": float(np.median(t_ms)),
                "p99 step [ms]": float(np.percentile(t_ms, 99)),
                "min signed distance [mm]": res["min_distance_m"] * 1e3,
                "executed min distance [mm]": res["executed_min_distance_m"] * 1e3,
                "mean hand-target distance [mm]": res["hand_error_m"] * 1e3,
                "max commanded accel [rad/s2]": res["max_accel_rad_s2"],
                "max executed deviation [mrad]": res["max_deviation_rad"] * 1e3,
                "steps with safety rows": float(res["safety_row_steps"]),
                "max safety slack [m/s]": res["max_slack_m_s"],
                "failed solves": float(res["failures"]),
            }
        )
    a_max = float(robot.a_max.max())
    print(f"load average (1 min): {load_before:.2f} before, {_load_1min():.2f} after")
    print(f"robot acceleration limit: {a_max:g} rad/s^2 (the bridge's limiter enforces it)")
    print(f"{'':32s} {'TeleopIk':>10s} {'pink 4.4':>10s} {'no rows':>10s}")
    for key in stats[0]:
        print(f"{key:32s} " + " ".join(f"{st[key]:10.3f}" for st in stats))
    ours, theirs, ablation = stats
    med = theirs["median step [ms]"] / ours["median step [ms]"]
    p99 = theirs["p99 step [ms]"] / ours["p99 step [ms]"]
    print(f"{'ratio pink / TeleopIk':32s} median {med:.1f}x, p99 {p99:.1f}x")
    cost = ours["median step [ms]"] - ablation["median step [ms]"]
    print(f"{'safety rows cost (median)':32s} {cost * 1e3:+.0f} us")
    closer = ours["executed min distance [mm]"] < theirs["executed min distance [mm]"]
    print(
        "TeleopIk's executed trajectory came closer to collision than pink's"
        if closer
        else "TeleopIk's executed trajectory never came closer to collision than pink's"
    )


if __name__ == "__main__":
    main()
