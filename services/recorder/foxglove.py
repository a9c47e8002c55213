"""Channels Foxglove shows without plugins: JSON messages with a JSON Schema.

Foxglove decodes JSON channels by itself (its Plot, Raw Messages and State Transitions panels
read any field), and shows ``foxglove.Log`` messages in its Log panel. From the raw messages
the recorder derives:

``/foxglove/joint_state``       positions [rad] and velocities [rad/s] by joint name, mode,
                                command and end-to-end latency [ms] (at most
                                ``joint_state_rate_hz``)
``/foxglove/joint_command``     commanded positions and velocities by joint name (same rate)
``/foxglove/latency/<service>`` each stage's p50/p99/max [ms] and the loop rate [Hz], from the
                                service's diagnostics
``/foxglove/log``               ``foxglove.Log``: bridge mode changes, lease holder changes,
                                services coming and going (liveliness), operator changes
                                (deadman, engaged joint sets, calibration, hand lock), gaps,
                                and episode starts and ends (written by the writer from
                                :mod:`.episodes`)

Each converter takes the decoded msgpack map (what the codec wrote) and returns
``(topic, schema name, JSON Schema, message)`` tuples; the writer thread serialises them.
"""

from __future__ import annotations

from typing import Any

TIME_SCHEMA = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
    "required": ["sec", "nsec"],
}
NUMBERS_BY_NAME = {"type": "object", "additionalProperties": {"type": "number"}}

