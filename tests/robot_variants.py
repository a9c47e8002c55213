"""Variants of the test robot twin7 written to a temporary folder: locked joints, a floating
base, extra frames (robot TOML keys ``joints.locked``, ``frames``)."""

from __future__ import annotations

from pathlib import Path

TWIN7_DIR = Path(__file__).resolve().parent / "robots" / "twin7"
TWIN7_TOML = TWIN7_DIR / "twin7.toml"

FLOATING_ROOT = """  <link name="odom"/>
  <joint name="root_joint" type="floating">
    <parent link="odom"/>
    <child link="world_link"/>
  </joint>
"""
"""A floating root joint above twin7's root link (Pinocchio reads it as a free-flyer)."""


def twin7_variant(
    folder: Path,
    *,
    lock_waist_roll_rad: float | None = None,
    floating_base: bool = False,
    extra_toml: str = "",
) -> Path:
    """Write ``folder/twin7.toml`` (and its URDF) and return the TOML's path.

    Args:
        folder: where to write.
        lock_waist_roll_rad: lock ``waist_roll`` at this neutral position [rad] (its joint set
            and posture task go).
        floating_base: insert a ``floating`` root joint in the URDF.
        extra_toml: appended to the TOML (extra frames, tasks).
    """
    urdf = (TWIN7_DIR / "twin7.urdf").read_text()
    if floating_base:
        head, sep, tail = urdf.partition('  <link name="world_link">')
        urdf = head + FLOATING_ROOT + sep + tail
    (folder / "twin7.urdf").write_text(urdf)
    toml = TWIN7_TOML.read_text()
    if lock_waist_roll_rad is not None:
        toml = toml.replace('waist_roll = ["waist_roll"]\n', "")
        head, _, tail = toml.partition("[tasks.waist_roll_hold]")
        toml = head + tail.split("\n\n", 1)[1]
        toml = toml.replace("[neutral]\n", f"[neutral]\nwaist_roll = {lock_waist_roll_rad}\n")
        toml = toml.replace("[neutral]", '[joints]\nlocked = ["waist_roll"]\n\n[neutral]', 1)
    path = folder / "twin7.toml"
    path.write_text(toml + "\n" + extra_toml)
    return path
