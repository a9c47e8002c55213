"""Latency of the whole stack, stage by stage, next to raw Zenoh in the same run.

Starts the four services as processes on a loopback router (as ``astro-teleop up`` does, the
scripted operator driving), listens for ``--seconds``, and prints each stage's p50/p99 from the
services' own diagnostics and the robot's joint states, beside a reference measured in the same
run: the one-way latency of a raw Zenoh put of the same size between two processes' sessions
here, and the cost of encoding/decoding each message with the project's codec.

    python benchmarks/bench_stack_latency.py --seconds 20
    python benchmarks/bench_stack_latency.py --seconds 20 --realtime   # as a robot PC runs it

``--realtime`` runs the three loops as a robot PC would (``[realtime]`` of each service):
``fifo_priority`` with the bridge above the IK above the gateway, as a robot's lower loops
outrank the upper ones, and ``cpu_affinity`` with the robot's loop on the first CPU and the
teleoperation pipeline (gateway, then IK) on the last, so a bridge tick never pre-empts an IK
step halfway. SCHED_FIFO needs root or ``CAP_SYS_NICE``: refused, each service logs it and
runs on with normal scheduling.
"""

from __future__ import annotations

import argparse
import itertools
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import (
    Diagnostics,
    DropCounter,
    Header,
    JointCommand,
    JointState,
    decode,
    encode,
    now_ns,
)
from astro_teleop.common.runtime import Inbox
from astro_teleop.common.zenoh_session import ZenohConfig, open_session
from astro_teleop.services.launcher import die_with_parent

REALTIME_PRIORITIES = {"bridge": 70, "ik": 60, "gateway": 50}
"""``--realtime``: each loop's ``[realtime] fifo_priority``."""


def realtime_layout() -> dict[str, str]:
    """``--realtime``: each service's ``[realtime]`` table (priority and CPU) as TOML."""
    cpus = sorted(os.sched_getaffinity(0))
    cpu = {"bridge": cpus[0], "ik": cpus[-1], "gateway": cpus[-1]}
    return {
        name: f"[realtime]\nfifo_priority = {priority}\n"
        + (f"cpu_affinity = [{cpu[name]}]\n" if len(cpus) > 1 else "")
        for name, priority in REALTIME_PRIORITIES.items()
    }


