"""What gets installed: one distinct top-level package, every subpackage and its data files."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_installs_only_astro_teleop_with_all_subpackages_and_data(tmp_path: Path) -> None:
    build = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            str(tmp_path),
            str(ROOT),
        ],
        check=True,
        capture_output=True,
        text=True,
        timeout=240,
    )
    # A quiet install: the project's own packaging raises no setuptools warning.
    noisy = [
        line
        for line in (build.stdout + build.stderr).splitlines()
        if "Warning" in line or "!!" in line
    ]
    assert not noisy, "\n".join(noisy)
    (wheel,) = tmp_path.glob("astro_teleop-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert top == {"astro_teleop"}, top
    for folder in ("common", "services"):
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.relative_to(ROOT).as_posix()
            assert f"astro_teleop/{rel}" in names, f"{rel} is not packaged"
    for data in [
        *(ROOT / "common" / "robots").rglob("*.urdf"),
        *(ROOT / "common" / "robots").rglob("*.toml"),
        *(ROOT / "services").rglob("*.toml"),
        *(ROOT / "services" / "tracker_gateway" / "webxr").glob("*"),
    ]:
        rel = data.relative_to(ROOT).as_posix()
        assert f"astro_teleop/{rel}" in names, f"{rel} is not packaged"
