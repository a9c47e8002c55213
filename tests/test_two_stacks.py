"""Two whole stacks on one host, same robot id, different ports: they never exchange a message.

Each ``up`` hosts its own router; every service connects only where it is told. The test
watches both routers for 8 s and records every publisher run (``source`` + ``run_id``) it
sees on any key: the two sets must be disjoint, each stack's bridge must follow its own IK
only, and no service may report a second publisher of a single-publisher key.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

from netutil import free_port, peer_config
from stackutil import CLI, interrupt_and_wait, spawn

from astro_teleop.common.keys import SERVICES, Keys
from astro_teleop.common.messages import Diagnostics, MessageError, decode
from astro_teleop.common.runtime import SECOND_PUBLISHER
from astro_teleop.common.zenoh_session import open_session

RUN_S = 8.0


@dataclass
class Watch:
    """Every publisher run seen per key on one stack's router, and its services' diagnostics."""

    runs: dict[str, set[tuple[str, int]]] = field(default_factory=dict)
    diagnostics: dict[str, Diagnostics] = field(default_factory=dict)
    alive: set[str] = field(default_factory=set)
    undecodable: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)
    all_up: threading.Event = field(default_factory=threading.Event)

    def on_sample(self, sample) -> None:  # type: ignore[no-untyped-def]
        key = str(sample.key_expr)
        try:
            msg = decode(sample.payload.to_bytes())
        except MessageError:
            with self.lock:
                self.undecodable += 1
            return
        with self.lock:
            self.runs.setdefault(key, set()).add((msg.header.source, msg.header.run_id))
            if isinstance(msg, Diagnostics):
                self.diagnostics[msg.service] = msg

    def on_alive(self, sample) -> None:  # type: ignore[no-untyped-def]
        with self.lock:
            self.alive.add(str(sample.key_expr).rsplit("/", 1)[-1])
            if set(SERVICES) <= self.alive:
                self.all_up.set()

    def all_runs(self) -> set[tuple[str, int]]:
        with self.lock:
            return set().union(*self.runs.values())


def test_two_stacks_on_one_host_never_exchange_a_message() -> None:
    keys = Keys()  # the same robot id and prefix for both
    # Stack A exactly as the README starts it (default ports 7447 and 8080), stack B beside it:
    # a router that connected to the default endpoint would merge B into A.
    ports = [(7447, 8080), (free_port(), free_port())]
    procs = [
        spawn([*CLI, "up"]),
        spawn([*CLI, "up", "--port", str(ports[1][0]), "--preview-port", str(ports[1][1])]),
    ]
    watches = [Watch(), Watch()]
    try:
        sessions = [open_session(peer_config(f"tcp/127.0.0.1:{router}")) for router, _ in ports]
        subs = []
        try:
            for session, watch in zip(sessions, watches, strict=True):
                subs.append(session.declare_subscriber(f"{keys.root}/**", watch.on_sample))
                subs.append(
                    session.liveliness().declare_subscriber(
                        keys.all_alive, watch.on_alive, history=True
                    )
                )
            for watch in watches:
                assert watch.all_up.wait(90.0), f"a stack did not come up: {watch.alive}"
            threading.Event().wait(RUN_S)  # both run side by side
        finally:
            for sub in subs:
                sub.undeclare()
            for session in sessions:
                session.close()
    finally:
        outs = [interrupt_and_wait(p, 10.0)[1] for p in procs]
    a, b = (w.all_runs() for w in watches)
    print(f"\nstack A: {len(a)} publisher runs, stack B: {len(b)}; shared: {len(a & b)}")
    assert a and b
    assert not a & b, f"messages crossed between the stacks: {sorted(a & b)}"
    for watch, out in zip(watches, outs, strict=True):
        with watch.lock:
            runs = {k.removeprefix(keys.root + "/"): r for k, r in watch.runs.items()}
            diags = dict(watch.diagnostics)
        # One publisher run per single-publisher key: the stack's own service.
        for key in ("joint_state", "joint_command", "grasp_command", "ik/preview"):
            assert len(runs.get(key, ())) == 1, (key, runs.get(key), out[-2000:])
        assert set(diags) == set(SERVICES)
        second = {
            f"{name}.{counter}": n
            for name, d in diags.items()
            for counter, n in d.counters.items()
            if counter.startswith(SECOND_PUBLISHER) and n
        }
        assert not second, second
        assert watch.undecodable == 0
        # The bridge followed this stack's IK, and nothing else.
        assert diags["bridge"].counters["commands_received"] > 0
