"""``astro-teleop rerun FILE.mcap``: the IK offline on the recorded inputs, step by step.

No Zenoh: the recorded tracker frames and joint states go through the IK server's own
per-step logic on recorded time (:mod:`.offline_ik`), and each step's result is compared with
the joint command the recorded IK published. Exit status 0 when every step reproduces within
``--tolerance-rad`` (default 1e-9), 1 otherwise: it is also the regression harness for IK
changes, and ``--compare`` prints the per-joint differences.

What it needs and says: the robot from the file's attachments (or ``--robot-config``), the IK
server config the recorded IK ran with (``--ik-config``; the IK's config is not on the wire, so
the defaults are assumed), and it names what differs from the recording (software versions,
robot files) when steps do not reproduce.

Module-level imports stay light: the CLI imports this module to build ``--help``.
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
from pathlib import Path
from typing import Any

log = logging.getLogger("astro_teleop.rerun")
RESULT_KEYS = ("trackers", "joint_state", "joint_command", "ik/diagnostics")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE.mcap", help="a recording (astro-teleop record)")
    parser.add_argument("--ik-config", metavar="TOML", help="the recorded IK's config (ik.toml)")
    parser.add_argument(
        "--robot-config", metavar="TOML", help="robot config instead of the recorded one"
    )
    parser.add_argument(
        "--tolerance-rad",
        type=float,
        default=1e-9,
        help="largest |difference| that counts as reproduced [rad]",
    )
    parser.add_argument(
        "--compare", action="store_true", help="print the per-joint differences (a newer IK)"
    )
    parser.add_argument(
        "--follow-recorded",
        action="store_true",
        help="continue every step from the recorded command (compare steps, not trajectories)",
    )
    parser.add_argument(
        "--until-s",
        type=float,
        metavar="S",
        help="re-run only each IK run's first S seconds of commands (a quick regression check)",
    )
    parser.add_argument(
        "--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"]
    )


def software_differences(recorded: dict[str, str]) -> list[str]:
    """``name: recorded -> now`` for every recorded version that differs from this install."""
    from astro_teleop.services.recorder.static_info import software_versions

    now = software_versions()
    skip = {"platform"}
    return [
        f"{k}: {v} -> {now.get(k, 'absent')}"
        for k, v in sorted(recorded.items())
        if k not in skip and now.get(k) != v
    ]


def summarise(result: Any, tolerance: float) -> dict[str, Any]:
    """Counts of one run's steps: compared, reproduced, skipped by reason, worst, first miss."""
    import numpy as np

    compared = [s for s in result.steps if not np.isnan(s.max_dq_rad)]
    skipped: dict[str, int] = {}
    for s in result.steps:
        if np.isnan(s.max_dq_rad):
            skipped[s.note] = skipped.get(s.note, 0) + 1
    bad = [s for s in compared if not s.max_dq_rad <= tolerance]
    worst_q = max((s.max_dq_rad for s in compared), default=0.0)
    worst_v = max((float(np.max(s.dqdot_rad_s)) for s in compared), default=0.0)
    return {
        "steps": len(result.steps),
        "compared": len(compared),
        "reproduced": len(compared) - len(bad),
        "skipped": skipped,
        "max_dq_rad": worst_q,
        "max_dqdot_rad_s": worst_v,
        "first_miss": bad[0] if bad else None,
        "anchored_before": sum(1 for s in compared if "anchored before" in s.note),
        "decided_as_recorded": sum(1 for s in compared if "decision as recorded" in s.note),
    }


def per_joint_table(result: Any) -> list[str]:
    import numpy as np

    rows = [s for s in result.steps if not np.isnan(s.max_dq_rad)]
    if not rows:
        return ["  (no step compared)"]
    dq = np.array([s.dq_rad for s in rows])
    dv = np.array([s.dqdot_rad_s for s in rows])
    width = max(len(n) for n in result.names)
    out = [f"  {'joint':{width}s}  max|dq| [rad]  rms dq [rad]  max|dqdot| [rad/s]"]
    for j, name in enumerate(result.names):
        rms = float(np.sqrt(np.mean(dq[:, j] ** 2)))
        out.append(
            f"  {name:{width}s}  {dq[:, j].max():13.3e}  {rms:12.3e}  {dv[:, j].max():18.3e}"
        )
    return out


