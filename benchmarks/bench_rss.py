"""Memory of every process of the stack while outside sessions send it huge messages.

Starts the stack as ``astro-teleop up`` does (its embedded Zenoh router plus the four services
as child processes, the scripted operator driving), records each process's resident memory
(``VmRSS`` of ``/proc/<pid>/status``), then opens ``--sessions`` attacker sessions one after the
other; each puts one ``--message-mb`` message on every key of the robot and closes. It waits
``--settle-s`` and prints the baseline, peak and final RSS of each process side by side, and
whether the stack still moves the robot afterwards.

The attacker uses Zenoh's default configuration (shared memory on, 1 GiB message cap), as an
outside client would, in peer mode (it links directly to every service, as peers do) or client
mode (everything through the router).

    python benchmarks/bench_rss.py --sessions 10 --message-mb 9
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import zenoh

from astro_teleop.common.keys import SERVICES, Keys
from astro_teleop.common.messages import SCHEMA_VERSION, DropCounter, JointState
from astro_teleop.common.runtime import Inbox
from astro_teleop.common.zenoh_session import ZenohConfig, open_session
from astro_teleop.services.launcher import die_with_parent

CLI = [sys.executable, "-m", "astro_teleop.services.cli"]
PROCESSES = ("router", *SERVICES)
"""Rows of the table: the ``up`` process hosts the router."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rss_mb(pid: int) -> float:
    """Resident set size of ``pid`` [MB] (``VmRSS``; NaN once the process is gone)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0  # kB -> MB (MiB)
    except OSError:
        pass
    return float("nan")


def _children(pid: int) -> list[int]:
    out: list[int] = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(c) for c in f.read().split()]
    except OSError:
        pass
    return out


def _service_of(pid: int) -> str | None:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            argv = f.read().decode().split("\0")
    except OSError:
        return None
    for i, a in enumerate(argv[:-1]):
        if a == "astro_teleop.services.cli":
            return argv[i + 1]
    return None


@dataclass
class Stack:
    """A running ``astro-teleop up``: its endpoint and the pid of each process by name."""

    endpoint: str
    up: subprocess.Popen[str]
    pids: dict[str, int] = field(default_factory=dict)
    keys: Keys = field(default_factory=Keys)

    def alive(self) -> dict[str, bool]:
        return {n: os.path.exists(f"/proc/{p}") for n, p in self.pids.items()}

    def rss_mb(self) -> dict[str, float]:
        return {n: rss_mb(p) for n, p in self.pids.items()}


def write_zenoh_overrides(folder: Path, lines: list[str]) -> list[str]:
    """An ``up`` config whose router and services all get ``lines`` (TOML ``key = value``)
    in their ``[zenoh]`` table; returns the ``up`` flags that use it."""
    zenoh_table = "[zenoh]\n" + "".join(f"{line}\n" for line in lines)
    configs = []
    for name in SERVICES:
        path = folder / f"{name}.toml"
        path.write_text(zenoh_table)
        configs.append(f"{name} = {json.dumps(str(path))}")
    up = folder / "up.toml"
    up.write_text("[configs]\n" + "".join(f"{c}\n" for c in configs) + zenoh_table)
    return ["--config", str(up)]


def add_zenoh_override_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--zenoh",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a [zenoh] setting (TOML value) for the router and every service, e.g. "
        "'shared_memory=true' or 'max_message_bytes=1073741824' (Zenoh's defaults)",
    )


def stop_process_group(proc: subprocess.Popen[str], timeout_s: float = 15.0) -> None:
    """SIGINT the process's group (its own session), SIGKILL it after ``timeout_s``."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


