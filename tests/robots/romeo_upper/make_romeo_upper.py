"""Write ``romeo_upper.urdf`` and ``romeo_upper.srdf`` beside this file from the Romeo model
of the ``example-robot-data`` package (PyPI, ``dev`` extra): Romeo's upper body, with the
legs and fingers turned into fixed joints (at 0) and mesh URIs made absolute.

Romeo's finger joints have a zero velocity limit and its legs are no teleoperated joint set;
the robot loader takes only 1-DoF joints with a positive velocity limit and has no joint
locking, so they are fixed here. Every collision mesh is kept (legs and fingers included):
the config (``romeo_upper.toml``) reads them as convex hulls.

Run:  python tests/robots/romeo_upper/make_romeo_upper.py   (the benchmark and tests call
:func:`ensure_romeo_upper`, which writes the files when they are missing or stale).
"""

from __future__ import annotations

import importlib.metadata
import xml.etree.ElementTree as ET
from pathlib import Path

HERE = Path(__file__).resolve().parent
FIXED_PREFIXES = (
    "LHip",
    "RHip",
    "LKnee",
    "RKnee",
    "LAnkle",
    "RAnkle",
    "LFinger",
    "RFinger",
    "LThumb",
    "RThumb",
    "LHand",
    "RHand",
)
"""Joints (by name prefix) turned into fixed joints."""


def romeo_description_dir() -> Path:
    """``.../cmeel.prefix/share/example-robot-data/robots/romeo_description`` (installed)."""
    dist = importlib.metadata.distribution("example-robot-data")
    path = Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))
    return path / "romeo_description"


def ensure_romeo_upper() -> Path:
    """Write the URDF and SRDF if missing or older than the installed Romeo; returns the
    config TOML's path."""
    source = romeo_description_dir()
    urdf_in = source / "urdf" / "romeo.urdf"
    urdf_out = HERE / "romeo_upper.urdf"
    srdf_out = HERE / "romeo_upper.srdf"
    fresh = urdf_out.is_file() and urdf_out.stat().st_mtime >= urdf_in.stat().st_mtime
    if not (fresh and srdf_out.is_file()):
        share = source.parents[2]  # .../cmeel.prefix/share
        tree = ET.parse(urdf_in)
        for joint in tree.getroot().iter("joint"):
            if joint.get("name", "").startswith(FIXED_PREFIXES):
                joint.set("type", "fixed")
        for mesh in tree.getroot().iter("mesh"):
            uri = mesh.get("filename", "")
            if uri.startswith("package://"):
                mesh.set("filename", str(share / uri.removeprefix("package://")))
        tree.write(urdf_out, encoding="unicode", xml_declaration=True)
        srdf_out.write_text((source / "srdf" / "romeo.srdf").read_text())
    return HERE / "romeo_upper.toml"


if __name__ == "__main__":
    print(ensure_romeo_upper())
