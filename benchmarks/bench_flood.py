"""The legit operator's latency while an outside client floods every key with garbage.

Starts the stack as ``astro-teleop up`` does (the scripted operator driving), then alternates
``--rounds`` quiet windows and flooded windows of ``--seconds`` each (interleaved, so a shared
machine's changing load weighs on both alike), and prints both side by side. The flooder is
an outside client (Zenoh's default config, peer mode: it links directly to every service, in
its own process) that puts ``--rate-hz`` garbage messages per second **in total**,
spread evenly over every key of the robot (``trackers``, ``joint_state``, ``joint_command``,
``grasp_command``, ``ik/preview`` and the four ``diagnostics``): random bytes, random msgpack,
and msgpack maps with the key's type tag and schema but wrong fields (``--per-key`` makes the
rate per key instead).

Figures, per window:

- ``sensed -> command sent``: for each tracker frame, the first joint command computed from it
  (``source_seq``): ``command header.stamp_ns - header.origin_ns`` (the frame's sensing time),
  from the messages themselves, so the observer's own delay does not count.
- ``sensed -> robot applied``: ``end_to_end_latency_ms`` the bridge reports in its states.
- frames that produced no command (gaps in ``source_seq``), overall and in the worst second.
- each process's CPU share and the machine's load.

``--zenoh KEY=VALUE`` sets a ``[zenoh]`` option of every process (e.g.
``'ingress_max_rate_hz = {}'`` turns the per-link rate limits off) and ``--nice preview=10``
runs a service at a lower CPU priority, to compare remedies in one command.

    python benchmarks/bench_flood.py --seconds 10 --rounds 2 --rate-hz 10000
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import numpy as np
import zenoh
from bench_rss import PROCESSES, add_zenoh_override_argument, robot_keys, running_stack

from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import (
    SCHEMA_VERSION,
    Diagnostics,
    DropCounter,
    JointCommand,
    JointState,
    TrackerFrame,
)
from astro_teleop.common.pki import role_files
from astro_teleop.common.runtime import Inbox
from astro_teleop.common.tls import ZenohTls
from astro_teleop.common.zenoh_session import ZenohConfig, open_session

CLOCK_TICKS_HZ = os.sysconf("SC_CLK_TCK")
TYPE_OF_KEY = {
    "trackers": "trackers",
    "joint_state": "joint_state",
    "joint_command": "joint_command",
    "grasp_command": "grasp_command",
    "preview": "ik_preview",
    "diagnostics": "diagnostics",
}
BATCH_PERIOD_S = 0.005  # the flooder sends a batch every 5 ms [s]


# ---------------------------------------------------------------------------------- flooder
def garbage(key: str, n: int, rng: random.Random) -> list[bytes]:
    """``n`` garbage payloads for ``key``: a third each random bytes, random msgpack, and a
    msgpack map with the key's type tag and schema but wrong fields (8..200 B)."""
    tag = TYPE_OF_KEY.get(key.rsplit("/", 1)[-1], "trackers")
    out: list[bytes] = []
    for i in range(n):
        kind = i % 3
        if kind == 0:
            out.append(rng.randbytes(rng.randint(8, 200)))
        elif kind == 1:
            junk = [rng.random(), rng.randint(-(2**31), 2**31), "x" * rng.randint(0, 40)]
            out.append(msgpack.packb({str(rng.random()): junk, "seq": rng.randint(0, 9)}))
        else:
            body = {
                "type": tag,
                "schema": SCHEMA_VERSION,
                "header": {"seq": rng.randint(0, 2**40), "source": "x", "stamp_ns": "?"},
                "names": ["j"] * rng.randint(0, 20),
                "position_rad": [rng.random()] * rng.randint(0, 20),
            }
            out.append(msgpack.packb(body, use_bin_type=True))
    return out


