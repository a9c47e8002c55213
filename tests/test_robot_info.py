"""``astro-teleop robot`` prints what the services run with: joints, operator joint sets, pairs."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from stackutil import CLI

from astro_teleop.common.robot_model import builtin_robot_config, load_robot

TWIN7 = Path(__file__).parent / "robots" / "twin7" / "twin7.toml"


@pytest.mark.parametrize("config", [None, TWIN7], ids=["astro", "twin7"])
def test_robot_info_lists_each_operator_joint_set_with_its_joints(config: Path | None) -> None:
    args = [*CLI, "robot", *(["--robot-config", str(config)] if config else [])]
    out = subprocess.run(args, capture_output=True, text=True, timeout=120, check=True).stdout
    robot = load_robot(config or builtin_robot_config("astro"))
    cfg = robot.config
    listed = {
        line.split(":")[0].strip(): line.split(":", 1)[1].strip()
        for line in out.split("operator joint sets")[1].split("grasp types")[0].splitlines()
        if line.startswith("  ") and not line.startswith("    ")
    }
    groups = {t.group for t in cfg.tasks.values() if t.group}
    assert groups <= listed.keys()
    for group in groups:
        joints = {
            j for t in cfg.tasks.values() if t.group == group for j in cfg.joint_sets[t.joint_set]
        }
        assert set(listed[group].split(", ")) == joints, group
    assert f"collision pairs checked: {len(robot.collision_pairs)}" in out
    assert f"grasp types: {', '.join(cfg.grasp_types)}" in out
    for name in robot.joint_names:
        assert f"  {name}: [" in out
