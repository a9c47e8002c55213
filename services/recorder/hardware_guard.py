"""May replayed commands reach this network's robot? Only when no bridge drives real hardware.

A bridge names its driver in its diagnostics status while it follows commands
(``following ik/0 run 123 (sim_astro)``); it does not while it holds. So, from the bridges'
diagnostics and the ``alive/bridge`` token:

- no bridge at all (no token, no diagnostics): allowed (nothing to drive; the watch goes on);
- every bridge heard names a driver in ``simulated_drivers``: allowed;
- a bridge names any other driver (``astro_hardware``, or one added later): refused;
- a bridge is there (token or diagnostics) but has not named its driver: refused, since it
  cannot be told from real hardware (``--allow-hardware`` overrides, for a simulator that is
  holding).

The watch keeps running during the replay: a hardware bridge that appears later stops the
commands at once.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Callable
from dataclasses import dataclass

from astro_teleop.common.messages import Diagnostics, now_ns
from astro_teleop.common.runtime import Received

DRIVER_IN_STATUS = re.compile(r"^following .*\((?P<driver>[A-Za-z0-9_\-]+)\)$")


def driver_of(status: str) -> str | None:
    """The driver a bridge's status names (only while it follows), or None."""
    m = DRIVER_IN_STATUS.match(status.strip())
    return m.group("driver") if m else None


@dataclass(frozen=True)
class Verdict:
    """Whether commands may be published, and why (one line)."""

    allowed: bool
    reason: str


def judge(drivers: dict[str, str | None], bridge_alive: bool, simulated: frozenset[str]) -> Verdict:
    """The rule of the module docstring, on what was heard.

    Args:
        drivers: bridge source (``bridge/0``) -> the driver its latest status named (None: it
            did not name one).
        bridge_alive: a bridge's liveliness token exists.
        simulated: driver names known to be simulators.
    """
    real = sorted(
        f"{src} ({d})" for src, d in drivers.items() if d is not None and d not in simulated
    )
    if real:
        return Verdict(False, f"a bridge drives real hardware: {', '.join(real)}")
    unknown = sorted(src for src, d in drivers.items() if d is None)
    if unknown:
        return Verdict(
            False,
            f"{', '.join(unknown)} does not name its driver (a bridge names it only while "
            "following): it cannot be told from real hardware",
        )
    if bridge_alive and not drivers:
        return Verdict(False, "a bridge is up but sent no diagnostics naming its driver")
    if not drivers:
        return Verdict(True, "no bridge on the network")
    return Verdict(True, f"bridges on simulators only: {', '.join(sorted(drivers))}")


class HardwareGuard:
    """Collects the bridges' diagnostics (an Inbox's ``on_message``) and judges them.

    A bridge run's driver, once named, is kept while that run holds (it cannot change within
    a run); a run silent for ``forget_after_s`` (stopped, restarted as a new run) is forgotten.

    Args:
        simulated: driver names known to be simulators.
        bridge_alive: ``LivelinessWatch.alive``: is there a ``bridge`` token?
        forget_after_s: see above [s].
    """

    def __init__(
        self,
        simulated: list[str],
        bridge_alive: Callable[[str], bool],
        forget_after_s: float = 3.0,
    ) -> None:
        self.simulated = frozenset(simulated)
        self._bridge_alive = bridge_alive
        self._forget_ns = int(forget_after_s * 1e9)
        self._lock = threading.Lock()
        self._runs: dict[tuple[str, int], tuple[str | None, int]] = {}

    def on_diagnostics(self, rec: Received[Diagnostics]) -> None:
        d = rec.msg
        if d.service != "bridge":
            return
        run = (d.header.source, d.header.run_id)
        with self._lock:
            known = self._runs.get(run, (None, 0))[0]
            self._runs[run] = (driver_of(d.status) or known, rec.received_ns)

    def verdict(self) -> Verdict:
        now = now_ns()
        with self._lock:
            for run, (_, t_ns) in list(self._runs.items()):
                if now - t_ns > self._forget_ns:
                    del self._runs[run]
            drivers = {f"{src} run {rid}": drv for (src, rid), (drv, _) in self._runs.items()}
        return judge(drivers, self._bridge_alive("bridge/"), self.simulated)