def flooder_config(endpoint: str, certs: str = "") -> zenoh.Config:
    """An outside peer; with ``certs`` (a secure stack) a client presenting the ``preview``
    certificate: a certified but compromised process, since one without a certificate cannot
    even connect."""
    conf = zenoh.Config()
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if not certs:
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
        return conf
    files = role_files(Path(certs), "preview")
    tls = {
        "root_ca_certificate": str(files.ca),
        "enable_mtls": True,
        "connect_certificate": str(files.cert),
        "connect_private_key": str(files.key),
    }
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("transport/link/tls", json.dumps(tls))
    return conf


def run_flooder(
    endpoint: str, keys: list[str], rate_hz: float, seconds: float, certs: str = ""
) -> int:
    """Put ``rate_hz`` garbage messages per second in total, round robin over ``keys``, in
    batches every 5 ms (sleeping to absolute deadlines); print the achieved rate."""
    rng = random.Random(1)
    payloads = {k: garbage(k, 3000, rng) for k in keys}
    per_batch = max(1, round(rate_hz * BATCH_PERIOD_S))
    with zenoh.open(flooder_config(endpoint, certs)) as s:
        pubs = [(s.declare_publisher(k), payloads[k]) for k in keys]
        tick = threading.Event()
        tick.wait(1.0)  # let it link to every peer
        print("flooding", flush=True)
        t0 = time.monotonic()
        deadline = t0
        sent = 0
        i = 0
        while time.monotonic() - t0 < seconds:
            for _ in range(per_batch):
                pub, data = pubs[i % len(pubs)]
                pub.put(data[(i // len(pubs)) % len(data)])
                i += 1
            sent += per_batch
            deadline += BATCH_PERIOD_S
            delay = deadline - time.monotonic()
            if delay > 0:
                tick.wait(delay)
        elapsed = time.monotonic() - t0
    print(f"sent {sent} in {elapsed:.2f} s = {sent / elapsed:.0f} msg/s", flush=True)
    return 0


# ---------------------------------------------------------------------------------- observer
@dataclass
class Observed:
    """What the stack did, from a peer session of the project."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    commands: list[tuple[int, int, int, int]] = field(default_factory=list)
    """(stamp_ns, origin_ns, source_seq, seq) of every joint command received."""
    frames: dict[int, int] = field(default_factory=dict)
    """Tracker frame seq -> its stamp_ns (when the gateway sent it)."""
    applied: list[tuple[int, float]] = field(default_factory=list)
    """(stamp_ns, end_to_end_latency_ms) of every bridge state in mode following."""
    diags: dict[str, Diagnostics] = field(default_factory=dict)

    def on_command(self, rec) -> None:  # type: ignore[no-untyped-def]
        h = rec.msg.header
        with self.lock:
            self.commands.append((h.stamp_ns, h.origin_ns, rec.msg.source_seq, h.seq))

    def on_frame(self, rec) -> None:  # type: ignore[no-untyped-def]
        with self.lock:
            self.frames[rec.msg.header.seq] = rec.msg.header.stamp_ns

    def on_state(self, rec) -> None:  # type: ignore[no-untyped-def]
        m = rec.msg
        if m.mode == "following" and m.end_to_end_latency_ms >= 0:
            with self.lock:
                self.applied.append((m.header.stamp_ns, m.end_to_end_latency_ms))

    def on_diag(self, rec) -> None:  # type: ignore[no-untyped-def]
        with self.lock:
            self.diags[rec.msg.service] = rec.msg


@dataclass
class Span:
    """One measuring window: its wall-clock bounds, each process's CPU share, the load."""

    t0_ns: int
    t1_ns: int
    cpu_percent: dict[str, float]
    load_1min: float


@dataclass
class Figures:
    """The figures of all windows of one kind (quiet or flooded) together."""

    sensed_to_sent_ms: list[float] = field(default_factory=list)
    gateway_ms: list[float] = field(default_factory=list)  # sensed -> frame sent
    frame_to_command_ms: list[float] = field(default_factory=list)  # frame sent -> command sent
    sensed_to_applied_ms: list[float] = field(default_factory=list)
    frames: int = 0
    frames_without_command: int = 0
    worst_second_missing: float = 0.0  # share of frames with no command, worst 1 s [fraction]
    commands_missed_by_observer: int = 0
    cpu_percent: dict[str, list[float]] = field(default_factory=dict)
    loads: list[float] = field(default_factory=list)
    stages: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    """``service: stage`` -> (p50, p99) [ms] the service reported at each window's end."""

    def add(self, obs: Observed, span: Span) -> None:
        t0, t1 = span.t0_ns, span.t1_ns
        with obs.lock:
            for d in obs.diags.values():
                for lat in d.latencies:
                    key = f"{d.service}: {lat.stage}"
                    self.stages.setdefault(key, []).append((lat.p50_ms, lat.p99_ms))
            cmds = sorted((c for c in obs.commands if t0 <= c[0] < t1), key=lambda c: c[3])
            frames = dict(obs.frames)
            self.sensed_to_applied_ms += [lat for t, lat in obs.applied if t0 <= t < t1]
        first: dict[int, tuple[int, int]] = {}  # source_seq -> (stamp, origin), first command
        for stamp, origin, src, _ in cmds:
            if src >= 0 and src not in first:
                first[src] = (stamp, origin)
        for src, (stamp, origin) in first.items():
            self.sensed_to_sent_ms.append((stamp - origin) * 1e-6)
            if src in frames:
                self.gateway_ms.append((frames[src] - origin) * 1e-6)
                self.frame_to_command_ms.append((stamp - frames[src]) * 1e-6)
        seqs = [c[3] for c in cmds]
        if seqs:
            self.commands_missed_by_observer += seqs[-1] - seqs[0] + 1 - len(set(seqs))
        if first:
            srcs = sorted(first)
            n = srcs[-1] - srcs[0] + 1
            self.frames += n
            self.frames_without_command += n - len(srcs)
        per_s: dict[int, set[int]] = {}
        for src, (_, origin) in first.items():
            per_s.setdefault((origin - t0) // 1_000_000_000, set()).add(src)
        for got in per_s.values():
            span_n = max(got) - min(got) + 1
            self.worst_second_missing = max(self.worst_second_missing, 1 - len(got) / span_n)
        for name, pct in span.cpu_percent.items():
            self.cpu_percent.setdefault(name, []).append(pct)
        self.loads.append(span.load_1min)


def cpu_s(pid: int) -> float:
    """User + system CPU time of ``pid`` so far [s] (NaN once gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS_HZ
    except OSError:
        return float("nan")


def measure(pids: dict[str, int], seconds: float) -> Span:
    """Wait ``seconds``; the window's bounds and each process's CPU share over it [%]."""
    cpu0 = {n: cpu_s(p) for n, p in pids.items()}
    t0, t0_ns = time.monotonic(), time.time_ns()
    threading.Event().wait(seconds)
    dt = time.monotonic() - t0
    cpu = {n: 100.0 * (cpu_s(p) - cpu0[n]) / dt for n, p in pids.items()}
    return Span(t0_ns, time.time_ns(), cpu, os.getloadavg()[0])


def renice(pid: int, niceness: int) -> None:
    """Set the niceness of every thread of ``pid`` (Linux nice is per thread)."""
    for tid in os.listdir(f"/proc/{pid}/task"):
        os.setpriority(os.PRIO_PROCESS, int(tid), niceness)


def _stats(values: list[float]) -> str:
    if not values:
        return "n/a"
    a = np.asarray(values)
    return f"{np.percentile(a, 50):5.1f} / {np.percentile(a, 99):5.1f} / {a.max():5.1f}"


def _malformed(obs: Observed) -> dict[str, int]:
    """Each service's count of malformed messages dropped, from its latest diagnostics."""
    with obs.lock:
        diags = dict(obs.diags)
    return {s: sum(v for k, v in d.counters.items() if "malformed" in k) for s, d in diags.items()}


def print_side_by_side(quiet: Figures, flood: Figures, rate: str) -> None:
    w = 26
    print(f"{'':42s} {'quiet':>{w}s} {'flooded':>{w}s}")
    for label, attr in (
        ("sensed -> command sent   p50/p99/max [ms]", "sensed_to_sent_ms"),
        ("  sensed -> frame sent (gateway)", "gateway_ms"),
        ("  frame sent -> command sent (net + IK)", "frame_to_command_ms"),
        ("sensed -> robot applied  p50/p99/max [ms]", "sensed_to_applied_ms"),
    ):
        q, f = _stats(getattr(quiet, attr)), _stats(getattr(flood, attr))
        print(f"{label:42s} {q:>{w}s} {f:>{w}s}")

    def frames(fig: Figures) -> str:
        share = fig.frames_without_command / fig.frames if fig.frames else 0.0
        return f"{100 * share:.1f} % (worst 1 s {100 * fig.worst_second_missing:.0f} %)"

    print(f"{'frames with no command':42s} {frames(quiet):>{w}s} {frames(flood):>{w}s}")
    print(f"{'frames measured':42s} {len(quiet.sensed_to_sent_ms):>{w}d} ", end="")
    print(f"{len(flood.sensed_to_sent_ms):>{w}d}")
    print(
        f"{'commands the observer missed':42s} {quiet.commands_missed_by_observer:>{w}d} "
        f"{flood.commands_missed_by_observer:>{w}d}"
    )

    def loads(fig: Figures) -> str:
        return f"{np.mean(fig.loads):.1f} (max {max(fig.loads):.1f})" if fig.loads else "n/a"

    print(f"{'load (1 min) at window ends':42s} {loads(quiet):>{w}s} {loads(flood):>{w}s}")
    print("each service's own stage latency, p50 / p99 at window ends (mean of windows) [ms]:")

    def stage(fig: Figures, name: str) -> str:
        got = fig.stages.get(name)
        if not got:
            return "n/a"
        return f"{np.mean([p for p, _ in got]):5.1f} / {np.mean([p for _, p in got]):5.1f}"

    for name in sorted(set(quiet.stages) | set(flood.stages)):
        if name.startswith("preview"):
            continue
        print(f"{'  ' + name:42s} {stage(quiet, name):>{w}s} {stage(flood, name):>{w}s}")
    for name in (*PROCESSES, "flooder"):
        q, f = quiet.cpu_percent.get(name), flood.cpu_percent.get(name)
        qs = f"{np.mean(q):.0f} %" if q else "-"
        fs = f"{np.mean(f):.0f} %" if f else "-"
        print(f"{'CPU ' + name:42s} {qs:>{w}s} {fs:>{w}s}")


def start_flooder(
    endpoint: str, seconds: float, total_hz: float, certs: str = ""
) -> subprocess.Popen[str]:
    """The flooder process, once it floods (linked to every peer)."""
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--flooder",
        endpoint,
        "--seconds",
        str(seconds),
        "--rate-hz",
        str(total_hz),
        *(["--flooder-certs", certs] if certs else []),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline() if proc.stdout else ""
    if "flooding" not in line:
        raise RuntimeError(f"the flooder did not start: {line!r}")
    return proc


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="each window [s]")
    parser.add_argument("--rounds", type=int, default=2, help="quiet/flooded window pairs")
    parser.add_argument("--rate-hz", type=float, default=10_000.0, help="garbage [msg/s]")
    parser.add_argument("--per-key", action="store_true", help="--rate-hz per key, not total")
    parser.add_argument("--warmup-s", type=float, default=5.0, help="before measuring [s]")
    parser.add_argument(
        "--nice",
        action="append",
        default=[],
        metavar="SERVICE=N",
        help="run a service at this niceness (every thread), e.g. preview=10",
    )
    add_zenoh_override_argument(parser)
    parser.add_argument(
        "--secure",
        action="store_true",
        help="the stack over mutual TLS with access control (up --secure); the flooder then "
        "presents the preview's certificate",
    )
    parser.add_argument("--flooder", metavar="ENDPOINT", help=argparse.SUPPRESS)
    parser.add_argument("--flooder-certs", default="", help=argparse.SUPPRESS)
    args = parser.parse_args()
    keys = robot_keys(Keys())
    total_hz = args.rate_hz * (len(keys) if args.per_key else 1)
    if args.flooder:
        return run_flooder(args.flooder, keys, total_hz, args.seconds, args.flooder_certs)

    obs = Observed()
    drops = DropCounter()
    quiet, flood = Figures(), Figures()
    reports: list[str] = []
    certs_tmp = tempfile.TemporaryDirectory(prefix="astro-teleop-certs-")
    certs = Path(certs_tmp.name) / "certs" if args.secure else None
    with certs_tmp, running_stack(zenoh_overrides=args.zenoh, certs_dir=certs) as stack:
        for item in args.nice:
            name, _, value = item.partition("=")
            renice(stack.pids[name], int(value))
        if certs is not None:  # the observer reads as the recorder role may
            files = role_files(certs, "recorder")
            tls = ZenohTls(str(files.ca), str(files.cert), str(files.key))
            cfg = ZenohConfig(mode="client", connect=[stack.endpoint], tls=tls)
        else:
            cfg = ZenohConfig(mode="peer", connect=[stack.endpoint], listen=["tcp/127.0.0.1:0"])
        with open_session(cfg) as own:
            k = stack.keys
            inboxes = [
                (k.joint_command, Inbox(JointCommand, drops, on_message=obs.on_command)),
                (k.trackers, Inbox(TrackerFrame, drops, on_message=obs.on_frame)),
                (k.joint_state, Inbox(JointState, drops, on_message=obs.on_state)),
                (k.all_diagnostics, Inbox(Diagnostics, drops, on_message=obs.on_diag)),
            ]
            subs = [own.declare_subscriber(key, ib.on_sample) for key, ib in inboxes]
            tick = threading.Event()
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline and not obs.applied:
                tick.wait(0.2)
            tick.wait(args.warmup_s)
            for _ in range(args.rounds):
                quiet.add(obs, measure(stack.pids, args.seconds))
                flooder = start_flooder(
                    stack.endpoint, args.seconds + 1.0, total_hz, str(certs or "")
                )
                tick.wait(0.5)  # the flood reaches a steady state
                span = measure({**stack.pids, "flooder": flooder.pid}, args.seconds)
                reports.append(flooder.communicate(timeout=30)[0].strip())
                flood.add(obs, span)
                tick.wait(1.0)  # queues drain before the next quiet window
            malformed = _malformed(obs)
            for sub in subs:
                sub.undeclare()
        alive = stack.alive()
    rate = f"{args.rate_hz:.0f} msg/s {'per key' if args.per_key else 'in total'}"
    print(
        f"stack on loopback, {args.rounds} x {args.seconds:.0f} s quiet and flooded windows "
        f"(interleaved), {os.cpu_count()} cores"
        + (f"; [zenoh] {', '.join(args.zenoh)}" if args.zenoh else "")
        + (f"; nice {', '.join(args.nice)}" if args.nice else "")
        + ("; --secure (mTLS + access control)" if args.secure else "")
    )
    print(
        f"flood: {rate} over {len(keys)} keys from "
        + ("a client with the preview's certificate" if args.secure else "an outside peer")
        + "; flooder: "
        + "; ".join(r.removeprefix("sent ") for r in reports)
    )
    print_side_by_side(quiet, flood, rate)
    print(
        "malformed messages the services dropped: "
        + (", ".join(f"{s} {n}" for s, n in sorted(malformed.items())) or "none")
    )
    gone = [n for n, ok in alive.items() if not ok]
    print(f"processes still running after the flood: {'all' if not gone else 'not ' + str(gone)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
