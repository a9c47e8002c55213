"""Shared pytest fixtures. IK fixtures carry an ``ik_`` prefix."""

from __future__ import annotations

from pathlib import Path

import pytest

from astro_teleop.common.robot_model import RobotModel, builtin_robot_config, load_robot

# The IK's compiled kernels are built (or loaded from numba's cache) at import: doing it here,
# once, before any test starts services, keeps a fresh checkout's ~8 s compile out of every
# service's start-up timing.
from astro_teleop.services.ik_server.ik import kernels as _ik_kernels  # noqa: F401

IK_TEST_ROBOTS = Path(__file__).resolve().parent / "robots"


@pytest.fixture(scope="session")
def ik_astro() -> RobotModel:
    """The shipped 17-DoF Astro model."""
    return load_robot(builtin_robot_config("astro"))


@pytest.fixture(scope="session")
def ik_twin7() -> RobotModel:
    """Test robot of another shape: 3-DoF waist, 2-DoF neck, 7-DoF arms, offset base frame."""
    return load_robot(IK_TEST_ROBOTS / "twin7" / "twin7.toml")
