"""``astro-teleop export FILE.mcap --format npz``: episodes for imitation learning.

Each episode is sampled on a fixed grid (``--rate-hz``, default 50 Hz) of recorded receive
time: every array row holds, for each stream, the latest message received at or before that
instant (sample and hold), and ``valid`` says whether each stream's latest message was fresh
(``--max-age-ms``, default 100 ms). One ``episode_<NNN>.npz`` per episode, beside a
``meta.json`` that describes every array (shape, unit, order of joints, trackers, hands).

Arrays (``T`` samples, ``J`` joints; trackers ``head, left, right, waist``; hands
``left, right``):

=================================== ========= ===========================================
``time_s``                          [T]       sample time since the recording's start [s]
``observation.joint_position_rad``  [T, J]    measured joint positions (joint_state) [rad]
``observation.joint_velocity_rad_s``[T, J]    measured joint velocities [rad/s]
``observation.tracker_pose``        [T, 4, 7] tracker poses in the robot base frame:
                                              x, y, z [m], qx, qy, qz, qw (NaN: absent)
``observation.tracker_valid``       [T, 4]    tracked (bool)
``observation.grasp_closure``       [T, 2]    measured hand closure 0..1 (NaN: absent)
``observation.bridge_following``    [T]       the bridge was following commands (bool)
``observation.operator_enabled``    [T]       the deadman was held (bool)
``action.joint_position_rad``       [T, J]    commanded positions (joint_command) [rad]
``action.joint_velocity_rad_s``     [T, J]    commanded velocities [rad/s]
``action.grasp_closure``            [T, 2]    commanded closure 0..1 (grasp_command)
``valid``                           [T]       joint state, trackers and command all fresh
=================================== ========= ===========================================

Episodes, in this order of precedence:

1. ``--episodes 0:12.5,20:41``: those time ranges (seconds since the recording's start);
2. the episodes the operator marked (the ``episode`` button, ``OperatorState.episode`` in the
   tracker frames, see :mod:`.episodes`): one file per marked episode, from the frame that
   started it up to (not including) the frame that ended it, its number, gateway run and
   whether both presses were recorded in ``meta.json``;
3. otherwise the whole recording.

Module-level imports stay light: the CLI imports this module to build ``--help``.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from astro_teleop.common.messages import TRACKER_NAMES

if TYPE_CHECKING:
    from astro_teleop.services.recorder.episodes import Episode

TRACKERS = TRACKER_NAMES
HANDS = ("left", "right")
FORMAT = "astro_teleop.episodes"
VERSION = 1


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE.mcap", help="a recording (astro-teleop record)")
    parser.add_argument("--format", choices=["npz"], default="npz", help="output format")
    parser.add_argument("--out", metavar="DIR", help="output folder (default: FILE without .mcap)")
    parser.add_argument("--rate-hz", type=float, default=50.0, help="sample rate [Hz]")
    parser.add_argument(
        "--max-age-ms", type=float, default=100.0, help="older inputs are not valid [ms]"
    )
    parser.add_argument(
        "--episodes",
        metavar="START:END[,...]",
        help="episodes as time ranges since the recording's start [s] (default: the episodes "
        "the operator marked, else all of it)",
    )


def parse_episodes(text: str | None) -> list[tuple[float, float | None]]:
    """``"0:12.5,20:"`` -> ``[(0.0, 12.5), (20.0, None)]``; ConfigError naming the bad one."""
    from astro_teleop.common.config import ConfigError

    if not text:
        return [(0.0, None)]
    out: list[tuple[float, float | None]] = []
    for part in text.split(","):
        start, sep, end = part.partition(":")
        try:
            a = float(start) if start.strip() else 0.0
            b = float(end) if end.strip() else None
        except ValueError:
            raise ConfigError("--episodes", f"{part!r} is not START:END in seconds") from None
        if not sep or (b is not None and b <= a) or a < 0:
            raise ConfigError("--episodes", f"{part!r} is not START:END with 0 <= START < END")
        out.append((a, b))
    return out


@dataclass
class Stream:
    """One key's messages: receive times [ns] and a value per message (rows of ``values``)."""

    t_ns: Any
    values: dict[str, Any]

    def at(self, grid_ns: Any, max_age_ns: int) -> tuple[dict[str, Any], Any]:
        """Sample and hold onto ``grid_ns``: values and freshness of the latest message."""
        import numpy as np

        idx = np.searchsorted(self.t_ns, grid_ns, side="right") - 1
        have = idx >= 0
        safe = np.where(have, idx, 0)
        fresh = have & (grid_ns - self.t_ns[safe] <= max_age_ns) if len(self.t_ns) else have
        out = {}
        for name, v in self.values.items():
            if len(self.t_ns) == 0:
                shape = (len(grid_ns), *v.shape[1:])
                out[name] = np.full(shape, np.nan if v.dtype.kind == "f" else 0, v.dtype)
                continue
            taken = v[safe]
            if taken.dtype.kind == "f":
                taken = taken.copy()
                taken[~have] = np.nan
            else:
                mask = have.reshape(-1, *([1] * (taken.ndim - 1)))
                taken = np.where(mask, taken, np.zeros((), taken.dtype))
            out[name] = taken
        return out, fresh


