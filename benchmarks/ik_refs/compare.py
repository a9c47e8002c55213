"""The reference comparison (benchmark side): every solver in its worker, interleaved, scored.

Two closed-loop runs per solver over the same targets, each from ``q0`` after a ``reset``:

* **warm blocks**: the targets of ``block_steps`` consecutive steps go to a worker at once and
  it runs them closed loop (its step times are those of a solver running hot); the solvers
  take turns block by block, the order rotating each block;
* **lock-step**: one request per step with the measured ``q`` (the solver's previous command,
  held by the benchmark) and the step's targets, as an IK server gets them; the solvers take
  turns step by step, the order rotating each step.

Each worker times its solver step alone (``time.perf_counter``), so the two modes differ only
in what the machine does between steps. Both trajectories are scored by one
:class:`~ik_refs.scorer.Scorer`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from astro_teleop.common.robot_model import RobotModel
from ik_refs.client import WorkerClient, WorkerError, start_worker
from ik_refs.problem import build_problem
from ik_refs.protocol import Problem, Ready
from ik_refs.scorer import Score, Scorer
from ik_refs.venvs import VenvUnavailableError


@dataclass
class SolverRun:
    """One solver's two runs."""

    name: str
    ready: Ready
    warm_q: np.ndarray
    warm_times_s: np.ndarray
    warm_ok: np.ndarray
    lock_q: np.ndarray
    lock_times_s: np.ndarray
    lock_ok: np.ndarray
    warm_score: Score | None = None
    lock_score: Score | None = None


@dataclass
class Comparison:
    """Every solver's runs, the solvers skipped and why, the load."""

    runs: list[SolverRun]
    skipped: dict[str, str] = field(default_factory=dict)
    """Solver -> why it did not run (venv not buildable, worker failed)."""
    load_before: float = math.nan
    load_after: float = math.nan
    problem: Problem | None = None


def start_all(
    names: list[str], problem: Problem, log: Callable[[str], None]
) -> tuple[dict[str, WorkerClient], dict[str, str]]:
    """Start each solver's worker; the ones that cannot start are skipped with the reason."""
    clients: dict[str, WorkerClient] = {}
    skipped: dict[str, str] = {}
    for name in names:
        try:
            clients[name] = start_worker(name, problem)
        except VenvUnavailableError as exc:
            skipped[name] = f"its venv could not be built: {exc.reason}"
        except WorkerError as exc:
            skipped[name] = f"its worker failed to set up: {exc}"
        if name in skipped:
            log(f"[bench] skipping {name}: {skipped[name]}")
    return clients, skipped


WARMUP_STEPS = 20
"""Steps each solver runs (untimed, discarded) before the runs: first-call costs (imports,
allocations, solver set-up) are not a control step's."""


def _rotated(names: list[str], k: int) -> list[str]:
    k %= max(len(names), 1)
    return names[k:] + names[:k]


def run_comparison(
    robot: RobotModel,
    names: list[str],
    targets: np.ndarray,
    task_names: list[str],
    dt_s: float,
    block_steps: int = 300,
    options: dict[str, float] | None = None,
    log: Callable[[str], None] = print,
) -> Comparison:
    """Run ``names`` (``ours`` first, then references) on ``targets`` ``(steps, n_tasks, 4,
    4)`` (world frame, in ``task_names`` order), interleaved, and score every trajectory.

    A solver that cannot start, or whose worker fails during the runs, is dropped and listed
    in :attr:`Comparison.skipped` with the reason; the others go on.
    """
    problem = build_problem(robot, task_names, dt_s, options)
    q0 = np.asarray(problem.q0)
    steps, nv = len(targets), len(q0)
    clients, skipped = start_all(names, problem, log)

    def drop(name: str, exc: WorkerError) -> None:
        skipped[name] = f"its worker failed during the run: {exc}"
        log(f"[bench] dropping {name}: {skipped[name]}")
        clients.pop(name).close()

    warm_q = {n: np.empty((steps, nv)) for n in clients}
    warm_t = {n: np.empty(steps) for n in clients}
    warm_ok = {n: np.empty(steps) for n in clients}
    lock_q = {n: np.empty((steps, nv)) for n in clients}
    lock_t = {n: np.empty(steps) for n in clients}
    lock_ok = {n: np.empty(steps) for n in clients}
    try:
        for name in list(clients):
            try:
                clients[name].block(q0, targets[: min(WARMUP_STEPS, steps)])
                clients[name].reset(q0)
            except WorkerError as exc:
                drop(name, exc)
        load_before = os.getloadavg()[0]
        q_last = {n: q0.copy() for n in clients}
        for b, start in enumerate(range(0, steps, block_steps)):
            end = min(start + block_steps, steps)
            for name in _rotated(list(clients), b):
                try:
                    res = clients[name].block(q_last[name], targets[start:end])
                except WorkerError as exc:
                    drop(name, exc)
                    continue
                q_last[name] = res.q[-1]
                warm_q[name][start:end] = res.q
                warm_t[name][start:end] = res.step_times_s
                warm_ok[name][start:end] = res.ok
        for name in list(clients):
            try:
                clients[name].reset(q0)
            except WorkerError as exc:
                drop(name, exc)
        q_meas = {n: q0.copy() for n in clients}
        for k in range(steps):
            for name in _rotated(list(clients), k):
                try:
                    res = clients[name].step(q_meas[name], targets[k])
                except WorkerError as exc:
                    drop(name, exc)
                    continue
                q_meas[name] = lock_q[name][k] = res.q_next
                lock_t[name][k] = res.step_time_s
                lock_ok[name][k] = 1.0 if res.ok else 0.0
        load_after = os.getloadavg()[0]
        runs = [
            SolverRun(
                name=name,
                ready=client.ready,  # type: ignore[arg-type]
                warm_q=warm_q[name],
                warm_times_s=warm_t[name],
                warm_ok=warm_ok[name],
                lock_q=lock_q[name],
                lock_times_s=lock_t[name],
                lock_ok=lock_ok[name],
            )
            for name, client in clients.items()
        ]
    finally:
        for client in clients.values():
            client.close()
    scorer = Scorer(robot, task_names, dt_s)
    for run in runs:
        run.warm_score = scorer.score(q0, run.warm_q, targets, run.warm_ok)
        run.lock_score = scorer.score(q0, run.lock_q, targets, run.lock_ok)
    return Comparison(
        runs=runs, skipped=skipped, load_before=load_before, load_after=load_after, problem=problem
    )


