"""What mutual TLS costs: plain TCP and mTLS side by side, in the same run.

Two measurements, each alternating plain and mTLS rounds so that load drifts hit both alike:

1. **One hop**, raw Zenoh: one-way latency of puts of a joint command's size (~730 B) at 250 Hz
   from one client session to another through a router, over ``tcp/`` and over ``tls/`` with
   mutual authentication and the access control of ``astro-teleop up --secure`` (the same
   topology both ways, so the difference is TLS + ACL). The default plain stack's topology,
   peer to peer, is printed too.
2. **The stack**: the router, bridge, IK server and scripted gateway as processes, linked three
   ways: plain TCP peers (the default: gateway -> IK directly), plain TCP clients of the
   router, and mutual-TLS clients with access control (``--secure``), observed for
   ``--seconds`` each: tracker sensed -> joint command sent (for each tracker frame, the first
   command computed from it: ``stamp_ns - origin_ns`` of its header). mTLS's own cost is the
   difference between the two client variants; the difference to the peers adds the detour
   through the router that the access control needs.

    python benchmarks/bench_tls.py --rounds 2 --seconds 15
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from bench_rss import stop_process_group
from bench_stack_latency import one_way_ms

from astro_teleop.common import pki
from astro_teleop.common.access import router_acl
from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import DropCounter, JointCommand, TrackerFrame
from astro_teleop.common.runtime import Inbox
from astro_teleop.common.tls import ZenohTls
from astro_teleop.common.zenoh_session import ZenohConfig, open_session
from astro_teleop.services.launcher import die_with_parent

CLI = [sys.executable, "-m", "astro_teleop.services.cli"]
HOP_KEY = "bench/tls"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _tls(certs: Path, role: str) -> ZenohTls:
    f = pki.role_files(certs, role)
    return ZenohTls(str(f.ca), str(f.cert), str(f.key))


def _pct(values: list[float]) -> str:
    if not values:
        return "n/a"
    a = np.asarray(values)
    return f"{np.percentile(a, 50):6.3f} / {np.percentile(a, 99):6.3f}"


def one_hop_ms(a_cfg: ZenohConfig, b_cfg: ZenohConfig, n: int, size: int) -> list[float]:
    """One-way latency of ``n`` puts of ``size`` bytes at 250 Hz from session a to b [ms]."""
    return one_way_ms(a_cfg, b_cfg, n, size, period_s=0.004, key=HOP_KEY)


def hop_round(certs: Path, n: int, size: int) -> dict[str, list[float]]:
    """One round of the three one-hop variants, each on its own router."""
    out: dict[str, list[float]] = {}
    port = _free_port()
    tcp = f"tcp/127.0.0.1:{port}"
    with open_session(ZenohConfig(mode="router", connect=[], listen=[tcp])):
        client = ZenohConfig(mode="client", connect=[tcp])
        out["plain tcp, client -> router -> client"] = one_hop_ms(client, client, n, size)
        peer = ZenohConfig(mode="peer", connect=[tcp], listen=["tcp/127.0.0.1:0"])
        out["plain tcp, peer -> peer (the plain stack)"] = one_hop_ms(peer, peer, n, size)
    tls = f"tls/127.0.0.1:{_free_port()}"
    # The bench key is granted like joint_command: the ik role puts, the bridge role reads.
    acl = router_acl(Keys(prefix="bench", robot="tls"), pki.allowed_common_names(certs))
    acl["rules"] += [  # type: ignore[operator]
        {
            "id": "hop",
            "permission": "allow",
            "flows": ["ingress", "egress"],
            "messages": ["put", "declare_subscriber"],
            "key_exprs": [HOP_KEY],
        }
    ]
    for policy in acl["policies"]:  # type: ignore[union-attr]
        policy["rules"].append("hop")
    router = ZenohConfig(mode="router", connect=[], listen=[tls], tls=_tls(certs, "router"))
    with open_session(router, access_control=acl):
        a = ZenohConfig(mode="client", connect=[tls], tls=_tls(certs, "ik"))
        b = ZenohConfig(mode="client", connect=[tls], tls=_tls(certs, "bridge"))
        out["mTLS + ACL, client -> router -> client"] = one_hop_ms(a, b, n, size)
    return out


STACK_VARIANTS = {
    "plain tcp, peers (the default stack)": "peer",
    "plain tcp, clients of the router": "client",
    "mTLS + ACL, clients of the router (--secure)": "secure",
}


def stack_round(certs: Path, variant: str, seconds: float) -> list[float]:
    """The router, bridge, IK and scripted gateway as processes, linked as ``variant`` says,
    for ``seconds``: tracker sensed -> command sent [ms], per tracker frame."""
    port = _free_port()
    if variant == "secure":
        endpoint = f"tls/127.0.0.1:{port}"
        router = ["router", "--certs", str(certs), "--listen", endpoint]
        links = ["--certs", str(certs), "--connect", endpoint]
        watch = ZenohConfig(mode="client", connect=[endpoint], tls=_tls(certs, "recorder"))
    else:
        endpoint = f"tcp/127.0.0.1:{port}"
        router = ["router", "--listen", endpoint]
        links = ["--mode", variant, "--connect", endpoint]
        if variant == "peer":
            links += ["--listen", "tcp/127.0.0.1:0"]
        watch = ZenohConfig(mode="client", connect=[endpoint])
    quiet = ["--log-level", "WARNING"]
    procs = [_spawn([*router, *quiet])]
    first: dict[int, float] = {}
    try:
        for line in procs[0].stdout:  # type: ignore[union-attr]
            if "router listening" in line:
                break
        procs += [_spawn([name, *links, *quiet]) for name in ("bridge", "ik", "gateway")]

        frames: set[int] = set()  # origin_ns of the operator's frames

        def on_command(rec) -> None:  # type: ignore[no-untyped-def]
            h = rec.msg.header
            if h.origin_ns in frames:  # computed from a tracker frame (not a hold)
                first.setdefault(h.origin_ns, (h.stamp_ns - h.origin_ns) * 1e-6)

        inbox = Inbox(JointCommand, DropCounter(), on_message=on_command)
        trackers = Inbox(
            TrackerFrame, DropCounter(), on_message=lambda r: frames.add(r.msg.header.origin_ns)
        )
        with open_session(watch) as s:
            subs = [
                s.declare_subscriber(Keys().trackers, trackers.on_sample),
                s.declare_subscriber(Keys().joint_command, inbox.on_sample),
            ]
            wait = threading.Event()
            deadline = time.monotonic() + 60.0
            while not first and time.monotonic() < deadline:
                wait.wait(0.2)
            wait.wait(2.0)  # settle
            first.clear()
            wait.wait(seconds)
            for sub in subs:
                sub.undeclare()
    finally:
        for p in reversed(procs):
            stop_process_group(p)
    return list(first.values())


def _spawn(args: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*CLI, *args],
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=die_with_parent,
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2, help="plain/mTLS rounds, alternated")
    parser.add_argument("--seconds", type=float, default=15.0, help="stack observation [s]")
    parser.add_argument("--hops", type=int, default=2000, help="puts per one-hop round")
    args = parser.parse_args()
    hops: dict[str, list[float]] = {}
    stack: dict[str, list[float]] = {name: [] for name in STACK_VARIANTS}
    with tempfile.TemporaryDirectory() as tmp:
        certs = Path(tmp) / "certs"
        pki.ensure_zenoh_certs(certs, pki.ROLES)
        for _ in range(args.rounds):
            for name, values in hop_round(certs, args.hops, 730).items():
                hops.setdefault(name, []).extend(values)
        for _ in range(args.rounds):
            for name, variant in STACK_VARIANTS.items():
                stack[name] += stack_round(certs, variant, args.seconds)
    print(
        f"mutual TLS vs plain TCP, {args.rounds} alternating rounds, {os.cpu_count()} cores, "
        f"load {os.getloadavg()[0]:.1f}"
    )
    print(f"{'one hop, raw Zenoh, 730 B at 250 Hz':46s} {'p50 / p99 [ms]':>17s}   n")
    for name, values in hops.items():
        print(f"  {name:44s} {_pct(values):>17s}   {len(values)}")
    plain, secure = (np.median(hops[k]) for k in hops if "client -> router" in k)
    print(f"  {'mTLS - plain, client via router, p50':44s} {secure - plain:+10.3f}")
    print(f"{'the stack: tracker sensed -> command sent':46s} {'p50 / p99 [ms]':>17s}   n")
    for name, values in stack.items():
        print(f"  {name:44s} {_pct(values):>17s}   {len(values)}")
    peer, client, secure = (float(np.median(v)) for v in stack.values())
    print(f"  {'mTLS - plain, clients of the router, p50':44s} {secure - client:+10.3f}")
    print(f"  {'mTLS clients - plain peers (the default), p50':44s} {secure - peer:+10.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