def _streams(
    recording: Any, root: str, joint_names: list[str]
) -> tuple[dict[str, Stream], list[Episode]]:
    """Decode the four streams an episode is made of (invalid messages left out), and the
    episodes the operator marked in the tracker frames."""
    import numpy as np

    from astro_teleop.common.messages import (
        GraspCommand,
        JointCommand,
        JointState,
        MessageError,
        TrackerFrame,
        decode,
    )
    from astro_teleop.services.recorder.episodes import marked_episodes

    kinds = {
        f"{root}/joint_state": ("state", JointState),
        f"{root}/trackers": ("trackers", TrackerFrame),
        f"{root}/joint_command": ("command", JointCommand),
        f"{root}/grasp_command": ("grasp", GraspCommand),
    }
    rows: dict[str, list[tuple[int, Any]]] = {k: [] for k, _ in kinds.values()}
    for rec in recording.messages(list(kinds)):
        kind, cls = kinds[rec.topic]
        try:
            rows[kind].append((rec.log_time_ns, decode(rec.data, cls)))
        except MessageError:
            continue
    J = len(joint_names)

    def joints(msg: Any, field: str) -> list[float]:
        by_name = dict(zip(msg.names, getattr(msg, field), strict=True))
        return [by_name.get(n, float("nan")) for n in joint_names]

    def hands(grasps: list[Any]) -> list[float]:
        by_side = {g.side: g.closure for g in grasps}
        return [by_side.get(h, float("nan")) for h in HANDS]

    def pose_rows(frame: Any) -> tuple[list[list[float]], list[bool]]:
        by_name = {t.name: t for t in frame.trackers}
        poses, valid = [], []
        for name in TRACKERS:
            t = by_name.get(name)
            if t is None:
                poses.append([float("nan")] * 7)
                valid.append(False)
            else:
                poses.append([*t.pose.position_m, *t.pose.orientation_xyzw])
                valid.append(t.valid)
        return poses, valid

    def stream(kind: str, make: dict[str, Any]) -> Stream:
        items = rows[kind]
        t = np.array([r[0] for r in items], dtype=np.int64)
        values = {}
        for name, (fn, shape, dtype) in make.items():
            data = [fn(m) for _, m in items]
            values[name] = np.array(data, dtype=dtype).reshape(len(items), *shape)
        return Stream(t, values)

    f8 = np.float64
    streams = {
        "state": stream(
            "state",
            {
                "observation.joint_position_rad": (lambda m: joints(m, "position_rad"), (J,), f8),
                "observation.joint_velocity_rad_s": (
                    lambda m: joints(m, "velocity_rad_s"),
                    (J,),
                    f8,
                ),
                "observation.grasp_closure": (lambda m: hands(m.grasps), (2,), f8),
                "observation.bridge_following": (lambda m: m.mode == "following", (), bool),
            },
        ),
        "trackers": stream(
            "trackers",
            {
                "observation.tracker_pose": (lambda m: pose_rows(m)[0], (4, 7), f8),
                "observation.tracker_valid": (lambda m: pose_rows(m)[1], (4,), bool),
                "observation.operator_enabled": (lambda m: m.operator.enabled, (), bool),
            },
        ),
        "command": stream(
            "command",
            {
                "action.joint_position_rad": (lambda m: joints(m, "position_rad"), (J,), f8),
                "action.joint_velocity_rad_s": (lambda m: joints(m, "velocity_rad_s"), (J,), f8),
            },
        ),
        "grasp": stream("grasp", {"action.grasp_closure": (lambda m: hands(m.grasps), (2,), f8)}),
    }
    return streams, marked_episodes(rows["trackers"])


def joint_names_of(recording: Any, root: str) -> list[str]:
    """The joints, in the order of the first recorded joint state (or command)."""
    from astro_teleop.common.messages import JointCommand, JointState, MessageError, decode

    for key, cls in (("joint_state", JointState), ("joint_command", JointCommand)):
        for rec in recording.messages([f"{root}/{key}"]):
            try:
                return list(decode(rec.data, cls).names)
            except MessageError:
                continue
    return []


