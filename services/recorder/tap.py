"""The recorder's subscription: an :class:`~astro_teleop.common.runtime.Inbox` that keeps
everything.

A consumer's Inbox drops what it must not use (malformed, out of order, not the lease holder);
a recorder must keep exactly those too, as they came. ``RawTap`` goes through
:class:`~astro_teleop.common.node.ServiceNode` like every subscription, but its ``on_sample``
only copies the payload, stamps the receive time and queues it for the writer thread: no
decoding on Zenoh's thread, no lease, no ordering rule.
"""

from __future__ import annotations

import zenoh

from astro_teleop.common.messages import DropCounter, now_ns
from astro_teleop.common.runtime import Inbox
from astro_teleop.services.recorder.writer import Item, RecordingWriter


class RawTap(Inbox[bytes]):
    """Every sample of a key expression to the writer's queue, untouched."""

    def __init__(self, writer: RecordingWriter) -> None:
        super().__init__(bytes, DropCounter())
        self._writer = writer

    def on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh subscriber callback: never blocks (a full queue drops and counts)."""
        t_ns = now_ns()
        self._writer.submit(Item(str(sample.key_expr), t_ns, sample.payload.to_bytes()))
