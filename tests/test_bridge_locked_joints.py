"""The bridge with a robot whose TOML locks joints: ``joint_state`` carries the active joints
only, commands over them are followed, and the simulated driver holds the locked joints of the
full hardware vector at their locked positions."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers_bridge import bridge_rig, joint_command
from robot_variants import twin7_variant

from astro_teleop.common.robot_model import RobotModel, load_robot
from astro_teleop.services.robot_bridge.drivers.sim_astro import SimAstro


@pytest.fixture(scope="module")
def locked(tmp_path_factory: pytest.TempPathFactory) -> RobotModel:
    folder: Path = tmp_path_factory.mktemp("twin7_bridge")
    return load_robot(twin7_variant(folder, lock_waist_roll_rad=0.1, floating_base=True))


def test_joint_state_names_are_the_active_joints_and_locked_ones_are_held(
    locked: RobotModel,
) -> None:
    with bridge_rig(robot_model=locked) as rig:
        first = rig.states.latest()
        assert first.names == locked.joint_names
        assert "waist_roll" not in first.names and len(first.position_rad) == locked.nv
        driver = rig.bridge.driver
        assert isinstance(driver, SimAstro)
        roll = list(rig.spec.hardware_joint_names).index("waist_roll")
        target = np.array(first.position_rad)
        target[rig.spec.index["l_elbow"]] += 0.3
        target[rig.spec.index["waist_yaw"]] += 0.2
        seq, pause, t_end = 0, threading.Event(), time.monotonic() + 5.0
        held = []
        while time.monotonic() < t_end:
            rig.send(joint_command(rig.spec, target, seq))
            seq += 1
            pause.wait(0.004)
            held.append(driver.hardware_positions()[roll])
            last = rig.states.latest()
            if seq > 50 and np.max(np.abs(np.array(last.position_rad) - target)) < 1e-3:
                break
        last = rig.states.latest()
    assert last.mode == "following" and last.names == locked.joint_names
    np.testing.assert_allclose(last.position_rad, target, atol=5e-3)
    assert held and set(held) == {0.1}  # the locked joint never moved
