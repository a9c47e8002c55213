"""One commander per key: the lease and the sequence rules of the shared subscription path.

Everything runs on simulated time: the test hands each payload to ``Inbox.receive`` with its
arrival time, so the lease expiry is exact whatever the machine is doing.
"""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from astro_teleop.common.messages import DropCounter, Header, JointCommand, encode
from astro_teleop.common.runtime import MAX_SEQ_JUMP, Inbox

MS = 1_000_000  # [ns]
EXPIRY_NS = 100 * MS  # the bridge's watchdog
IK, IK_RESTARTED, EVIL = ("ik/0", 11), ("ik/0", 12), ("evil/0", 13)


def command(run: tuple[str, int], seq: int, q: float = 0.0) -> bytes:
    source, run_id = run
    return encode(
        JointCommand(
            header=Header(seq=seq, stamp_ns=1, origin_ns=1, source=source, run_id=run_id),
            names=["a"],
            position_rad=[q],
            velocity_rad_s=[0.0],
        )
    )


def inbox() -> tuple[Inbox[JointCommand], DropCounter]:
    drops = DropCounter()
    return Inbox(JointCommand, drops, lease_expiry_ns=EXPIRY_NS), drops


def test_the_first_run_holds_the_lease_and_others_are_refused_and_counted() -> None:
    box, drops = inbox()
    assert box.receive(command(IK, 0), 0) is not None
    assert box.receive(command(EVIL, 0, q=1.0), 1 * MS) is None
    assert box.receive(command(EVIL, 1, q=1.0), 2 * MS) is None
    rec = box.receive(command(IK, 1), 4 * MS)
    assert rec is not None and box.latest() is rec
    assert drops.counts == {"not_holder": 2}
    assert box.lease.holder == IK and box.lease.refused == EVIL
    assert box.lease.describe() == "ik/0 run 11 (refused evil/0 run 13)"
    assert box.counters() == {"second_publisher_joint_command": 1}


def test_a_restart_takes_over_only_once_the_old_run_has_gone_quiet() -> None:
    box, drops = inbox()
    for k in range(10):
        box.receive(command(IK, k), k * 4 * MS)  # last at 36 ms
    # A second live instance under the same name is refused while the first one publishes.
    assert box.receive(command(IK_RESTARTED, 0), 40 * MS) is None
    assert box.receive(command(IK, 10), 44 * MS) is not None
    assert box.receive(command(IK_RESTARTED, 1), 44 * MS + EXPIRY_NS) is None  # exactly at expiry
    # The old run stopped at 44 ms: after the expiry its successor takes the lease...
    assert box.receive(command(IK_RESTARTED, 2), 45 * MS + EXPIRY_NS) is not None
    assert box.lease.holder == IK_RESTARTED and box.lease.takeovers == 1
    # ...and the old run, were it to come back, is now the one refused.
    assert box.receive(command(IK, 11), 46 * MS + EXPIRY_NS) is None
    assert drops.counts["not_holder"] == 3


def test_a_forward_jump_of_the_sequence_is_refused_not_adopted() -> None:
    box, drops = inbox()
    box.receive(command(IK, 0), 0)
    for jump in (10**6, 2**62):  # forged with the holder's own source and run
        assert box.receive(command(IK, jump, q=2.0), 1 * MS) is None
    rec = box.receive(command(IK, 1), 4 * MS)
    assert rec is not None and rec.msg.position_rad == [0.0], "the holder was locked out"
    assert drops.counts == {"seq_jump": 2}
    assert box.receive(command(IK, 1 + MAX_SEQ_JUMP), 8 * MS) is not None  # within the bound


@settings(max_examples=200, deadline=None)
@given(
    burst=st.lists(
        st.tuples(
            st.sampled_from([EVIL, IK_RESTARTED, ("ik/1", 11), ("gateway/0", 11), IK]),
            st.integers(min_value=0, max_value=2**63 - 1),
        ),
        max_size=30,
    )
)
def test_no_burst_from_a_non_holder_changes_the_holders_next_command(
    burst: list[tuple[tuple[str, int], int]],
) -> None:
    """Forged messages from any other run, and holder-run messages whose seq jumps beyond the
    bound or goes back, leave the holder's next command accepted as sent. (A forgery with the
    holder's run and a seq just ahead of it is indistinguishable from the holder at this layer:
    that is for transport authentication.)"""
    box, _ = inbox()
    box.receive(command(IK, 100), 0)
    for i, (run, seq) in enumerate(burst):
        if run == IK and 100 < seq <= 100 + MAX_SEQ_JUMP:
            continue  # see the docstring
        box.receive(command(run, seq, q=3.0), (i + 1) * 1000)
    rec = box.receive(command(IK, 101, q=0.5), 4 * MS)
    assert rec is not None and rec.msg.position_rad == [0.5]
    assert box.lease.holder == IK


def test_without_a_lease_a_restart_is_accepted_at_once() -> None:
    drops = DropCounter()
    box: Inbox[JointCommand] = Inbox(JointCommand, drops)
    box.receive(command(IK, 5), 0)
    assert box.receive(command(IK_RESTARTED, 0), 1 * MS) is not None
    assert box.source_restarts == 1 and box.lease is None


def test_a_stalled_holder_whose_process_lives_keeps_the_lease() -> None:
    alive = {"ik": True}
    drops = DropCounter()
    box: Inbox[JointCommand] = Inbox(
        JointCommand,
        drops,
        lease_expiry_ns=EXPIRY_NS,
        holder_alive=lambda s: alive[s.split("/")[0]],
    )
    box.receive(command(IK, 0), 0)
    # The IK stalls for 10 expiries (a busy machine, SIGSTOP): its token is still there.
    assert box.receive(command(IK_RESTARTED, 0, q=1.0), 10 * EXPIRY_NS) is None
    assert box.receive(command(IK, 1), 10 * EXPIRY_NS + MS) is not None, "the holder resumes"
    alive["ik"] = False  # the process died: its token vanished
    assert box.receive(command(IK_RESTARTED, 1), 12 * EXPIRY_NS) is not None
    assert box.lease.holder == IK_RESTARTED
