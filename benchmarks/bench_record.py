"""What recording costs: tracker->command latency with and without the recorder, side by side.

Starts the bridge, the IK and the scripted gateway as processes on a loopback router (as
``bench_stack_latency.py`` does, no preview), then alternates windows without and with
``astro-teleop record`` running (``--windows`` pairs of ``--window-s`` each, so load drifts
hit both alike). In every window it measures, from an observer session:

- tracker -> command: a joint command's ``header.stamp_ns`` minus the ``header.stamp_ns`` of
  the tracker frame it was computed from (``source_seq``), first command per frame only [ms];
- the CPU of the recorder and of the stack's processes (``/proc/<pid>/stat``) [% of a core].

Then, in this process, the writer thread's own cost per message on recorded payloads (how
many messages per second one core can write), beside the stack's message rate.

    python benchmarks/bench_record.py --windows 4 --window-s 10
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from bench_stack_latency import _free_port, _pct

from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import JointCommand, MessageError, TrackerFrame, decode
from astro_teleop.common.zenoh_session import ZenohConfig, open_session
from astro_teleop.services.launcher import die_with_parent

CLI = [sys.executable, "-m", "astro_teleop.services.cli"]
TICKS_S = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU time of a process so far [s]."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS_S


class Latency:
    """tracker -> command latency of the first command computed from each frame [ms]."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.frames: dict[int, int] = {}
        self.samples: list[float] = []
        self._last_source = -1
        self.recording = False

    def on_frame(self, sample) -> None:
        try:
            f = decode(sample.payload.to_bytes(), TrackerFrame)
        except MessageError:
            return
        with self.lock:
            self.frames[f.header.seq] = f.header.stamp_ns
            if len(self.frames) > 2000:
                self.frames.pop(next(iter(self.frames)))

    def on_command(self, sample) -> None:
        try:
            c = decode(sample.payload.to_bytes(), JointCommand)
        except MessageError:
            return
        with self.lock:
            if c.source_seq == self._last_source:
                return
            self._last_source = c.source_seq
            sent = self.frames.get(c.source_seq)
            if sent is not None:
                self.samples.append((c.header.stamp_ns - sent) * 1e-6)

    def take(self) -> list[float]:
        with self.lock:
            out, self.samples = self.samples, []
        return out