def export_npz(
    recording: Any,
    out_dir: Path,
    rate_hz: float,
    max_age_ms: float,
    episodes: list[tuple[float, float | None]] | None = None,
) -> dict[str, Any]:
    """Write the episodes and ``meta.json``; returns the metadata written.

    Args:
        episodes: time ranges [s since the recording's start] (``None`` for no end); None:
            the operator's marked episodes if the recording has any, else all of it.
    """
    import numpy as np

    from astro_teleop.services.recorder.static_info import META_RECORDING, META_SOFTWARE

    meta_in = recording.metadata()
    root = meta_in.get(META_RECORDING, {}).get("key_root", "astro_teleop/astro")
    names = joint_names_of(recording, root)
    streams, marks = _streams(recording, root, names)
    starts = [s.t_ns[0] for s in streams.values() if len(s.t_ns)]
    ends = [s.t_ns[-1] for s in streams.values() if len(s.t_ns)]
    if not starts:
        raise ValueError("the recording holds none of joint_state, trackers, joint_command")
    t0, t_last = min(starts), max(ends)
    period_ns = round(1e9 / rate_hz)
    max_age_ns = int(max_age_ms * 1e6)
    # (first, end [ns], end included, what meta.json says of it)
    ranges: list[tuple[int, int, bool, dict[str, Any]]] = []
    if episodes is not None:
        cut_by = "time_ranges"
        for a, b in episodes:
            last = t_last if b is None else min(t_last, t0 + int(b * 1e9))
            ranges.append((t0 + int(a * 1e9), last, True, {"episode": None}))
    elif marks:
        cut_by = "operator_marks"
        for m in marks:
            marked = {
                "episode": m.episode,
                "marked_start_s": (m.start_ns - t0) * 1e-9,
                "marked_end_s": (m.end_ns - t0) * 1e-9,
                "source": m.source,
                "run_id": m.run_id,
                "start_observed": m.start_observed,
                "end_observed": m.end_observed,
            }
            ranges.append((m.start_ns, m.end_ns, not m.end_observed, marked))
    else:
        cut_by = "whole_recording"
        ranges.append((t0, t_last, True, {"episode": None}))
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for i, (first, last, included, about) in enumerate(ranges):
        grid = np.arange(first, last + 1 if included else last, period_ns, dtype=np.int64)
        a = (first - t0) * 1e-9
        arrays: dict[str, Any] = {"time_s": (grid - t0) * 1e-9}
        fresh = {}
        for kind, s in streams.items():
            values, fresh[kind] = s.at(grid, max_age_ns)
            arrays.update(values)
        arrays["valid"] = fresh["state"] & fresh["trackers"] & fresh["command"]
        name = f"episode_{i:03d}.npz"
        np.savez_compressed(out_dir / name, **arrays)
        written.append(
            {
                "file": name,
                "start_s": float(arrays["time_s"][0]) if len(grid) else a,
                "end_s": float(arrays["time_s"][-1]) if len(grid) else a,
                "samples": len(grid),
                "valid_samples": int(arrays["valid"].sum()),
                **about,
            }
        )
    meta = {
        "format": FORMAT,
        "version": VERSION,
        "source": str(recording.path),
        "rate_hz": rate_hz,
        "max_age_ms": max_age_ms,
        "joint_names": names,
        "trackers": list(TRACKERS),
        "tracker_pose_layout": ["x_m", "y_m", "z_m", "qx", "qy", "qz", "qw"],
        "hands": list(HANDS),
        "frame": "robot_base",
        "episodes_from": cut_by,
        "episodes": written,
        "software": meta_in.get(META_SOFTWARE, {}),
        "arrays": {k: list(v.shape[1:]) for k, v in arrays.items()} if written else {},
    }
    (out_dir / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    return meta


def run(args: argparse.Namespace) -> int:
    """Exit codes: 0 written, 1 unreadable or empty recording, 2 bad arguments."""
    from astro_teleop.common.config import ConfigError
    from astro_teleop.services.recorder.reader import RecordingError, RecordingFile

    if not args.rate_hz > 0:
        raise ConfigError("--rate-hz", f"must be > 0, got {args.rate_hz}")
    episodes = parse_episodes(args.episodes) if args.episodes else None
    try:
        recording = RecordingFile(args.file)
        out = Path(args.out) if args.out else Path(args.file).with_suffix("")
        meta = export_npz(recording, out, args.rate_hz, args.max_age_ms, episodes)
    except (RecordingError, ValueError) as exc:
        print(f"astro-teleop export: {exc}", file=sys.stderr)
        return 1
    for e in meta["episodes"]:
        number = f"episode {e['episode']}: " if e["episode"] is not None else ""
        print(
            f"{out / e['file']}: {number}{e['samples']} samples at {args.rate_hz:g} Hz "
            f"({e['start_s']:.2f}..{e['end_s']:.2f} s, {e['valid_samples']} valid)"
        )
    return 0
