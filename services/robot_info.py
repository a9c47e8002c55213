"""``astro-teleop robot``: what a robot config means, as the services will use it.

Prints the robot's joints (limits), each operator joint set (what ``OperatorState.engaged_sets``
names) with the tasks it engages, their trackers and the joints they may move, the grasp types,
the checked collision pairs and the ignored ones with the reason of each. Everything is derived
from the loaded :class:`RobotModel`, so it is what the IK server and the bridge run with.

``astro-teleop robot pairs ROBOT.toml [--samples N] [--write]`` proposes the ignore list the
way MoveIt's setup assistant does (adjacent, in contact at neutral, always and never in contact
over ``N`` seeded random in-limit postures: ``collision_pairs.propose_ignore``),
prints it with the reasons and, with ``--write``, merges it into the TOML's ``[collision]
ignore`` list (only that key is rewritten; the rest of the file is kept byte for byte).
"""

from __future__ import annotations

import argparse
import re
import time
import tomllib
from pathlib import Path
from typing import get_args

from astro_teleop.common.collision_pairs import ProposedPair, propose_ignore
from astro_teleop.common.config import ConfigError
from astro_teleop.common.messages import JointSetName
from astro_teleop.common.robot_model import RobotModel, load_robot, resolve_robot_config

PAIR_SAMPLES = 2000
"""Default random postures of ``robot pairs`` (MoveIt's is 10 000; 2 000 runs in seconds)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--robot-config",
        metavar="TOML",
        help="robot config TOML or built-in robot name (default: the built-in Astro config)",
    )
    sub = parser.add_subparsers(dest="robot_command", metavar="SUBCOMMAND")
    pairs = sub.add_parser(
        "pairs",
        help="propose the collision ignore list (MoveIt's rules) and optionally write it",
        description="Propose the [collision] ignore list the way MoveIt's setup assistant "
        "does: adjacent, in contact at neutral, always and never in contact over random "
        "in-limit postures.",
    )
    pairs.add_argument("config", metavar="ROBOT.toml", help="robot config TOML")
    pairs.add_argument(
        "--samples",
        type=int,
        default=PAIR_SAMPLES,
        help=f"random in-limit postures (default {PAIR_SAMPLES}; MoveIt uses 10000)",
    )
    pairs.add_argument(
        "--write", action="store_true", help="merge the proposal into [collision] ignore"
    )


def describe(robot: RobotModel) -> str:
    """The robot config as text: joints, operator joint sets, grasp types, collision pairs."""
    cfg = robot.config
    lines = [f"robot {cfg.name}: {robot.nv} joints, base frame {cfg.base_frame}", "", "joints:"]
    for i, name in enumerate(robot.joint_names):
        lines.append(
            f"  {name}: [{robot.q_lower[i]:+.3f}, {robot.q_upper[i]:+.3f}] rad, "
            f"{robot.v_max[i]:.2f} rad/s"
        )
    lines += ["", "operator joint sets (OperatorState.engaged_sets):"]
    for group in get_args(JointSetName):
        tasks = [(n, t) for n, t in cfg.tasks.items() if t.group == group]
        if not tasks:
            lines.append(f"  {group}: (none on this robot)")
            continue
        joints = sorted(
            {j for _, t in tasks for j in cfg.joint_sets[t.joint_set]},
            key=robot.joint_names.index,
        )
        lines.append(f"  {group}: {', '.join(joints)}")
        for name, t in tasks:
            lines.append(
                f"    task {name} ({t.type}): tracker {t.tracker or '-'}, frame {t.frame}, "
                f"joint set {t.joint_set}"
            )
    if robot.locked_positions:
        locked = ", ".join(f"{j} at {v:+.3f}" for j, v in robot.locked_positions.items())
        lines += ["", f"locked joints ({len(robot.locked_positions)}): {locked}"]
    if cfg.frames:
        lines += ["", "extra frames:"]
        lines += [
            f"  {n}: on {f.parent}, xyz {f.xyz} m, rpy {f.rpy} rad" for n, f in cfg.frames.items()
        ]
    frames = ", ".join(f"{t} -> {f}" for t, f in robot.tracker_frames.items())
    lines += ["", f"tracker frames: {frames}; first-person frame: {robot.first_person_frame}"]
    lines += ["", f"grasp types: {', '.join(cfg.grasp_types)}"]
    lines += ["", f"collision pairs checked: {len(robot.collision_pairs)}"]
    lines += [f"  {a} - {b}" for a, b in robot.collision_pairs]
    lines += ["", f"collision pairs ignored: {len(robot.ignored_pairs)}"]
    lines += [f"  {p.a} - {p.b}: {p.reason}" for p in robot.ignored_pairs]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if getattr(args, "robot_command", None) == "pairs":
        return run_pairs(Path(args.config), args.samples, args.write)
    path = resolve_robot_config(args.robot_config or "")
    print(describe(load_robot(path)))
    return 0


def run_pairs(config_path: Path, samples: int, write: bool) -> int:
    """``robot pairs``: print the proposed ignore list; with ``write``, merge it into the TOML."""
    if samples < 0:
        raise ConfigError("--samples", f"must be >= 0, got {samples}")
    robot = load_robot(config_path, choose_pairs=False)
    t0 = time.perf_counter()
    proposed, kept = propose_ignore(
        robot.model,
        robot.collision_model,
        robot.q_neutral,
        robot.q_lower,
        robot.q_upper,
        samples,
    )
    elapsed = time.perf_counter() - t0
    print(
        f"robot {robot.config.name}: {len(proposed) + kept} link pairs, {len(proposed)} proposed "
        f"to ignore, {kept} to check ({samples} samples, {elapsed:.1f} s)"
    )
    for p in proposed:
        print(f"  {p.a} - {p.b}: {p.reason}")
    if write:
        added = write_ignore(config_path, proposed)
        print(f"wrote {added} new entries to [collision] ignore of {config_path}")
    return 0


def write_ignore(config_path: Path, proposed: list[ProposedPair]) -> int:
    """Merge ``proposed`` into the ``ignore`` key of the TOML's ``[collision]`` table; returns
    how many entries were added. Existing entries are kept first (and not duplicated); only
    that key's text changes (inserted below ``[collision]``, or a table appended, if absent).

    Raises:
        ConfigError: ``collision.ignore`` if the file keeps it where it cannot be rewritten
            (an inline ``collision = {...}`` table) or the rewrite would not parse back.
    """
    text = config_path.read_text()
    before = tomllib.loads(text)
    collision = before.get("collision", {})
    existing = [list(e) for e in collision.get("ignore", [])]
    known = {frozenset(e[:2]) for e in existing}
    new = [[p.a, p.b, p.reason] for p in proposed if frozenset((p.a, p.b)) not in known]
    entries = existing + new
    block = "ignore = [\n" + "".join(f"  {_toml_array(e)},\n" for e in entries) + "]\n"
    header = re.search(r"^\[collision\][ \t]*(#.*)?$", text, flags=re.MULTILINE)
    if "collision" in before and header is None:
        raise ConfigError(
            "collision.ignore", "only a [collision] table header can be rewritten, not inline"
        )
    if header is None:
        out = text.rstrip("\n") + "\n\n[collision]\n" + block
    else:
        start = header.end() + 1
        nxt = re.search(r"^\[", text[start:], flags=re.MULTILINE)
        end = start + nxt.start() if nxt else len(text)
        body = text[start:end]
        key = re.search(r"^ignore[ \t]*=[ \t]*\[", body, flags=re.MULTILINE)
        if key is None:
            body = block + body
        else:
            close = _array_end(body, key.end() - 1)
            tail = body[close + 1 :].split("\n", 1)
            body = body[: key.start()] + block + (tail[1] if len(tail) > 1 else "")
        out = text[:start] + body + text[end:]
    after = tomllib.loads(out)
    after_collision = dict(after.get("collision", {}))
    if (
        [list(e) for e in after_collision.pop("ignore")] != entries
        or {k: v for k, v in after.items() if k != "collision"}
        != {k: v for k, v in before.items() if k != "collision"}
        or after_collision != {k: v for k, v in collision.items() if k != "ignore"}
    ):
        raise ConfigError("collision.ignore", "the rewrite changed other keys; file left as is")
    config_path.write_text(out)
    return len(new)


def _toml_array(items: list[str]) -> str:
    """A TOML array of basic strings."""
    quoted = ('"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"' for s in items)
    return "[" + ", ".join(quoted) + "]"


def _array_end(text: str, open_index: int) -> int:
    """Index of the ``]`` closing the TOML array opened at ``open_index`` (strings and
    comments skipped)."""
    depth, i, quote = 0, open_index, ""
    while i < len(text):
        ch = text[i]
        if quote:
            if ch == "\\" and quote == '"':
                i += 1
            elif ch == quote:
                quote = ""
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            i = text.find("\n", i)
            if i < 0:
                break
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
            if depth == 0:
                return i
        i += 1
    raise ConfigError("collision.ignore", "unterminated array")