@contextmanager
def running_stack(
    startup_timeout_s: float = 120.0,
    zenoh_overrides: list[str] | None = None,
    certs_dir: Path | None = None,
) -> Iterator[Stack]:
    """``astro-teleop up`` on free loopback ports, until every service said it is up;
    ``zenoh_overrides`` (TOML ``key = value`` lines) go to every process's ``[zenoh]``;
    ``certs_dir``: ``up --secure`` with the certificates there (endpoint ``tls/``)."""
    tmp = tempfile.TemporaryDirectory(prefix="astro-teleop-bench-")
    extra = write_zenoh_overrides(Path(tmp.name), zenoh_overrides) if zenoh_overrides else []
    if certs_dir is not None:
        extra += ["--secure", "--certs-dir", str(certs_dir)]
    port = free_port()
    cmd = [
        *CLI,
        "up",
        "--port",
        str(port),
        "--preview-port",
        str(free_port()),
        "--log-level",
        "ERROR",
        *extra,
    ]
    errors = open(Path(tmp.name) / "stderr.txt", "w+")  # noqa: SIM115 (closed below)
    up = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=errors,
        text=True,
        start_new_session=True,
        preexec_fn=die_with_parent,
    )
    scheme = "tls" if certs_dir is not None else "tcp"
    stack = Stack(endpoint=f"{scheme}/127.0.0.1:{port}", up=up)
    ready = threading.Event()

    def read_stdout() -> None:
        for line in up.stdout:  # type: ignore[union-attr]
            if "preview at" in line:
                ready.set()

    threading.Thread(target=read_stdout, daemon=True).start()
    try:
        if not ready.wait(startup_timeout_s):
            errors.seek(0)
            tail = errors.read()[-2000:]
            raise RuntimeError(
                f"the stack did not come up in {startup_timeout_s:.0f} s; its log:\n{tail}"
            )
        stack.pids["router"] = up.pid
        for child in _children(up.pid):
            name = _service_of(child)
            if name is not None:
                stack.pids[name] = child
        yield stack
    finally:
        stop_process_group(up)
        errors.close()
        tmp.cleanup()


class RobotWatch:
    """Joint states of the stack's bridge, seen from a peer session of the project."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.following_ns: list[int] = []  # arrival of each state in mode "following" [ns]
        self.drops = DropCounter()
        self.inbox: Inbox[JointState] = Inbox(JointState, self.drops, on_message=self._on_state)

    def _on_state(self, rec) -> None:  # type: ignore[no-untyped-def]
        if rec.msg.mode == "following":
            with self.lock:
                self.following_ns.append(rec.received_ns)

    def following_since(self, t_ns: int) -> int:
        """States in mode ``following`` received after ``t_ns`` [count]."""
        with self.lock:
            return sum(1 for t in self.following_ns if t > t_ns)


def wait_following(watch: RobotWatch, timeout_s: float) -> bool:
    """Block until the bridge reports ``following`` (checked every 0.2 s)."""
    tick = threading.Event()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if watch.following_since(0) > 0:
            return True
        tick.wait(0.2)
    return False


def attacker_config(endpoint: str, mode: str) -> zenoh.Config:
    """An outside client's Zenoh config: Zenoh's defaults, our router, no multicast."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if mode == "peer":
        conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    return conf


def robot_keys(keys: Keys) -> list[str]:
    """Every key the stack subscribes to or publishes."""
    return [
        keys.trackers,
        keys.joint_state,
        keys.joint_command,
        keys.grasp_command,
        keys.ik_preview,
        *(keys.diagnostics(s) for s in SERVICES),
    ]


def huge_payloads(size_b: int) -> list[bytes]:
    """Random bytes, and a valid msgpack map that looks like a message, of ``size_b`` bytes."""
    raw = os.urandom(size_b)
    body = {"type": "trackers", "schema": SCHEMA_VERSION, "pad": b""}
    over = len(msgpack.packb(body, use_bin_type=True)) + 5
    body["pad"] = raw[: max(0, size_b - over)]
    return [raw, msgpack.packb(body, use_bin_type=True)]


class Sampler:
    """RSS of every process every ``period_s``, in a thread: ``with Sampler(...) as s``."""

    def __init__(self, stack: Stack, period_s: float = 0.1) -> None:
        self.stack = stack
        self.period_s = period_s
        self.samples: list[tuple[float, dict[str, float]]] = []  # (monotonic [s], name -> MB)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.samples.append((time.monotonic(), self.stack.rss_mb()))
            self._stop.wait(self.period_s)

    def __enter__(self) -> Sampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def window(self, t0: float, t1: float) -> list[dict[str, float]]:
        return [s for t, s in list(self.samples) if t0 <= t <= t1]


