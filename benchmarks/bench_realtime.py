"""Real-time behaviour of the IK loop: deadline misses and step times, and what each measure buys.

The IK (Astro, every safety measure on) runs closed loop at 250 Hz on absolute deadlines, on
the scripted teleop motion of ``bench_ik_vs_pink.py`` (hands through the torso and head,
swapped across the chest), each variant in its own process so that nothing leaks between
them: no measure, ``gc.freeze()`` after start-up, CPU affinity (the loop on CPU 1), SCHED_FIFO
(priority 50), and all three (:mod:`astro_teleop.common.realtime`). Each runs quiet and with
one core busy (a busy-looping process pinned to CPU 0, as another service or a browser
would be). Per variant: step time p50 / p99 / p99.9, wake-up lateness p99 (how late the loop
starts a period), and deadline misses (a step not finished before the next period starts,
or periods skipped altogether).

    python benchmarks/bench_realtime.py --seconds 10
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

VARIANTS: dict[str, dict[str, object]] = {
    "none": {"gc_freeze": False},
    "gc.freeze": {"gc_freeze": True},
    "affinity (CPU 1)": {"gc_freeze": False, "cpu_affinity": [1]},
    "SCHED_FIFO 50": {"gc_freeze": False, "fifo_priority": 50},
    "all three": {"gc_freeze": True, "cpu_affinity": [1], "fifo_priority": 50},
}
RATE_HZ = 250.0


def child(variant: str, seconds: float) -> None:
    """Run the loop for ``seconds`` with ``variant``'s measures; print figures as JSON."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_ik_vs_pink import scripted_targets

    from astro_teleop.common.realtime import RealtimeConfig, apply_realtime
    from astro_teleop.common.robot_model import builtin_robot_config, load_robot
    from astro_teleop.services.ik_server.ik.solver import TeleopIk

    period_s = 1.0 / RATE_HZ
    robot = load_robot(builtin_robot_config("astro"))
    ik = TeleopIk(robot, dt_s=period_s)
    q = robot.q_neutral.copy()
    start = ik.task_poses(q)
    for k in range(50):  # warm up (first solves, caches) before the measures apply
        q = ik.step(q, scripted_targets(start, k * period_s, 8.0)).q_next
    outcome = apply_realtime(RealtimeConfig(**VARIANTS[variant]), "bench")  # type: ignore[arg-type]
    wait = threading.Event()
    steps, late, misses, skipped = [], [], 0, 0
    t0 = time.perf_counter()
    k = 0
    n = int(seconds * RATE_HZ)
    while k < n:
        deadline = t0 + k * period_s
        delay = deadline - time.perf_counter()
        if delay > 0:
            wait.wait(delay)
        t_wake = time.perf_counter()
        late.append(t_wake - deadline)
        out = ik.step(q, scripted_targets(start, k * period_s, 8.0))
        q = out.q_next
        t_end = time.perf_counter()
        steps.append(t_end - t_wake)
        if t_end > deadline + period_s:
            misses += 1
            behind = int((t_end - deadline) / period_s) - 1
            skipped += behind  # periods that never got a step: skip, never burst
            k += behind
        k += 1
    s, lt = np.array(steps) * 1e3, np.array(late) * 1e3
    print(
        json.dumps(
            {
                "p50": float(np.percentile(s, 50)),
                "p99": float(np.percentile(s, 99)),
                "p999": float(np.percentile(s, 99.9)),
                "late_p99": float(np.percentile(lt, 99)),
                "misses": misses,
                "skipped": skipped,
                "periods": n,
                "outcome": outcome,
            }
        )
    )


def run(variant: str, seconds: float) -> dict[str, object]:
    out = subprocess.run(
        [sys.executable, __file__, "--child", variant, "--seconds", str(seconds)],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="per variant and load [s]")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.child, args.seconds)
        return 0
    if len(os.sched_getaffinity(0)) < 2:
        print("needs 2 CPUs (the loop on CPU 1, the busy core on CPU 0)")
        return 1
    results: dict[tuple[str, str], dict[str, object]] = {}
    for load in ("quiet", "one core busy"):
        hog = None
        if load != "quiet":
            # A CPU hog on purpose, in its own process (no Zenoh in it): the "one core busy".
            busy_loop = "import os; os.sched_setaffinity(0, {0})\nwhile True: pass"
            hog = subprocess.Popen([sys.executable, "-c", busy_loop])
        try:
            for variant in VARIANTS:
                results[(load, variant)] = run(variant, args.seconds)
        finally:
            if hog is not None:
                hog.kill()
                hog.wait()
    print(
        f"IK loop at {RATE_HZ:.0f} Hz, Astro, {args.seconds:.0f} s per row, {os.cpu_count()} "
        f"cores, load {os.getloadavg()[0]:.1f} at the end"
    )
    head = "step p50 / p99 / p99.9 [ms]  late p99 [ms]  deadline misses (periods skipped)"
    print(f"{'load':14s} {'measures':18s} {head}")
    for (load, variant), r in results.items():
        refused = [m for m, o in r["outcome"].items() if str(o).startswith("refused")]  # type: ignore[union-attr]
        note = f"  refused: {', '.join(refused)}" if refused else ""
        print(
            f"{load:14s} {variant:18s} {r['p50']:6.3f} / {r['p99']:6.3f} / {r['p999']:6.3f}"
            f"        {r['late_p99']:6.3f}        {r['misses']:4d} / {r['periods']} "
            f"({r['skipped']}){note}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
