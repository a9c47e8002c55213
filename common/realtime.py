"""What a service with a control loop asks of Linux: CPU affinity, SCHED_FIFO, a frozen
garbage collector.

Each measure is opt-in per service (``[realtime]`` of the IK server, the robot bridge and the
tracker gateway) and applied once by the service's process entry (:func:`apply_realtime`),
from its main thread, after start-up (models, solvers, the driver) and before the Zenoh
session opens. It returns what each one did. A measure the system refuses is not an error: the
service runs without it, and the reason is logged once and kept in the outcome
(``refused: ...``), so an operator sees why a robot PC misses deadlines. Services run inside
another program (the tests) are left as that program scheduled them.

- ``cpu_affinity``: ``os.sched_setaffinity`` for the whole process (Zenoh's threads too): keep
  the loop off the cores that other work (the preview's rendering, a browser) uses.
- ``fifo_priority``: ``SCHED_FIFO`` for the main thread, which every thread created after it
  inherits: Zenoh's I/O threads and the callbacks that decode the loop's inputs, and the loop
  itself. They pre-empt every normal process when they wake, so a tracker frame is received,
  decoded and stepped without waiting for a core (a FIFO loop fed by normal-priority Zenoh
  threads would still wait behind the rest of the machine for its input). The threads block
  between messages and ticks, so they never starve the rest; a thread that does bulk work
  (the bridge's camera thread) goes back to normal scheduling itself. Needs root,
  ``CAP_SYS_NICE`` or an ``rtprio`` limit (``ulimit -r``); containers drop that capability
  unless given ``cap_add: [SYS_NICE]``.
- ``gc_freeze``: after start-up, ``gc.freeze()`` moves every object the start-up made (models,
  solvers, numpy arrays) into the permanent generation, so the collector's full passes in the
  loop no longer walk them.

``benchmarks/bench_realtime.py`` measures what each one buys for the IK loop alone, and
``benchmarks/bench_stack_latency.py --realtime`` for the whole stack.
"""

from __future__ import annotations

import gc
import logging
import os
from dataclasses import dataclass, field

from astro_teleop.common.config import ConfigError

log = logging.getLogger("astro_teleop.realtime")


@dataclass
class RealtimeConfig:
    """The ``[realtime]`` table of a service with a control loop.

    Attributes:
        cpu_affinity: CPUs the process may run on (``[]``: as started, usually all).
        fifo_priority: ``SCHED_FIFO`` priority of the service's threads, 1..99 (0: normal
            scheduling).
        gc_freeze: freeze the objects of the start-up out of the garbage collector's reach.
    """

    cpu_affinity: list[int] = field(default_factory=list)
    fifo_priority: int = 0
    gc_freeze: bool = True

    def __post_init__(self) -> None:
        if not 0 <= self.fifo_priority <= 99:
            raise ConfigError("fifo_priority", f"must be within 0..99, got {self.fifo_priority}")
        available = sorted(os.sched_getaffinity(0))
        for k, cpu in enumerate(self.cpu_affinity):
            if cpu not in available:
                raise ConfigError(
                    f"cpu_affinity[{k}]",
                    f"CPU {cpu} is not available here; valid choices: "
                    f"{', '.join(map(str, available))}",
                )


def apply_realtime(cfg: RealtimeConfig, loop_name: str) -> dict[str, str]:
    """Apply ``cfg`` to the calling thread and the threads it starts afterwards (the process,
    for affinity); returns each measure's outcome (``on``, ``off`` or ``refused: <reason>``),
    logging what was refused."""
    out = {"cpu_affinity": "off", "sched_fifo": "off", "gc_freeze": "off"}
    if cfg.cpu_affinity:
        try:
            os.sched_setaffinity(0, set(cfg.cpu_affinity))
            out["cpu_affinity"] = f"on: CPUs {sorted(os.sched_getaffinity(0))}"
        except OSError as exc:
            out["cpu_affinity"] = f"refused: {exc.strerror}"
    if cfg.fifo_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.fifo_priority))
            out["sched_fifo"] = f"on: priority {cfg.fifo_priority}"
        except OSError as exc:
            out["sched_fifo"] = (
                f"refused: {exc.strerror} (needs root, CAP_SYS_NICE or an rtprio limit; "
                "in a container cap_add: [SYS_NICE])"
            )
    if cfg.gc_freeze:
        gc.collect()
        gc.freeze()
        out["gc_freeze"] = f"on: {gc.get_freeze_count()} objects frozen"
    for measure, outcome in out.items():
        if outcome.startswith("refused"):
            log.warning("%s: %s %s; running without it", loop_name, measure, outcome)
        elif outcome != "off":
            log.info("%s: %s %s", loop_name, measure, outcome)
    return out