JOINT_STATE_SCHEMA = {
    "title": "astro_teleop.foxglove.JointState",
    "type": "object",
    "properties": {
        "timestamp": TIME_SCHEMA,
        "mode": {"type": "string"},
        "position_rad": NUMBERS_BY_NAME,
        "velocity_rad_s": NUMBERS_BY_NAME,
        "command_latency_ms": {"type": "number"},
        "end_to_end_latency_ms": {"type": "number"},
    },
}
JOINT_COMMAND_SCHEMA = {
    "title": "astro_teleop.foxglove.JointCommand",
    "type": "object",
    "properties": {
        "timestamp": TIME_SCHEMA,
        "position_rad": NUMBERS_BY_NAME,
        "velocity_rad_s": NUMBERS_BY_NAME,
        "source_seq": {"type": "integer"},
    },
}
STAGE_SCHEMA = {
    "type": "object",
    "properties": {
        "p50_ms": {"type": "number"},
        "p99_ms": {"type": "number"},
        "max_ms": {"type": "number"},
        "count": {"type": "integer"},
    },
}
LATENCY_SCHEMA = {
    "title": "astro_teleop.foxglove.Latency",
    "type": "object",
    "properties": {
        "timestamp": TIME_SCHEMA,
        "service": {"type": "string"},
        "rate_hz": {"type": "number"},
        "stages": {"type": "object", "additionalProperties": STAGE_SCHEMA},
    },
}
LOG_SCHEMA = {
    "title": "foxglove.Log",
    "description": "A log message (Foxglove's well-known schema, JSON encoding)",
    "$comment": "Generated from foxglove.Log; level: 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL",
    "type": "object",
    "properties": {
        "timestamp": TIME_SCHEMA,
        "level": {"type": "integer", "minimum": 0, "maximum": 5},
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}
INFO, WARNING = 2, 3

Derived = tuple[str, str, dict[str, Any], dict[str, Any]]
"""(topic, schema name, JSON Schema, message)."""


def stamp(t_ns: int) -> dict[str, int]:
    """Foxglove's time: ``{"sec", "nsec"}``."""
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def log(t_ns: int, level: int, name: str, message: str) -> Derived:
    body = {"timestamp": stamp(t_ns), "level": level, "message": message, "name": name}
    return ("/foxglove/log", "foxglove.Log", LOG_SCHEMA, {**body, "file": "", "line": 0})


class FoxgloveDeriver:
    """Turns decoded messages into Foxglove channels; remembers what it needs to log changes.

    Args:
        joint_state_rate_hz: joint states and commands are derived at most this often [Hz].
    """

    def __init__(self, joint_state_rate_hz: float = 100.0) -> None:
        self._period_ns = int(1e9 / joint_state_rate_hz)
        self._next_ns: dict[str, int] = {}
        self._mode: str | None = None
        self._leases: dict[str, dict[str, str]] = {}
        self._operator: tuple[Any, ...] | None = None

    def _due(self, what: str, t_ns: int) -> bool:
        if t_ns < self._next_ns.get(what, 0):
            return False
        self._next_ns[what] = t_ns + self._period_ns
        return True

    def derive(self, msg_type: str, body: dict[str, Any], t_ns: int) -> list[Derived]:
        """The Foxglove messages of one recorded message (``t_ns``: its log time)."""
        handler = getattr(self, f"_{msg_type}", None)
        return handler(body, t_ns) if handler is not None else []

    def _joint_state(self, m: dict[str, Any], t_ns: int) -> list[Derived]:
        out: list[Derived] = []
        mode = m["mode"]
        if mode != self._mode:
            was = self._mode
            self._mode = mode
            text = f"bridge mode: {mode}" + (f" (was {was})" if was is not None else "")
            out.append(
                log(t_ns, INFO if mode in ("following", "holding") else WARNING, "bridge", text)
            )
        if self._due("joint_state", t_ns):
            names = m["names"]
            out.append(
                (
                    "/foxglove/joint_state",
                    JOINT_STATE_SCHEMA["title"],
                    JOINT_STATE_SCHEMA,
                    {
                        "timestamp": stamp(m["header"]["stamp_ns"]),
                        "mode": mode,
                        "position_rad": dict(zip(names, m["position_rad"], strict=False)),
                        "velocity_rad_s": dict(zip(names, m["velocity_rad_s"], strict=False)),
                        "command_latency_ms": m["command_latency_ms"],
                        "end_to_end_latency_ms": m["end_to_end_latency_ms"],
                    },
                )
            )
        return out

    def _joint_command(self, m: dict[str, Any], t_ns: int) -> list[Derived]:
        if not self._due("joint_command", t_ns):
            return []
        names = m["names"]
        return [
            (
                "/foxglove/joint_command",
                JOINT_COMMAND_SCHEMA["title"],
                JOINT_COMMAND_SCHEMA,
                {
                    "timestamp": stamp(m["header"]["stamp_ns"]),
                    "position_rad": dict(zip(names, m["position_rad"], strict=False)),
                    "velocity_rad_s": dict(zip(names, m["velocity_rad_s"], strict=False)),
                    "source_seq": m["source_seq"],
                },
            )
        ]

    def _diagnostics(self, m: dict[str, Any], t_ns: int) -> list[Derived]:
        service = str(m["service"])
        stages = {
            str(s["stage"]).replace("->", "_to_"): {
                k: s[k] for k in ("p50_ms", "p99_ms", "max_ms", "count")
            }
            for s in m["latencies"]
        }
        out: list[Derived] = [
            (
                f"/foxglove/latency/{service}",
                LATENCY_SCHEMA["title"],
                LATENCY_SCHEMA,
                {
                    "timestamp": stamp(m["header"]["stamp_ns"]),
                    "service": service,
                    "rate_hz": m["rate_hz"],
                    "stages": stages,
                },
            )
        ]
        leases = dict(m["leases"])
        before = self._leases.get(service)
        if leases != before:
            self._leases[service] = leases
            for key, holder in sorted(leases.items()):
                if before is None or before.get(key) != holder:
                    out.append(log(t_ns, INFO, service, f"lease {key}: {holder}"))
        return out

    def _trackers(self, m: dict[str, Any], t_ns: int) -> list[Derived]:
        op = m["operator"]
        state = (op["enabled"], tuple(op["engaged_sets"]), op["calibrated"], op["hand_lock"])
        if state == self._operator:
            return []
        self._operator = state
        enabled, sets, calibrated, hand_lock = state
        text = (
            f"operator: deadman {'held' if enabled else 'released'}, engaged "
            f"[{', '.join(sets)}], {'calibrated' if calibrated else 'not calibrated'}"
            f"{', hand lock' if hand_lock else ''}"
        )
        return [log(t_ns, INFO, "gateway", text)]

    @staticmethod
    def liveliness(key: str, alive: bool, t_ns: int) -> list[Derived]:
        service = key.rsplit("/", 1)[-1]
        return [
            log(
                t_ns,
                INFO if alive else WARNING,
                service,
                f"{service} {'is up' if alive else 'is gone'} ({key})",
            )
        ]

    @staticmethod
    def gap(topic: str, source: str, run_id: int, lost: int, t_ns: int) -> list[Derived]:
        return [
            log(
                t_ns,
                WARNING,
                "recorder",
                f"{lost} message(s) missing on {topic} from {source} run {run_id}",
            )
        ]