def _ms(times_s: np.ndarray) -> tuple[float, float]:
    return float(np.median(times_s) * 1e3), float(np.percentile(times_s, 99) * 1e3)


def format_table(comparison: Comparison) -> list[str]:
    """The side-by-side table (markdown) and the ratios to ours, one string per line."""
    runs = comparison.runs
    lines = [
        "| solver | warm median / p99 [ms] | lock-step median / p99 [ms] | min signed distance "
        "[mm] | max q excess [mrad] | max v excess [rad/s] | max accel [rad/s^2] | mean "
        "hand-target [mm] | failures |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for run in runs:
        s = run.lock_score
        if s is None:
            continue
        warm, lock = _ms(run.warm_times_s), _ms(run.lock_times_s)
        lines.append(
            f"| {run.name} | {warm[0]:.3f} / {warm[1]:.3f} | {lock[0]:.3f} / {lock[1]:.3f} | "
            f"{s.min_distance_m * 1e3:.1f} | {s.max_position_excess_rad * 1e3:.3f} | "
            f"{s.max_velocity_excess_rad_s:.3f} | {s.max_accel_rad_s2:.0f} | "
            f"{s.mean_hand_error_m * 1e3:.1f} | {s.failures} |"
        )
    ours = next((r for r in runs if r.name == "ours"), None)
    if ours is not None:
        base = [*_ms(ours.warm_times_s), *_ms(ours.lock_times_s)]
        lines.append("")
        lines.append(
            "| solver / ours | warm median | warm p99 | lock-step median | lock-step p99 |"
        )
        lines.append("|---|---|---|---|---|")
        for run in runs:
            mine = [*_ms(run.warm_times_s), *_ms(run.lock_times_s)]
            lines.append(
                f"| {run.name} | "
                + " | ".join(f"{m / b:.2f}x" for m, b in zip(mine, base, strict=True))
                + " |"
            )
    return lines


def format_details(comparison: Comparison) -> list[str]:
    """Per solver: versions, notes, pairs, the warm trajectory's checks, where the minimum
    distance was, and how far the warm and lock-step trajectories drifted apart."""
    lines = []
    for run in comparison.runs:
        r, w, s = run.ready, run.warm_score, run.lock_score
        if w is None or s is None:
            continue
        versions = ", ".join(f"{k} {v}" for k, v in r.versions.items())
        lines.append(f"{run.name}: {versions}; {r.n_pairs} pairs checked")
        lines.extend(f"  - {note}" for note in r.notes)
        lines.append(
            f"  lock-step: min {s.min_distance_m * 1e3:.1f} mm ({s.min_pair[0]} / "
            f"{s.min_pair[1]}, step {s.min_step}), {s.contact_steps} steps in contact"
        )
        drift = float(np.max(np.abs(run.warm_q - run.lock_q)))
        lines.append(
            f"  warm-block trajectory: min {w.min_distance_m * 1e3:.1f} mm, q excess "
            f"{w.max_position_excess_rad * 1e3:.3f} mrad, v excess "
            f"{w.max_velocity_excess_rad_s:.3f} rad/s, hand-target "
            f"{w.mean_hand_error_m * 1e3:.1f} mm, {w.failures} failures; max |q_warm - q_lock| "
            f"{drift:.2e} rad"
        )
    for name, why in comparison.skipped.items():
        lines.append(f"{name}: skipped: {why}")
    return lines
