"""``astro-teleop robot``: what a robot config means, as the services will use it.

Prints the robot's joints (limits), each operator joint set (what ``OperatorState.engaged_sets``
names) with the tasks it engages, their trackers and the joints they may move, the grasp types,
the checked collision pairs and the ignored ones with the reason of each. Everything is derived
from the loaded :class:`RobotModel`, so it is what the IK server and the bridge run with.
"""

from __future__ import annotations

import argparse
from typing import get_args

from astro_teleop.common.messages import JointSetName
from astro_teleop.common.robot_model import RobotModel, builtin_robot_config, load_robot


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--robot-config",
        metavar="TOML",
        help="robot config TOML (default: the built-in Astro config)",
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
    lines += ["", f"grasp types: {', '.join(cfg.grasp_types)}"]
    lines += ["", f"collision pairs checked: {len(robot.collision_pairs)}"]
    lines += [f"  {a} - {b}" for a, b in robot.collision_pairs]
    lines += ["", f"collision pairs ignored: {len(robot.ignored_pairs)}"]
    lines += [f"  {p.a} - {p.b}: {p.reason}" for p in robot.ignored_pairs]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    path = args.robot_config or builtin_robot_config("astro")
    print(describe(load_robot(path)))
    return 0
