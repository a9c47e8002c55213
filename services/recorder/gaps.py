"""What was lost on the way: per publisher run, received messages against header ``seq``.

Every publisher numbers its messages per run (``header.seq`` +1 from 0, a new ``run_id`` per
restart), so for each (key, source, run) the recorder knows how many it should have seen
between the first and the last it saw. A run first heard at ``seq`` 57 started before the
recorder (not a loss). A jump of ``k`` is ``k - 1`` missing messages, one gap; a ``seq`` not
greater than the last one is out of order (a duplicate or a late message).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace


@dataclass
class RunAccount:
    """Sequence accounting of one publisher run on one key.

    Attributes:
        first_seq / last_seq: first and highest ``seq`` seen.
        received: messages seen [count].
        missing: messages skipped by forward jumps [count].
        gaps: forward jumps (each one or more missing messages) [count].
        out_of_order: messages whose ``seq`` was not above the highest seen [count].
    """

    first_seq: int
    last_seq: int
    received: int = 1
    missing: int = 0
    gaps: int = 0
    out_of_order: int = 0

    def describe(self) -> str:
        return (
            f"received={self.received} first_seq={self.first_seq} last_seq={self.last_seq} "
            f"missing={self.missing} gaps={self.gaps} out_of_order={self.out_of_order}"
        )


RunKey = tuple[str, str, int]
"""(topic, header.source, header.run_id)."""


@dataclass
class GapCounter:
    """Accounts for every (topic, source, run) seen. Not thread-safe: the writer thread's."""

    runs: dict[RunKey, RunAccount] = field(default_factory=dict)
    missing_total: int = 0
    gaps_total: int = 0
    out_of_order_total: int = 0

    def seen(self, topic: str, source: str, run_id: int, seq: int) -> int:
        """Count one message; returns how many were missing just before it (0 usually)."""
        key = (topic, source, run_id)
        acc = self.runs.get(key)
        if acc is None:
            self.runs[key] = RunAccount(first_seq=seq, last_seq=seq)
            return 0
        acc.received += 1
        if seq <= acc.last_seq:
            acc.out_of_order += 1
            self.out_of_order_total += 1
            return 0
        lost = seq - acc.last_seq - 1
        acc.last_seq = seq
        if lost > 0:
            acc.missing += lost
            acc.gaps += 1
            self.missing_total += lost
            self.gaps_total += 1
        return lost

    def carry_over(self) -> GapCounter:
        """A counter for the next file: each run continues from its last ``seq`` (a gap across
        the file boundary is counted in the next file), with counts from zero."""
        out = GapCounter()
        for key, acc in self.runs.items():
            out.runs[key] = replace(
                acc, first_seq=acc.last_seq + 1, received=0, missing=0, gaps=0, out_of_order=0
            )
        return out

    def metadata(self) -> dict[str, str]:
        """MCAP metadata: one entry per run (``<topic> <source> run <id>``), and totals."""
        out = {
            "missing_total": str(self.missing_total),
            "gaps_total": str(self.gaps_total),
            "out_of_order_total": str(self.out_of_order_total),
        }
        for (topic, source, run_id), acc in sorted(self.runs.items()):
            if acc.received:
                out[f"{topic} {source} run {run_id}"] = acc.describe()
        return out
