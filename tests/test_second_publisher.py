"""A key only one process may publish: a second live publisher is told from a restart, counted.

The tracker's logic runs on a stepped clock (message times given by the test); the Inbox test
runs two real publishers against a real subscriber on loopback Zenoh.
"""

from __future__ import annotations

import threading

from netutil import loopback_router, peer_config

from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import DropCounter, JointState, SequenceCounter
from astro_teleop.common.runtime import (
    MAX_RUNS_KEPT,
    SECOND_PUBLISHER,
    Inbox,
    Publisher,
    PublisherTracker,
)
from astro_teleop.common.zenoh_session import open_session

MS = 1_000_000  # [ns]
A, B, C = ("bridge/0", 1), ("bridge/0", 2), ("bridge/1", 3)


def test_one_publisher_and_a_restart_are_not_flagged() -> None:
    tracker = PublisherTracker("joint_state")
    for i in range(100):
        tracker.seen(A, i * 2 * MS)
    # The old run stops; 5 ms later the restarted run takes over (within the window).
    for i in range(100):
        tracker.seen(B, 205 * MS + i * 2 * MS)
    assert tracker.extra == 0


def test_two_interleaved_publishers_are_flagged_once_each() -> None:
    tracker = PublisherTracker("joint_state")
    t = 0
    for _ in range(50):
        tracker.seen(A, t)
        tracker.seen(C, t + MS)
        t += 2 * MS
    assert tracker.extra == 1, "a second process on the key is one extra publisher"
    for _ in range(50):
        for run in (A, B, C):  # and a third one joins
            tracker.seen(run, t)
            t += MS
    assert tracker.extra == 2


def test_a_new_run_is_not_flagged_until_the_old_one_publishes_again() -> None:
    tracker = PublisherTracker("joint_command")
    tracker.seen(A, 0)
    tracker.seen(A, 4 * MS)
    tracker.seen(B, 5 * MS)  # a restart, or a second process: its first message cannot tell
    tracker.seen(B, 9 * MS)
    assert tracker.extra == 0
    tracker.seen(A, 10 * MS)  # the old run is still alive: two publishers
    assert tracker.extra == 1
    # Long after both stopped, a new single publisher adds nothing.
    for i in range(10):
        tracker.seen(C, 5_000 * MS + i * MS)
    assert tracker.extra == 1


def test_inbox_counts_a_second_publisher_over_zenoh() -> None:
    keys = Keys()
    inbox: Inbox[JointState] = Inbox(JointState, DropCounter(), exclusive=True)
    got = threading.Event()
    counter = f"{SECOND_PUBLISHER}joint_state"
    with (
        loopback_router() as (_, ep),
        open_session(peer_config(ep)) as a,
        open_session(peer_config(ep)) as b,
        open_session(peer_config(ep)) as sub_session,
    ):
        sub = sub_session.declare_subscriber(keys.joint_state, inbox.on_sample)
        pubs = [Publisher(a, keys.joint_state), Publisher(b, keys.joint_state)]
        seqs = [SequenceCounter("bridge/0"), SequenceCounter("bridge/0")]  # same name, 2 runs
        for _ in range(400):
            for pub, seq in zip(pubs, seqs, strict=True):
                pub.put(
                    JointState(
                        header=seq.next(), names=["a"], position_rad=[0.0], velocity_rad_s=[0.0]
                    )
                )
            if inbox.counters()[counter] >= 1:
                got.set()
                break
            got.wait(0.005)
        sub.undeclare()
    assert inbox.counters() == {counter: 1}
    assert Inbox(JointState, DropCounter()).counters() == {}, "only exclusive inboxes count"


def test_a_flood_of_made_up_runs_costs_bounded_memory() -> None:
    tracker = PublisherTracker("joint_state")
    for i in range(20_000):  # 20 000 runs in 20 ms
        tracker.seen(("evil/0", i), i * 1000)
    assert len(tracker._last_ns) <= MAX_RUNS_KEPT and len(tracker._first_ns) <= MAX_RUNS_KEPT
    assert len(tracker._flagged) <= MAX_RUNS_KEPT