def _median(rows: list[dict[str, float]], name: str) -> float:
    vals = sorted(r[name] for r in rows if r[name] == r[name])
    return vals[len(vals) // 2] if vals else float("nan")


def _max(rows: list[dict[str, float]], name: str) -> float:
    vals = [r[name] for r in rows if r[name] == r[name]]
    return max(vals) if vals else float("nan")


def attack(
    endpoint: str, keys: list[str], payloads: list[bytes], mode: str, flush_s: float
) -> None:
    """One attacker session: one huge put on every key (blocking: really sent), then close."""
    with zenoh.open(attacker_config(endpoint, mode)) as s:
        tick = threading.Event()
        tick.wait(0.3)  # let it link to the peers it learns about
        for i, key in enumerate(keys):
            s.put(
                key,
                payloads[i % len(payloads)],
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
        tick.wait(flush_s)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=10, help="attacker sessions [count]")
    parser.add_argument("--message-mb", type=float, default=9.0, help="size of each message [MB]")
    parser.add_argument(
        "--mode", choices=["peer", "client"], default="peer", help="attacker's Zenoh mode"
    )
    parser.add_argument("--warmup-s", type=float, default=8.0, help="before the baseline [s]")
    parser.add_argument("--settle-s", type=float, default=10.0, help="after the attack [s]")
    parser.add_argument(
        "--flush-s", type=float, default=1.0, help="each attacker waits before closing [s]"
    )
    add_zenoh_override_argument(parser)
    args = parser.parse_args()
    size_b = int(args.message_mb * 1e6)
    payloads = huge_payloads(size_b)
    watch = RobotWatch()
    with running_stack(zenoh_overrides=args.zenoh) as stack, Sampler(stack) as sampler:
        with open_session(
            ZenohConfig(mode="peer", connect=[stack.endpoint], listen=["tcp/127.0.0.1:0"])
        ) as own:
            sub = own.declare_subscriber(stack.keys.joint_state, watch.inbox.on_sample)
            following = wait_following(watch, 60.0)
            tick = threading.Event()
            tick.wait(args.warmup_s)
            t_base1 = time.monotonic()
            tick.wait(2.0)
            t_base2 = time.monotonic()
            keys = robot_keys(stack.keys)
            t_attack = time.monotonic()
            for _ in range(args.sessions):
                attack(stack.endpoint, keys, payloads, args.mode, args.flush_s)
            t_attacked = time.monotonic()
            tick.wait(args.settle_s)
            t_final1 = time.monotonic()
            after_ns = time.time_ns()
            tick.wait(2.0)
            t_final2 = time.monotonic()
            moved_after = watch.following_since(after_ns)
            sub.undeclare()
        alive = stack.alive()
    base = sampler.window(t_base1, t_base2)
    during = sampler.window(t_attack, t_final2)
    final = sampler.window(t_final1, t_final2)
    print(
        f"{args.sessions} {args.mode} sessions, each one {size_b / 1e6:.1f} MB message on "
        f"each of {len(keys)} keys ({args.sessions * len(keys) * size_b / 1e9:.2f} GB sent in "
        f"{t_attacked - t_attack:.1f} s); settle {args.settle_s:.0f} s; "
        f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}"
    )
    print(f"{'process':10s} {'baseline':>9s} {'peak':>9s} {'final':>9s} {'final-base':>11s}  [MB]")
    worst = 0.0
    for name in PROCESSES:
        if name not in stack.pids:
            continue
        b, p, f = _median(base, name), _max(during, name), _median(final, name)
        worst = max(worst, f - b)
        state = "" if alive.get(name) else "  (exited!)"
        print(f"{name:10s} {b:9.1f} {p:9.1f} {f:9.1f} {f - b:+11.1f}{state}")
    print(f"largest growth: {worst:+.1f} MB")
    print(
        f"robot following before the attack: {'yes' if following else 'no'}; "
        f"states in 'following' in the 2 s after settling: {moved_after}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
