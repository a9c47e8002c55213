"""Time for loops and paced sources: the wall clock in services, simulated time in tests.

Everything that paces itself (``RateLoop``, the scripted and replay tracker sources) reads the
time and waits through a :class:`Clock`. Services use :data:`WALL_CLOCK`; tests pass a
:class:`SteppedClock`, so what they check about timing (rates, schedules, catch-up after an
overrun) does not depend on how busy the machine is.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    """A monotonic time source that can wait."""

    def now_s(self) -> float:
        """Monotonic time [s] (arbitrary origin)."""
        ...

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        """Wait until ``event`` is set or ``timeout_s`` passed; True if the event is set."""
        ...


class WallClock:
    """Real time: ``time.perf_counter`` and ``Event.wait`` (never busy-waits)."""

    def now_s(self) -> float:
        return time.perf_counter()

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        return event.wait(max(0.0, timeout_s))


WALL_CLOCK = WallClock()


class SteppedClock:
    """Simulated time: a wait that is not cut short by its event advances time at once.

    ``overshoot_s`` adds to every wait, as a loaded machine's late wake-ups would; ``advance``
    moves time as if the caller had been busy (an overrun).
    """

    def __init__(self, start_s: float = 0.0, overshoot_s: float = 0.0) -> None:
        self.t_s = start_s
        self.overshoot_s = overshoot_s
        self.waits = 0

    def now_s(self) -> float:
        return self.t_s

    def advance(self, dt_s: float) -> None:
        self.t_s += dt_s

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        self.waits += 1
        if event.is_set():
            return True
        self.t_s += max(0.0, timeout_s) + self.overshoot_s
        return event.is_set()