def run(args: argparse.Namespace) -> int:
    """Exit codes: 0 every step reproduced, 1 some did not (or the file is unreadable),
    2 bad config."""
    from astro_teleop.common.config import load_toml
    from astro_teleop.common.robot_model import load_robot
    from astro_teleop.common.runtime import setup_logging
    from astro_teleop.services.ik_server.config import IkServerConfig
    from astro_teleop.services.recorder.offline_ik import OfflineIk, command_runs, ik_step_ns
    from astro_teleop.services.recorder.reader import (
        RecordingError,
        RecordingFile,
        check_schema,
    )
    from astro_teleop.services.recorder.robot_files import extract_robot
    from astro_teleop.services.recorder.static_info import META_RECORDING, META_SOFTWARE

    setup_logging(args.log_level)
    if args.log_level != "DEBUG":
        # The offline server's own warnings (stalls, restarts) read as if live: rerun reports
        # them per step instead.
        for name in ("astro_teleop.ik", "astro_teleop.services.ik_server"):
            logging.getLogger(name).setLevel(logging.ERROR)
    config = load_toml(IkServerConfig, args.ik_config)
    try:
        recording = RecordingFile(args.file)
        meta = recording.metadata()
        check_schema(args.file, meta)
        root = meta.get(META_RECORDING, {}).get("key_root", "astro_teleop/astro")
        with tempfile.TemporaryDirectory() as tmp:
            robot_path = (
                Path(args.robot_config)
                if args.robot_config
                else extract_robot(recording, Path(tmp))
            )
            robot = load_robot(robot_path)
        topics = [f"{root}/{k}" for k in RESULT_KEYS]
        messages = list(recording.messages(topics))
    except RecordingError as exc:
        print(f"astro-teleop rerun: {exc}", file=sys.stderr)
        return 1
    by_topic: dict[str, list[Any]] = {t: [] for t in topics}
    for m in messages:
        by_topic[m.topic].append(m)
    inputs = sorted(
        by_topic[f"{root}/trackers"] + by_topic[f"{root}/joint_state"],
        key=lambda m: m.log_time_ns,
    )
    runs = command_runs(by_topic[f"{root}/joint_command"])
    if args.until_s is not None:
        if not args.until_s > 0:
            print("astro-teleop rerun: --until-s must be > 0 s", file=sys.stderr)
            return 2
        runs = {
            run: [
                c for c in cmds if c.header.stamp_ns - cmds[0].header.stamp_ns <= args.until_s * 1e9
            ]
            for run, cmds in runs.items()
        }
    print(
        f"{args.file}: {len(runs)} IK run(s), {len(inputs)} inputs; robot "
        f"{'from --robot-config' if args.robot_config else 'as recorded'} ({robot.config.name}), "
        f"IK config {args.ik_config or 'defaults (the IK config is not recorded)'}"
        f"{', following the recorded commands' if args.follow_recorded else ''}"
    )
    if not recording.complete:
        print("  the file was not finalised (killed recorder): read up to its last chunk")
    all_ok = bool(runs)
    for (source, run_id), cmds in sorted(runs.items(), key=lambda kv: kv[1][0].header.stamp_ns):
        step_ns = ik_step_ns(by_topic[f"{root}/ik/diagnostics"], source)
        result = OfflineIk(
            config,
            robot,
            inputs,
            f"{root}/trackers",
            follow_recorded=args.follow_recorded,
            tolerance_rad=args.tolerance_rad,
        ).run(cmds, step_ns)
        s = summarise(result, args.tolerance_rad)
        ok = s["compared"] > 0 and s["reproduced"] == s["compared"]
        all_ok &= ok
        print(
            f"{source} run {run_id}: {s['reproduced']}/{s['compared']} steps reproduced within "
            f"{args.tolerance_rad:g} rad (max |dq| {s['max_dq_rad']:.3g} rad, max |dqdot| "
            f"{s['max_dqdot_rad_s']:.3g} rad/s); {result.restarts} restart(s) from the "
            f"measured state; step start = command stamp - {step_ns / 1e6:.3f} ms"
        )
        if result.warm_start:
            print(
                "  the IK ran before the recording: re-run from its first recorded command; "
                f"{s['anchored_before']} step(s) used task anchors set before the recording "
                "(unknown: differences there are expected)"
            )
        if s["decided_as_recorded"]:
            print(
                f"  {s['decided_as_recorded']} restart decision(s) near a stall or hold taken "
                "as the recorded command shows (each step's start time is estimated)"
            )
        for why, n in sorted(s["skipped"].items()):
            print(f"  {n} step(s) not re-run: {why} (taken from the recording, continued from)")
        miss = s["first_miss"]
        if miss is not None:
            t_s = (miss.t_ns - cmds[0].header.stamp_ns) * 1e-9
            print(
                f"  first difference: seq {miss.seq} at {t_s:.3f} s, |dq| {miss.max_dq_rad:.3g}"
                f" rad{f' ({miss.note})' if miss.note else ''}"
            )
        if args.compare:
            print("\n".join(per_joint_table(result)))
    if not all_ok:
        diffs = software_differences(meta.get(META_SOFTWARE, {}))
        if diffs:
            print("software differs from the recording's: " + "; ".join(diffs))
        elif runs:
            print("software is the recording's (see docs/recording.md for what else differs)")
        if not runs:
            print("no joint command in the recording: nothing to re-run")
    return 0 if all_ok else 1
