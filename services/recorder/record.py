"""``astro-teleop record``: record every key of one robot to MCAP, until Ctrl-C.

A service like the others (shared flags, typed TOML config, a liveliness token
``alive/recorder``, diagnostics on ``recorder/diagnostics``), that runs anywhere on the network.
It subscribes to ``<prefix>/<robot>/**`` (trackers, joint_state, joint_command, grasp_command,
ik/preview, every service's diagnostics, anything added later) and to the robot's liveliness
tokens, and hands each sample, with its receive time, to the writer thread
(:mod:`.writer`). See ``docs/recording.md`` for the file layout.

Module-level imports stay light: the CLI imports this module to build ``--help``.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from astro_teleop.common.runtime import add_common_arguments, common_overrides

if TYPE_CHECKING:
    from astro_teleop.services.recorder.config import RecorderConfig

log = logging.getLogger("astro_teleop.recorder")
SERVICE = "recorder"
SWITCH_INTERVAL_S = 0.0005
"""GIL switch interval of the recorder process [s] (as the bridge's)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The recorder's flags: the shared ones plus output, robot files and rotation."""
    add_common_arguments(parser)
    g = parser.add_argument_group("record")
    g.add_argument(
        "--output",
        "-o",
        metavar="FILE.mcap",
        help="first file (rotated files get _001, _002...); default recordings/<robot>-<UTC>.mcap",
    )
    g.add_argument("--robot-config", metavar="TOML", help="robot config to attach (with its URDF)")
    g.add_argument("--calibration", metavar="JSON", help="calibration file to store as metadata")
    g.add_argument("--max-size-mb", type=float, help="rotate files at this size [MB] (0: never)")
    g.add_argument("--max-duration-s", type=float, help="rotate files at this age [s] (0: never)")
    g.add_argument(
        "--duration-s", type=float, default=0.0, help="stop by itself after this long [s]"
    )
    g.add_argument("--no-foxglove", action="store_true", help="no derived Foxglove channels")
    g.add_argument(
        "--recover",
        metavar="KILLED.mcap",
        help="instead of recording: write a killed recorder's file again, finalised, as "
        "<name>-recovered.mcap (every complete chunk), and exit",
    )


def record_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The config overrides given on the command line."""
    out = common_overrides(args)
    for flag, key in (
        ("output", "output"),
        ("robot_config", "robot_config"),
        ("calibration", "calibration_file"),
    ):
        if getattr(args, flag, None):
            out[key] = str(getattr(args, flag))
    rotation = {}
    if getattr(args, "max_size_mb", None) is not None:
        rotation["max_size_mb"] = args.max_size_mb
    if getattr(args, "max_duration_s", None) is not None:
        rotation["max_duration_s"] = args.max_duration_s
    if rotation:
        out["rotation"] = rotation
    if getattr(args, "no_foxglove", False):
        out["foxglove"] = {"enabled": False}
    return out


def builtin_robot_toml(name: str) -> Path:
    """The built-in robot config named ``name`` if there is one, else Astro's (found on disk
    without importing Pinocchio: the recorder needs the files, not the model)."""
    import astro_teleop.common

    robots = Path(astro_teleop.common.__file__).resolve().parent / "robots"
    path = robots / name / f"{name}.toml"
    return path if path.is_file() else robots / "astro" / "astro.toml"


def calibration_file(config: RecorderConfig, robot_toml: Path) -> Path:
    """The calibration file to store: ``calibration_file``, else the file the gateway writes
    for this robot (named by the robot config's ``name``, not ``[network] robot_id``)."""
    from astro_teleop.services.recorder.static_info import robot_name
    from astro_teleop.services.tracker_gateway.calibration import default_calibration_path

    if config.calibration_file:
        return Path(config.calibration_file).expanduser()
    return default_calibration_path(robot_name(robot_toml))


def default_output(robot_id: str) -> Path:
    """``recordings/<robot>-<UTC time>.mcap`` under the working directory."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path("recordings") / f"{robot_id}-{stamp}.mcap"


class Recorder:
    """Subscriptions, token and diagnostics of the recorder; the writer does the files.

    Args:
        config: the recorder config.
        writer: the writer thread (started and stopped by :meth:`run`).
    """

    def __init__(self, config: Any, writer: Any) -> None:
        from astro_teleop.common.messages import SequenceCounter

        self.config = config
        self.keys = config.network.keys()
        self.writer = writer
        self.source = f"{SERVICE}/{config.network.instance}"
        self._seq = SequenceCounter(self.source)
        self.ready = threading.Event()

    def _on_liveliness(self, sample: Any) -> None:
        import zenoh

        from astro_teleop.common.messages import now_ns
        from astro_teleop.services.recorder.writer import Item

        alive = sample.kind == zenoh.SampleKind.PUT
        self.writer.submit(Item(str(sample.key_expr), now_ns(), alive=alive))

    def run(self, session: Any, stop: threading.Event, duration_s: float = 0.0) -> None:
        """Record until ``stop`` is set (or ``duration_s`` passed); the file is finalised."""
        from astro_teleop.common.node import ServiceNode
        from astro_teleop.services.recorder.tap import RawTap

        self.writer.start()
        self.writer.opened.wait(30.0)
        if self.writer.error is not None:
            raise self.writer.error
        end_s = time.monotonic() + duration_s if duration_s > 0 else float("inf")
        try:
            with ServiceNode(
                session,
                self.keys,
                SERVICE,
                self.config.diagnostics_rate_hz,
                on_liveliness=self._on_liveliness,
                tls=self.config.zenoh.tls,
            ) as node:
                node.subscribe(f"{self.keys.root}/**", RawTap(self.writer))
                node.announce()
                self.ready.set()
                log.info("recording %s/** to %s", self.keys.root, self.writer.current_path)
                while not stop.wait(0.05):
                    if self.writer.error is not None or time.monotonic() >= end_s:
                        break
                    if node.diagnostics_due():
                        node.diagnostics.put(self.diagnostics())
        finally:
            self.writer.close()
        if self.writer.error is not None:
            raise self.writer.error

    def diagnostics(self) -> Any:
        from astro_teleop.common.messages import Diagnostics

        c = self.writer.counts
        counters = {
            "received": c.received,
            "written": c.written,
            "dropped_queue_full": c.dropped_queue_full,
            "unparsed": c.unparsed,
            "liveliness_changes": c.liveliness,
            "foxglove_written": c.foxglove_written,
            "foxglove_skipped": c.foxglove_skipped,
            "episode_events": c.episode_events,
            "files": c.files,
            "missing": c.missing,
            "gaps": c.gaps,
            "out_of_order": c.out_of_order,
            "max_queue_depth": c.max_queue_depth,
        }
        root = f"{self.keys.root}/"
        counters |= {f"received:{k.removeprefix(root)}": n for k, n in list(c.by_topic.items())}
        path = self.writer.current_path
        values = {
            "queue_depth": float(self.writer.queue_depth),
            "file_size_mb": self.writer.current_size_bytes * 1e-6,
        }
        status = (
            f"recording {path} ({c.written} messages, {c.missing} missing in {c.gaps} gaps, "
            f"{c.dropped_queue_full} dropped)"
        )
        return Diagnostics(
            header=self._seq.next(),
            service=SERVICE,
            rate_hz=self.writer.rate.hz,
            latencies=self.writer.latency.summary(),
            counters=counters,
            values=values,
            status=status,
            leases={},
        )


def run(args: argparse.Namespace) -> int:
    """Record until SIGINT/SIGTERM (or ``--duration-s``). Exit codes: 0 stopped and finalised,
    1 the writer failed, 2 bad config."""
    from astro_teleop.common.config import load_toml
    from astro_teleop.common.runtime import setup_logging, shutdown_event
    from astro_teleop.common.zenoh_session import open_session
    from astro_teleop.services.recorder.config import RecorderConfig
    from astro_teleop.services.recorder.static_info import build_static_info
    from astro_teleop.services.recorder.writer import RecordingWriter

    setup_logging(args.log_level)
    if getattr(args, "recover", None):
        from astro_teleop.services.recorder.reader import recover

        src = Path(args.recover)
        dst = src.with_name(f"{src.stem}-recovered{src.suffix or '.mcap'}")
        n = recover(src, dst)
        print(f"recovered {n} messages from {src} to {dst}", flush=True)
        return 0
    # The writer thread computes in batches; Python's default switch interval (5 ms) would
    # keep Zenoh's callback threads (and the socket reads behind them) waiting that long.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    config = load_toml(RecorderConfig, args.config, record_overrides(args))
    if config.niceness:
        os.nice(config.niceness)
    net = config.network
    keys = net.keys()
    robot_toml = (
        Path(config.robot_config) if config.robot_config else builtin_robot_toml(net.robot_id)
    )
    calibration = calibration_file(config, robot_toml)
    static = build_static_info(
        keys.root, net.robot_id, f"{SERVICE}/{net.instance}", robot_toml, calibration
    )
    first = Path(config.output) if config.output else default_output(net.robot_id)
    transforms = None
    if config.foxglove.enabled and config.foxglove.transforms_rate_hz > 0:
        from astro_teleop.common.robot_model import load_robot
        from astro_teleop.services.recorder.transforms import LinkTransforms

        robot = load_robot(robot_toml)
        transforms = LinkTransforms(robot, config.foxglove.transforms_rate_hz)
    writer = RecordingWriter(config, first, static, transforms)
    recorder = Recorder(config, writer)
    with shutdown_event() as stop, open_session(config.zenoh) as session:
        try:
            recorder.run(session, stop, duration_s=args.duration_s)
        except Exception as exc:  # the writer's error, reported once
            log.error("recording failed: %s", exc)
            return 1
    c = writer.counts
    print(
        f"recorded {c.written} messages to {', '.join(str(p) for p in writer.paths)} "
        f"({c.missing} missing in {c.gaps} gaps, {c.dropped_queue_full} dropped)",
        flush=True,
    )
    return 0
