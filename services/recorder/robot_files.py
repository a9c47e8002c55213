"""The robot a recording was made with, from its attachments (``robot/<config>.toml`` + URDF)."""

from __future__ import annotations

from pathlib import Path, PurePosixPath

from astro_teleop.services.recorder.reader import RecordingError, RecordingFile
from astro_teleop.services.recorder.static_info import META_ROBOT


def extract_robot(recording: RecordingFile, into: Path) -> Path:
    """Write the recorded robot config and URDF under ``into``; returns the config's path.

    The URDF keeps its path relative to the config (as the config names it), so the config
    loads unchanged; ``..`` segments are given room by nesting the config deep enough.
    """
    meta = recording.metadata().get(META_ROBOT)
    if meta is None:
        raise RecordingError(f"{recording.path}: no {META_ROBOT} metadata (not a recorder file?)")
    files = recording.attachments()
    config_name, urdf_name = meta["config_attachment"], meta["urdf_attachment"]
    for name in (config_name, urdf_name):
        if name not in files:
            raise RecordingError(f"{recording.path}: attachment {name!r} is missing")
    urdf_rel = PurePosixPath(urdf_name).relative_to(PurePosixPath(config_name).parent)
    depth = sum(1 for part in urdf_rel.parts if part == "..")
    config_dir = into.joinpath(*[f"d{i}" for i in range(depth)], "robot")
    config_path = config_dir / PurePosixPath(config_name).name
    urdf_path = (config_dir / urdf_rel).resolve()
    for path, name in ((config_path, config_name), (urdf_path, urdf_name)):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(files[name])
    return config_path
