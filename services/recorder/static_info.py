"""What makes a recording self-contained: the robot files, the calibration, the software.

- Attachments: the robot config TOML (``robot/<name>.toml``) and its URDF
  (``robot/<urdf path as the TOML gives it>``, or ``robot/dist/<distribution>/<path>`` for a
  ``dist://`` URDF), byte for byte. Mesh files are not attached (the built-in robots use
  primitive collision shapes; a ``dist://`` robot's meshes are its installed distribution's,
  whose name and version ``astro_teleop.robot`` lists as ``urdf_distribution``).
- Metadata ``astro_teleop.recording``: key root, robot id, who recorded and when.
- Metadata ``astro_teleop.software``: this package's version, git commit and a SHA-256 of its
  Python sources (all of them, and the IK's: ``services/ik_server`` and ``common``; a commit
  does not tell uncommitted edits apart), Python and the libraries the IK's results depend on
  (pin, coal, piqp, numpy...), as installed where the recorder runs (run the recorder beside
  the IK to capture the IK's).
- Metadata ``astro_teleop.calibration``: the gateway's calibration file as found on this
  machine (``json``: its text), or ``status: none`` and where it was looked for. By default
  the recorder looks where the gateway writes it, ``calibration-<robot config name>.json``
  (``tracker_gateway.calibration.default_calibration_path``).
"""

from __future__ import annotations

import importlib.metadata
import platform
import subprocess
import sys
import tomllib
from pathlib import Path, PurePosixPath

from astro_teleop.common.messages import SCHEMA_VERSION, now_ns
from astro_teleop.services.recorder.session_file import Attachment, StaticInfo

META_RECORDING = "astro_teleop.recording"
META_SOFTWARE = "astro_teleop.software"
META_CALIBRATION = "astro_teleop.calibration"
META_ROBOT = "astro_teleop.robot"
META_GAPS = "astro_teleop.gaps"
META_RECORDER = "astro_teleop.recorder"
ROBOT_ATTACHMENT_DIR = "robot"
DISTRIBUTIONS = (
    "astro-teleop",
    "eclipse-zenoh",
    "msgpack",
    "mcap",
    "numpy",
    "pin",
    "coal",
    "piqp",
    "qpsolvers",
)
"""Installed versions recorded in ``astro_teleop.software``."""


def _git(*args: str) -> str:
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "-C", str(here), *args], capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


IK_SOURCES = ("services/ik_server", "common")
"""The code a re-run's result depends on, below the package root (``sources_ik_sha256``)."""


def source_digest(parts: tuple[str, ...] | None = None) -> str:
    """SHA-256 of the package's Python sources (their paths and bytes), or of those under
    ``parts``: tells two trees apart where the git commit cannot (uncommitted edits)."""
    import hashlib

    import astro_teleop.common
    import astro_teleop.services

    roots = {
        "common": Path(astro_teleop.common.__file__).resolve().parent,
        "services": Path(astro_teleop.services.__file__).resolve().parent,
    }
    h = hashlib.sha256()
    for top, root in sorted(roots.items()):
        for path in sorted(root.rglob("*.py")):
            rel = f"{top}/{path.relative_to(root).as_posix()}"
            if parts is not None and not any(rel.startswith(p) for p in parts):
                continue
            h.update(rel.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def software_versions() -> dict[str, str]:
    """Versions of everything a re-run's result depends on (``unknown`` where not found)."""
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for dist in DISTRIBUTIONS:
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "not installed"
    commit = _git("rev-parse", "HEAD")
    out["git_commit"] = commit
    if commit != "unknown":
        out["git_dirty"] = "yes" if _git("status", "--porcelain", "--untracked-files=no") else "no"
    out["sources_sha256"] = source_digest()
    out["sources_ik_sha256"] = source_digest(IK_SOURCES)
    out["schema_version"] = str(SCHEMA_VERSION)
    return out


def robot_name(config_path: Path) -> str:
    """The ``name`` of a robot config TOML (what the gateway names its calibration file by)."""
    return str(tomllib.loads(config_path.read_text()).get("name", ""))


def robot_attachments(config_path: Path) -> tuple[list[Attachment], dict[str, str]]:
    """The robot config TOML and its URDF as attachments, and the ``astro_teleop.robot``
    metadata naming them.

    The URDF is found as the robot loader finds it (``robot_model.resolve_config_path``): relative
    to the TOML, or ``dist://<distribution>/<path>`` in an installed Python distribution. A
    relative URDF is attached as ``robot/<path as the TOML gives it>`` (so the extracted
    config loads unchanged); a ``dist://`` one as ``robot/dist/<distribution>/<path>``, a copy
    of what was used (the extracted config still names the installed file).

    Raises:
        ConfigError: key ``urdf``, if the TOML names a distribution that is not installed.
        OSError: if the TOML or the URDF cannot be read.
    """
    from astro_teleop.common.robot_model import resolve_config_path  # pinocchio: only here

    text = config_path.read_bytes()
    data = tomllib.loads(text.decode())
    urdf = str(data.get("urdf", ""))
    urdf_path = resolve_config_path(config_path.parent, Path(urdf), "urdf")
    dist = ""
    if urdf.startswith("dist:"):
        urdf_rel = PurePosixPath("dist", urdf.removeprefix("dist:").lstrip("/"))
        dist = urdf_rel.parts[1]
        dist = f"{dist} {importlib.metadata.version(dist)}"
    else:
        urdf_rel = PurePosixPath(Path(urdf).as_posix())
    config_name = f"{ROBOT_ATTACHMENT_DIR}/{config_path.name}"
    urdf_name = f"{ROBOT_ATTACHMENT_DIR}/{urdf_rel}"
    t = now_ns()
    attachments = [
        Attachment(config_name, "application/toml", text, t),
        Attachment(urdf_name, "application/xml", urdf_path.read_bytes(), t),
    ]
    meta = {
        "name": str(data.get("name", "")),
        "config_attachment": config_name,
        "urdf_attachment": urdf_name,
        "config_path": str(config_path),
        "urdf_path": str(urdf_path),
    }
    if dist:
        meta["urdf_distribution"] = dist
    return attachments, meta


def calibration_metadata(path: Path) -> dict[str, str]:
    """The calibration file's text, or why there is none."""
    if not path.is_file():
        return {"status": "none", "path": str(path)}
    return {"status": "found", "path": str(path), "json": path.read_text()}


def build_static_info(
    root: str, robot_id: str, source: str, robot_config: Path, calibration: Path
) -> StaticInfo:
    """Attachments and metadata every file of this recording starts with."""
    attachments, robot_meta = robot_attachments(robot_config)
    versions = software_versions()
    return StaticInfo(
        attachments=attachments,
        metadata={
            META_RECORDING: {
                "key_root": root,
                "robot_id": robot_id,
                "recorder": source,
                "started_ns": str(now_ns()),
                "schema_version": str(SCHEMA_VERSION),
            },
            META_SOFTWARE: versions,
            META_ROBOT: robot_meta,
            META_CALIBRATION: calibration_metadata(calibration),
        },
        library=f"astro-teleop/{versions['astro-teleop']} mcap-python/{versions['mcap']}",
    )
