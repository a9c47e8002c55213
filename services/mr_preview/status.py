"""The status panel's content: which services are up, their rates and latencies, the bridge
mode and the operator state, as Markdown (renderer-independent)."""

from __future__ import annotations

import threading

import zenoh

from astro_teleop.common.keys import SERVICES
from astro_teleop.common.messages import Diagnostics, IkPreview, JointState, OperatorState
from astro_teleop.common.runtime import SECOND_PUBLISHER, Received


class StatusBoard:
    """Collects liveliness and diagnostics of every service (Zenoh callback threads)."""

    def __init__(self, services: tuple[str, ...] = SERVICES) -> None:
        self._lock = threading.Lock()
        self.alive: dict[str, bool] = dict.fromkeys(services, False)
        self.diagnostics: dict[str, Received[Diagnostics]] = {}

    def on_liveliness(self, sample: zenoh.Sample) -> None:
        """Liveliness subscriber callback: a token appeared (PUT) or vanished (DELETE)."""
        service = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            self.alive[service] = sample.kind == zenoh.SampleKind.PUT

    def on_diagnostics(self, rec: Received[Diagnostics]) -> None:
        with self._lock:
            self.diagnostics[rec.msg.service] = rec

    def snapshot(self) -> tuple[dict[str, bool], dict[str, Received[Diagnostics]]]:
        with self._lock:
            return dict(self.alive), dict(self.diagnostics)

    def markdown(
        self,
        now_ns: int,
        joint_state: Received[JointState] | None,
        ik_preview: Received[IkPreview] | None,
        operator: OperatorState | None,
        stale_after_ms: float,
    ) -> str:
        """The panel text. ``operator`` overrides the IK preview's (virtual trackers on)."""
        alive, diags = self.snapshot()
        lines = ["| service | up | rate | status |", "|---|---|---|---|"]
        for name in sorted(set(alive) | set(diags)):
            d = diags.get(name)
            if d is not None and (now_ns - d.received_ns) * 1e-6 < 3000.0:
                rate, status = f"{d.msg.rate_hz:.0f} Hz", d.msg.status or "-"
            else:
                rate, status = "-", "-"
            up = "yes" if alive.get(name) else "**no**"
            lines.append(f"| {name} | {up} | {rate} | {status} |")
        lat = ["", "| stage | p50 ms | p99 ms |", "|---|---|---|"]
        for name in sorted(diags):
            for s in diags[name].msg.latencies:
                lat.append(f"| {name}: {s.stage} | {s.p50_ms:.2f} | {s.p99_ms:.2f} |")
        if len(lat) > 3:
            lines += lat
        lines += self._leases(diags)
        lines += self._warnings(diags)
        lines.append("")
        lines.append(f"**bridge mode:** {self._mode(now_ns, joint_state, stale_after_ms)}  ")
        ik_d = diags.get("ik")
        solve = [s for s in ik_d.msg.latencies if s.stage == "ik_solve"] if ik_d else []
        if solve:
            lines.append(
                f"**IK solve:** p50 {solve[0].p50_ms:.2f} ms, p99 {solve[0].p99_ms:.2f} ms  "
            )
        if operator is None and ik_preview is not None:
            operator = ik_preview.msg.operator
        lines += self._operator(operator)
        return "\n".join(lines)

    @staticmethod
    def _leases(diags: dict[str, Received[Diagnostics]]) -> list[str]:
        """Who commands what: the holder of each leased key, as each consumer reports it."""
        rows = [
            f"| {name}: `{key}` | {holder} |"
            for name in sorted(diags)
            for key, holder in sorted(diags[name].msg.leases.items())
        ]
        return ["", "| lease | held by |", "|---|---|", *rows] if rows else []

    @staticmethod
    def _warnings(diags: dict[str, Received[Diagnostics]]) -> list[str]:
        """A line per key that a service saw published by more than one process at once."""
        out = []
        for name in sorted(diags):
            for counter, n in sorted(diags[name].msg.counters.items()):
                if counter.startswith(SECOND_PUBLISHER) and n > 0:
                    key = counter.removeprefix(SECOND_PUBLISHER)
                    out.append(
                        f"**warning:** {name} sees {n + 1} publishers of `{key}`: another "
                        "process publishes on this robot's keys (two stacks merged?)  "
                    )
        return ["", *out] if out else []

    @staticmethod
    def _mode(now_ns: int, js: Received[JointState] | None, stale_after_ms: float) -> str:
        if js is None:
            return "no joint state"
        age_ms = (now_ns - js.received_ns) * 1e-6
        if age_ms > stale_after_ms:
            return f"{js.msg.mode} (stale, {age_ms / 1000:.1f} s)"
        return js.msg.mode

    @staticmethod
    def _operator(op: OperatorState | None) -> list[str]:
        if op is None:
            return ["**operator:** unknown"]
        sets = ", ".join(op.engaged_sets) or "none"
        out = [
            f"**operator:** {'enabled' if op.enabled else 'disabled'}, engaged: {sets}, "
            f"hand lock {'on' if op.hand_lock else 'off'}, "
            f"{'calibrated' if op.calibrated else 'not calibrated'}, "
            f"{f'episode {op.episode} recording' if op.episode else 'no episode'}  "
        ]
        for g in op.grasps:
            out.append(f"**{g.side} hand:** {g.grasp_type} {g.closure:.2f}  ")
        return out
