"""The operator's episode marks in a recording: events from ``OperatorState.episode``.

The gateway numbers the learning episodes the operator marks (the ``episode`` action of
``layouts.toml``) and every tracker frame carries the number of the one in progress (0: none).
Each change of that value within one gateway run ``(header.source, header.run_id)`` is an
event: ``N -> 0`` ends episode N, ``0 -> N`` starts it, ``N -> M`` does both. The first frame
of a run that is already in an episode starts it too, flagged ``observed = False`` (the press
happened before the recording, or before a rotated file). Runs are followed separately, so a
restarted gateway (numbering again from 1) or a second publisher never cuts another run's
episodes.

One :class:`EpisodeMarker` serves the recorder (it writes each event to the ``/astro_teleop/
episodes`` channel and the Foxglove log as frames arrive) and ``astro-teleop export`` (it cuts
the recording where the events are), so both see the same episodes. Only frames that decode
strictly count: the recorder decodes a frame only when its raw ``episode`` differs from its
run's current value (a boundary candidate, rare), the export decodes every frame.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

EVENTS_TOPIC = "/astro_teleop/episodes"
EVENT_SCHEMA_NAME = "astro_teleop.EpisodeEvent"
EVENT_SCHEMA = {
    "title": EVENT_SCHEMA_NAME,
    "description": "The operator started or ended a learning episode (OperatorState.episode)",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
            "required": ["sec", "nsec"],
        },
        "event": {"type": "string", "enum": ["start", "end"]},
        "episode": {"type": "integer", "minimum": 1},
        "source": {"type": "string"},
        "run_id": {"type": "integer"},
        "seq": {"type": "integer"},
        "observed": {"type": "boolean"},
    },
    "required": ["timestamp", "event", "episode", "source", "run_id", "seq", "observed"],
    "additionalProperties": False,
}


@dataclass(frozen=True)
class EpisodeEvent:
    """One start or end of an episode.

    Attributes:
        t_ns: receive (log) time of the tracker frame that showed the change [ns].
        event: ``start`` or ``end``.
        episode: the episode's number (>= 1).
        source / run_id: the gateway run whose frames carry it.
        seq: that frame's ``header.seq``.
        observed: the change itself was recorded (False: a run's first recorded frame was
            already in the episode).
    """

    t_ns: int
    event: Literal["start", "end"]
    episode: int
    source: str
    run_id: int
    seq: int
    observed: bool = True

    def to_json(self) -> dict[str, Any]:
        """The message of the events channel (:data:`EVENT_SCHEMA`)."""
        return {
            "timestamp": {"sec": self.t_ns // 1_000_000_000, "nsec": self.t_ns % 1_000_000_000},
            "event": self.event,
            "episode": self.episode,
            "source": self.source,
            "run_id": self.run_id,
            "seq": self.seq,
            "observed": self.observed,
        }

    def text(self) -> str:
        """The Foxglove log line."""
        late = "" if self.observed else " (already in progress)"
        return f"episode {self.episode} {self.event}{late}: {self.source} run {self.run_id}"


@dataclass(frozen=True)
class Episode:
    """A marked episode, from its start to its end (the frame that ended it).

    Attributes:
        episode: its number; source / run_id: the gateway run.
        start_ns / end_ns: receive times of the frames that started and ended it [ns]; an
            episode still in progress at the run's last recorded frame ends there.
        start_observed / end_observed: the operator's press was recorded (False: cut by the
            recording's start or end, or a run that stopped publishing).
    """

    episode: int
    source: str
    run_id: int
    start_ns: int
    end_ns: int
    start_observed: bool
    end_observed: bool


class EpisodeMarker:
    """Follows ``OperatorState.episode`` per gateway run; call :meth:`update` in log-time order."""

    def __init__(self) -> None:
        self.current: dict[tuple[str, int], int] = {}
        """The episode in progress of each run seen (0: none)."""
        self.last_ns: dict[tuple[str, int], int] = {}
        """Each run's last frame [ns]."""

    def changes(self, source: str, run_id: int, episode: Any) -> bool:
        """Would a frame with this raw ``episode`` value be a boundary (or a run's first)?"""
        return self.current.get((source, run_id)) != episode

    def update(
        self, t_ns: int, source: str, run_id: int, seq: int, episode: int
    ) -> list[EpisodeEvent]:
        """One decoded tracker frame: the events it makes (ends first)."""
        run = (source, run_id)
        self.last_ns[run] = t_ns
        was = self.current.get(run)
        if was == episode:
            return []
        self.current[run] = episode
        out = []
        if was:
            out.append(EpisodeEvent(t_ns, "end", was, source, run_id, seq))
        if episode:
            out.append(EpisodeEvent(t_ns, "start", episode, source, run_id, seq, was is not None))
        return out


def episodes_of(
    events: Iterable[EpisodeEvent], last_ns: dict[tuple[str, int], int]
) -> list[Episode]:
    """Pair starts with ends (per run); an episode with no end ends at its run's last frame.
    Sorted by start time."""
    open_: dict[tuple[str, int], EpisodeEvent] = {}
    out: list[Episode] = []
    for e in events:
        run = (e.source, e.run_id)
        if e.event == "start":
            open_[run] = e
            continue
        s = open_.pop(run, None)
        if s is not None and s.episode == e.episode:
            out.append(
                Episode(e.episode, e.source, e.run_id, s.t_ns, e.t_ns, s.observed, e.observed)
            )
    for run, s in open_.items():
        out.append(Episode(s.episode, s.source, s.run_id, s.t_ns, last_ns[run], s.observed, False))
    return sorted(out, key=lambda ep: (ep.start_ns, ep.source, ep.run_id))


def marked_episodes(frames: Iterable[tuple[int, Any]]) -> list[Episode]:
    """The episodes of decoded ``(log time [ns], TrackerFrame)`` pairs in log-time order."""
    marker = EpisodeMarker()
    events: list[EpisodeEvent] = []
    for t_ns, f in frames:
        h = f.header
        events += marker.update(t_ns, h.source, h.run_id, h.seq, f.operator.episode)
    return episodes_of(events, marker.last_ns)
