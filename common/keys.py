"""The Zenoh key-expression layout, namespaced by a prefix and a robot id.

``<prefix>/<robot>/trackers``          TrackerFrame   gateway -> ik
``<prefix>/<robot>/joint_state``       JointState     bridge  -> ik, preview
``<prefix>/<robot>/joint_command``     JointCommand   ik      -> bridge
``<prefix>/<robot>/grasp_command``     GraspCommand   ik      -> bridge
``<prefix>/<robot>/ik/preview``        IkPreview      ik      -> preview
``<prefix>/<robot>/camera/<name>``     CameraFrame    bridge  -> gateway, preview, recorder
``<prefix>/<robot>/<service>/diagnostics``  Diagnostics  each service -> monitoring, preview
``<prefix>/<robot>/alive/<service>``   liveliness token of each running service

The default prefix is ``astro_teleop``; one Zenoh network can carry several robots (and later
several operators, recorders and access-control rules per key) by robot id.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

_SEGMENT = re.compile(r"^[A-Za-z0-9_\-]+$")

SERVICES = ("gateway", "ik", "bridge", "preview")


@dataclass(frozen=True)
class Keys:
    """Key expressions of one robot. ``prefix`` may have several ``/``-separated segments."""

    prefix: str = "astro_teleop"
    robot: str = "astro"

    def __post_init__(self) -> None:
        for seg in [*self.prefix.split("/"), self.robot]:
            if not _SEGMENT.match(seg):
                raise ValueError(
                    f"invalid key segment {seg!r}: use letters, digits, '_' or '-' "
                    "(no '*', '$', '#', '?' or empty segments)"
                )

    @property
    def root(self) -> str:
        return f"{self.prefix}/{self.robot}"

    @property
    def trackers(self) -> str:
        return f"{self.root}/trackers"

    @property
    def joint_state(self) -> str:
        return f"{self.root}/joint_state"

    @property
    def joint_command(self) -> str:
        return f"{self.root}/joint_command"

    @property
    def grasp_command(self) -> str:
        return f"{self.root}/grasp_command"

    @property
    def ik_preview(self) -> str:
        return f"{self.root}/ik/preview"

    def camera(self, name: str) -> str:
        """The JPEG frames of the robot's camera ``name`` (``head``...), one key per camera."""
        if not _SEGMENT.match(name):
            raise ValueError(
                f"invalid camera name {name!r}: use letters, digits, '_' or '-' (one key segment)"
            )
        return f"{self.root}/camera/{name}"

    @property
    def all_cameras(self) -> str:
        return f"{self.root}/camera/*"

    def diagnostics(self, service: str) -> str:
        return f"{self.root}/{service}/diagnostics"

    @property
    def all_diagnostics(self) -> str:
        return f"{self.root}/*/diagnostics"

    def alive(self, service: str) -> str:
        return f"{self.root}/alive/{service}"

    @property
    def all_alive(self) -> str:
        return f"{self.root}/alive/*"