OBSERVE_STATE_EVERY = 5
"""The observer decodes one joint state in this many (100 of the bridge's 500 Hz): its own
decoding is load on the same two cores as the stack it measures."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _pct(values: list[float]) -> str:
    if not values:
        return "      n/a"
    a = np.asarray(values)
    return f"{np.percentile(a, 50):7.2f} / {np.percentile(a, 99):7.2f}"


def one_way_ms(
    a_cfg: ZenohConfig,
    b_cfg: ZenohConfig,
    n: int,
    size: int,
    period_s: float = 0.002,
    key: str = "bench/raw",
) -> list[float]:
    """One-way latency of ``n`` raw puts of ``size`` bytes, one per ``period_s``, from a
    session opened with ``a_cfg`` to one opened with ``b_cfg`` [ms]."""
    got: list[float] = []
    done = threading.Event()

    def on_sample(sample) -> None:
        sent = int.from_bytes(sample.payload.to_bytes()[:8], "little")
        got.append((time.time_ns() - sent) * 1e-6)
        if len(got) >= n:
            done.set()

    with open_session(a_cfg) as a, open_session(b_cfg) as b:
        b.declare_subscriber(key, on_sample)
        pub = a.declare_publisher(key, express=True)
        tick = threading.Event()
        tick.wait(0.5)
        pad = b"\x00" * max(0, size - 8)
        for _ in range(n):
            pub.put(time.time_ns().to_bytes(8, "little") + pad)
            tick.wait(period_s)
        done.wait(2.0)
    return got


def raw_zenoh_one_way_ms(endpoint: str, n: int, size: int) -> list[float]:
    """One-way latency of raw puts of ``size`` bytes between two peer sessions [ms]."""
    cfg = ZenohConfig(mode="peer", connect=[endpoint])
    return one_way_ms(cfg, cfg, n, size)


def codec_us(msg: object, n: int = 2000) -> tuple[float, float]:
    payload = encode(msg)
    t0 = time.perf_counter()
    for _ in range(n):
        encode(msg)
    t1 = time.perf_counter()
    for _ in range(n):
        decode(payload)
    t2 = time.perf_counter()
    return (t1 - t0) / n * 1e6, (t2 - t1) / n * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="observation time [s]")
    parser.add_argument(
        "--realtime",
        action="store_true",
        help="SCHED_FIFO and CPU pinning for the bridge, IK and gateway (see above)",
    )
    args = parser.parse_args()
    configs = tempfile.TemporaryDirectory(prefix="bench-stack-")
    service_args: dict[str, list[str]] = {name: [] for name in ("bridge", "ik", "gateway")}
    if args.realtime:
        for name, table in realtime_layout().items():
            path = Path(configs.name) / f"{name}.toml"
            path.write_text(table)
            service_args[name] = ["--config", str(path)]
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    keys = Keys()
    cli = [sys.executable, "-m", "astro_teleop.services.cli"]
    flags = ["--mode", "peer", "--connect", endpoint, "--log-level", "WARNING"]
    drops = DropCounter()
    states: list[JointState] = []
    diags: dict[str, Diagnostics] = {}
    command_sizes: list[int] = []

    with open_session(ZenohConfig(mode="router", connect=[], listen=[endpoint])):
        procs = [
            subprocess.Popen(
                [*cli, name, *flags, *extra], start_new_session=True, preexec_fn=die_with_parent
            )
            for name, extra in (
                ("bridge", service_args["bridge"]),
                ("ik", service_args["ik"]),
                ("gateway", service_args["gateway"]),
                ("preview", ["--port", str(_free_port())]),
            )
        ]
        try:
            with open_session(ZenohConfig(mode="peer", connect=[endpoint])) as s:
                js: Inbox[JointState] = Inbox(
                    JointState, drops, on_message=lambda r: states.append(r.msg)
                )
                dg: Inbox[Diagnostics] = Inbox(
                    Diagnostics, drops, on_message=lambda r: diags.__setitem__(r.msg.service, r.msg)
                )
                arrivals = itertools.count()

                def observe_state(sample: zenoh.Sample) -> None:
                    if next(arrivals) % OBSERVE_STATE_EVERY == 0:
                        js.on_sample(sample)

                s.declare_subscriber(keys.joint_state, observe_state)
                s.declare_subscriber(keys.all_diagnostics, dg.on_sample)
                s.declare_subscriber(
                    keys.joint_command,
                    lambda smp: command_sizes.append(len(smp.payload.to_bytes())),
                )
                wait = threading.Event()
                t0 = time.monotonic()
                while time.monotonic() - t0 < 60 and not any(
                    st.mode == "following" for st in states[-10:]
                ):
                    wait.wait(0.2)
                start = len(states)
                wait.wait(args.seconds)
                window = states[start:]
                reference = raw_zenoh_one_way_ms(endpoint, 2000, int(np.median(command_sizes)))
        finally:
            for p in procs:
                os.killpg(p.pid, signal.SIGINT)
            for p in procs:
                p.wait(10)

    e2e = [st.end_to_end_latency_ms for st in window if st.end_to_end_latency_ms >= 0]
    cmd = [st.command_latency_ms for st in window if st.command_latency_ms >= 0]
    print(
        f"stack on loopback, {args.seconds:.0f} s with the scripted operator, "
        f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}, "
        + (
            "realtime: "
            + ", ".join(
                f"{name} FIFO {REALTIME_PRIORITIES[name]}"
                + (f" CPU {table.split('[')[-1].split(']')[0]}" if "cpu_affinity" in table else "")
                for name, table in realtime_layout().items()
            )
            if args.realtime
            else "normal scheduling"
        )
    )
    print(f"{'stage':42s} {'p50 / p99 [ms]':>17s}")
    for service in ("gateway", "ik", "bridge"):
        d = diags.get(service)
        if d is None:
            continue
        print(f"{service} loop rate: {d.rate_hz:.0f} Hz")
        for lat in d.latencies:
            print(f"  {service + ': ' + lat.stage:40s} {lat.p50_ms:7.2f} / {lat.p99_ms:7.2f}")
    print(f"  {'bridge: command sent -> applied':40s} {_pct(cmd)}")
    print(f"  {'tracker sensed -> robot applied (e2e)':40s} {_pct(e2e)}")
    sim = diags.get("bridge")
    if sim is not None and "sim_command_latency_ms" in sim.values:
        print(
            f"  (includes the simulator's modelled command latency of "
            f"{sim.values['sim_command_latency_ms']:.1f} ms)"
        )
    print("reference, same run:")
    print(
        f"  {'raw Zenoh put, one way, same size':40s} {_pct(reference)}"
        f"   ({int(np.median(command_sizes))} B)"
    )
    names = [f"joint_{i}" for i in range(17)]
    for label, msg in (
        (
            "JointState",
            JointState(
                header=Header(stamp_ns=now_ns()),
                names=names,
                position_rad=[0.1] * 17,
                velocity_rad_s=[0.0] * 17,
            ),
        ),
        (
            "JointCommand",
            JointCommand(
                header=Header(stamp_ns=now_ns()),
                names=names,
                position_rad=[0.1] * 17,
                velocity_rad_s=[0.0] * 17,
            ),
        ),
    ):
        enc, dec = codec_us(msg)
        print(f"  {'codec ' + label + ' encode / decode [us]':40s} {enc:7.1f} / {dec:7.1f}")
    print(f"dropped by the observer: {drops.counts or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