def writer_cost_us(path: Path, n: int) -> tuple[float, float]:
    """The writer thread's cost per message on a recording's payloads [us], and how many
    messages per second that is on one core."""
    from astro_teleop.common.config import from_mapping
    from astro_teleop.services.recorder.config import RecorderConfig
    from astro_teleop.services.recorder.reader import RecordingFile
    from astro_teleop.services.recorder.session_file import StaticInfo
    from astro_teleop.services.recorder.writer import Item, RecordingWriter

    msgs = [m for m in RecordingFile(path).messages() if m.is_message][:n]
    config = from_mapping(RecorderConfig, {"queue_size": len(msgs) + 10})
    with tempfile.TemporaryDirectory() as tmp:
        writer = RecordingWriter(config, Path(tmp) / "w.mcap", StaticInfo())
        for m in msgs:
            writer.submit(Item(m.topic, m.log_time_ns, m.data))
        t0 = time.process_time()
        writer.start()
        writer.close()
        spent = time.process_time() - t0
    per_us = spent / max(1, len(msgs)) * 1e6
    return per_us, 1e6 / per_us


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--windows", type=int, default=4, help="pairs of windows (off, on)")
    parser.add_argument("--window-s", type=float, default=10.0, help="each window's length [s]")
    args = parser.parse_args()
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    keys = Keys()
    flags = [
        "--mode",
        "peer",
        "--connect",
        endpoint,
        "--listen",
        "tcp/127.0.0.1:0",
        "--log-level",
        "WARNING",
    ]
    lat = Latency()
    results: dict[str, list[float]] = {"off": [], "on": []}
    cpu: dict[str, list[float]] = {"off": [], "on": [], "recorder": []}
    recorded: list[Path] = []
    tmp = Path(tempfile.mkdtemp(prefix="bench_record_"))
    wait = threading.Event()
    with open_session(ZenohConfig(mode="router", connect=[], listen=[endpoint])):
        procs = [
            subprocess.Popen(
                [*CLI, name, *flags], start_new_session=True, preexec_fn=die_with_parent
            )
            for name in ("bridge", "ik", "gateway")
        ]
        try:
            with open_session(ZenohConfig(mode="peer", connect=[endpoint])) as s:
                s.declare_subscriber(keys.trackers, lat.on_frame)
                s.declare_subscriber(keys.joint_command, lat.on_command)
                t0 = time.monotonic()
                while not lat.take() and time.monotonic() - t0 < 60:
                    wait.wait(0.5)
                wait.wait(3.0)  # the stack settles (IK warm)
                for w in range(args.windows):
                    for mode in ("off", "on"):
                        rec = None
                        if mode == "on":
                            out = tmp / f"w{w}.mcap"
                            rec = subprocess.Popen(
                                [*CLI, "record", *flags, "-o", str(out)],
                                start_new_session=True,
                                preexec_fn=die_with_parent,
                            )
                            recorded.append(out)
                            wait.wait(4.0)  # its imports and start-up are not the steady cost
                        lat.take()
                        c0 = sum(cpu_s(p.pid) for p in procs)
                        r0 = cpu_s(rec.pid) if rec else 0.0
                        t_start = time.monotonic()
                        wait.wait(args.window_s)
                        elapsed = time.monotonic() - t_start
                        results[mode] += lat.take()
                        cpu[mode].append((sum(cpu_s(p.pid) for p in procs) - c0) / elapsed)
                        if rec is not None:
                            cpu["recorder"].append((cpu_s(rec.pid) - r0) / elapsed)
                            os.killpg(rec.pid, signal.SIGINT)
                            rec.wait(30)
        finally:
            for p in procs:
                os.killpg(p.pid, signal.SIGINT)
            for p in procs:
                p.wait(10)

    from astro_teleop.services.recorder.reader import RecordingFile

    n_msgs, span_s, missing, dropped = 0, 0.0, 0, 0
    for path in recorded:
        rec = RecordingFile(path)
        msgs = [m for m in rec.messages() if m.is_message]
        n_msgs += len(msgs)
        span_s += (msgs[-1].log_time_ns - msgs[0].log_time_ns) * 1e-9 if msgs else 0.0
        meta = rec.metadata()
        missing += int(meta.get("astro_teleop.gaps", {}).get("missing_total", 0))
        dropped += int(meta.get("astro_teleop.recorder", {}).get("dropped_queue_full_total", 0))
    per_us, capacity = writer_cost_us(recorded[-1], 20_000)
    off, on = np.asarray(results["off"]), np.asarray(results["on"])
    print(
        f"stack on loopback (bridge, IK, scripted gateway), {args.windows} x ({args.window_s:.0f} s"
        f" without, {args.window_s:.0f} s with the recorder), {os.cpu_count()} cores, "
        f"load {os.getloadavg()[0]:.1f}"
    )
    print(f"{'':34s} {'p50 / p99 [ms]':>17s}  samples")
    print(f"  {'tracker -> command, no recorder':32s} {_pct(list(off))}  {len(off)}")
    print(f"  {'tracker -> command, recording':32s} {_pct(list(on))}  {len(on)}")
    if len(off) and len(on):
        print(f"  {'difference of the p50s':32s} {np.median(on) - np.median(off):+7.2f}")
    print(
        f"CPU [% of one core]: stack {100 * np.mean(cpu['off']):.0f} without, "
        f"{100 * np.mean(cpu['on']):.0f} with the recorder; recorder "
        f"{100 * np.mean(cpu['recorder']):.1f} (max window {100 * np.max(cpu['recorder']):.1f})"
    )
    print(
        f"recorded {n_msgs} messages, {n_msgs / max(span_s, 1e-9):.0f} msg/s; {missing} missing "
        f"(publisher seq), {dropped} dropped by the recorder's queue"
    )
    print(
        f"writer thread alone: {per_us:.1f} us/message (parse, seq accounting, MCAP, Foxglove "
        f"channels, zstd): {capacity:.0f} messages/s on one core"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
