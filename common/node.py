"""One service's presence on a robot's keys: the one subscription and publication path.

Every service (gateway, IK server, bridge, preview) goes through a :class:`ServiceNode`:

- ``subscribe(key, inbox)``: samples reach an :class:`~astro_teleop.common.runtime.Inbox`, which
  applies the rules every consumer needs before a message is used: size (``decode`` refuses
  payloads over ``MAX_MESSAGE_BYTES`` before parsing; Zenoh's transport caps them before that),
  schema, the consumer's own checks (limits, stamps), per-run ordering and bounded sequence
  jumps, one publisher per exclusive key, and the lease of one commander per key. Every
  rejection is counted by reason. ``newest_only`` subscriptions (a consumer that reads a fast
  key now and then) leave every sample but the newest in Zenoh, unread.
- ``publisher(key)``: encoded messages, dropped rather than queued under congestion.
- the service's liveliness token (``announce()``, once it is ready to serve), and a
  :class:`~astro_teleop.common.runtime.LivelinessWatch` of every service's token, which leases
  use to keep a stalled but living holder.
- ``diagnostics_due()``: the diagnostics timer; ``leases()``: who holds each leased key.
- with mutual TLS (``tls``), the router's grant for the service's role, asked at once
  (:func:`~astro_teleop.common.access.require_access`): a certificate the router admits as
  nothing stops the service with the reason; a publisher on a key the role may not put is an
  error, or, declared ``optional``, counts its refused puts (``acl_refused_put_<key>``).

Leaving the ``with`` block undeclares everything, the token first (so a successor's lease
starts as soon as possible), whatever the exit. A fifth service gets all of this by using it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import zenoh

from astro_teleop.common.access import SERVICE_ROLE, AccessGrant, require_access
from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import SequenceCounter
from astro_teleop.common.runtime import Inbox, LivelinessWatch, Publisher
from astro_teleop.common.startup import StartupError
from astro_teleop.common.tls import ZenohTls, check_certificate

I = TypeVar("I", bound=Inbox)  # noqa: E741


@dataclass
class Output:
    """A publisher and the sequence of headers of the messages it sends."""

    pub: Publisher
    seq: SequenceCounter


class ServiceNode:
    """Subscriptions, publishers, liveliness and the diagnostics timer of one service.

    Args:
        session: an open Zenoh session (the caller owns it).
        keys: the robot's keys.
        service: this service's name (``ik``, ``bridge``...): its token and diagnostics key.
        diagnostics_rate_hz: rate of :meth:`diagnostics_due` [Hz].
        on_liveliness: called with every liveliness sample as well (the preview's status).
        alive: the watch to fill (the one the service's leases were given), or a new one.
        tls: the session's mutual-TLS certificate (``config.zenoh.tls``): when enabled, the
            router is asked what the service's role may do before anything is declared.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        service: str,
        diagnostics_rate_hz: float,
        on_liveliness: Callable[[zenoh.Sample], None] | None = None,
        alive: LivelinessWatch | None = None,
        tls: ZenohTls | None = None,
    ) -> None:
        self.session = session
        self.grant: AccessGrant | None = None
        if tls is not None and tls.enabled:
            role = SERVICE_ROLE[service]
            self.grant = require_access(session, keys, role, check_certificate(tls))
        self.keys = keys
        self.service = service
        self.alive = alive if alive is not None else LivelinessWatch()
        self._on_liveliness = on_liveliness
        self._period_s = 1.0 / diagnostics_rate_hz
        self._next_diag_s = time.perf_counter()
        self._inboxes: dict[str, Inbox[Any]] = {}
        self._declared: list[Any] = []  # subscribers and publishers, in declaration order
        self._publishers: list[Publisher] = []
        self._token: Any = None
        self.diagnostics = self.publisher(keys.diagnostics(service), express=False)
        self._declared.append(
            session.liveliness().declare_subscriber(keys.all_alive, self._liveliness, history=True)
        )

    def _liveliness(self, sample: zenoh.Sample) -> None:
        self.alive.on_sample(sample)
        if self._on_liveliness is not None:
            self._on_liveliness(sample)

    def subscribe(self, key: str, inbox: I, newest_only: bool = False) -> I:
        """Deliver ``key``'s samples to ``inbox`` (its rules apply); returns the inbox.

        ``newest_only``: Zenoh keeps just the newest sample (a ring of one) and ``inbox``
        takes it when :meth:`~astro_teleop.common.runtime.Inbox.latest` is called, so a
        consumer that reads a 500 Hz key a few times a second runs no Python for the samples
        it never reads (those are not counted, drops included; its ``event`` never fires)."""
        if newest_only:
            sub = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(1))
            inbox.pull_from(sub)
        else:
            sub = self.session.declare_subscriber(key, inbox.on_sample)
        self._declared.append(sub)
        self._inboxes[key.removeprefix(f"{self.keys.root}/")] = inbox
        return inbox

    def publisher(self, key: str, express: bool = True, optional: bool = False) -> Publisher:
        """A publisher on ``key``. With TLS, a key the role may not put raises
        :class:`StartupError`, unless ``optional``: its puts are then counted, not sent."""
        grant = self.grant
        allowed = grant is None or grant.may_put(self.keys, key)
        if grant is not None and not allowed and not optional:
            raise StartupError(
                f"role {grant.role!r} may not put {key} (the router's access control; "
                f"its puts: {', '.join(grant.puts)})"
            )
        pub = Publisher(self.session, key, express=express, allowed=allowed)
        self._declared.append(pub)
        self._publishers.append(pub)
        return pub

    def announce(self) -> None:
        """Declare this service's liveliness token: it is up and serving."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(self.keys.alive(self.service))

    def diagnostics_due(self) -> bool:
        """True once per diagnostics period (never more often, never a burst after a stall)."""
        now = time.perf_counter()
        if now < self._next_diag_s:
            return False
        self._next_diag_s = max(self._next_diag_s + self._period_s, now)
        return True

    def leases(self) -> dict[str, str]:
        """Who holds each leased key this service consumes (``"trackers"`` -> holder)."""
        return {k: i.lease_status() for k, i in self._inboxes.items() if i.lease is not None}

    def counters(self) -> dict[str, int]:
        """The subscription path's own counters (publishers seen on exclusive keys)."""
        out: dict[str, int] = {}
        for inbox in self._inboxes.values():
            out |= inbox.counters()
        for pub in self._publishers:
            if pub.refused:
                name = pub.key.removeprefix(f"{self.keys.root}/").replace("/", "_")
                out[f"acl_refused_put_{name}"] = pub.refused
        return out

    def close(self) -> None:
        """Undeclare the token, then every subscriber and publisher (newest first)."""
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        while self._declared:
            self._declared.pop().undeclare()

    def __enter__(self) -> ServiceNode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
