"""The recorder's robot files: a ``dist://`` URDF is attached and extracted, and the calibration
file it stores is the one the gateway writes (named by the robot config's ``name``)."""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

import pytest

from astro_teleop.common.config import load_toml
from astro_teleop.common.robot_model import load_robot
from astro_teleop.services.recorder.config import RecorderConfig
from astro_teleop.services.recorder.reader import RecordingFile
from astro_teleop.services.recorder.record import calibration_file
from astro_teleop.services.recorder.robot_files import extract_robot
from astro_teleop.services.recorder.session_file import SessionFile
from astro_teleop.services.recorder.static_info import build_static_info, robot_attachments
from astro_teleop.services.tracker_gateway.config import GatewayConfig
from astro_teleop.services.tracker_gateway.gateway import TrackerGateway

ROBOTS = Path(__file__).resolve().parent / "robots"
ROMEO = ROBOTS / "romeo_upper" / "romeo_upper.toml"
TWIN7 = ROBOTS / "twin7" / "twin7.toml"


def test_a_dist_urdf_is_attached_from_the_installed_distribution() -> None:
    robot = load_robot(ROMEO)
    attachments, meta = robot_attachments(ROMEO)
    files = {a.name: a.data for a in attachments}
    urdf_name = (
        "robot/dist/example-robot-data/cmeel.prefix/share/example-robot-data/robots/"
        "romeo_description/urdf/romeo.urdf"
    )
    assert meta["urdf_attachment"] == urdf_name
    assert files[urdf_name] == robot.urdf_path.read_bytes()
    assert Path(meta["urdf_path"]) == robot.urdf_path
    version = importlib.metadata.version("example-robot-data")
    assert meta["urdf_distribution"] == f"example-robot-data {version}"
    assert files["robot/romeo_upper.toml"] == ROMEO.read_bytes()


def test_a_relative_urdf_keeps_its_attachment_name() -> None:
    attachments, meta = robot_attachments(TWIN7)
    assert meta["urdf_attachment"] == "robot/twin7.urdf"
    assert "urdf_distribution" not in meta
    assert {a.name: a.data for a in attachments}["robot/twin7.urdf"] == (
        TWIN7.parent / "twin7.urdf"
    ).read_bytes()


def test_a_recording_of_a_dist_robot_extracts_to_a_config_that_loads(tmp_path: Path) -> None:
    path = tmp_path / "romeo.mcap"
    static = build_static_info(
        "astro_teleop/romeo_upper/0", "romeo_upper", "recorder/test", ROMEO, tmp_path / "none.json"
    )
    SessionFile(path, static).finish({})
    config = extract_robot(RecordingFile(path), tmp_path / "out")
    assert config.read_bytes() == ROMEO.read_bytes()
    robot = load_robot(config)
    assert robot.joint_names == load_robot(ROMEO).joint_names
    copy = tmp_path / "out" / "robot" / "dist" / "example-robot-data"
    assert any(copy.rglob("romeo.urdf"))


@pytest.mark.parametrize("toml", [TWIN7, ROMEO], ids=["twin7", "romeo_upper"])
def test_the_recorder_looks_for_the_calibration_the_gateway_writes(
    toml: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With ``[network] robot_id = "astro"`` (as ``up --robot-config`` runs) and no explicit
    file, both name it after the robot config (``calibration-twin7.json``), not the id."""
    monkeypatch.setenv("HOME", str(tmp_path))
    gateway = TrackerGateway(
        load_toml(
            GatewayConfig, None, {"robot_config": str(toml), "network": {"robot_id": "astro"}}
        )
    )
    recorder = load_toml(
        RecorderConfig, None, {"robot_config": str(toml), "network": {"robot_id": "astro"}}
    )
    name = load_robot(toml).config.name
    assert gateway.calibration_path == tmp_path / ".astro-teleop" / f"calibration-{name}.json"
    assert calibration_file(recorder, toml) == gateway.calibration_path
    explicit = load_toml(RecorderConfig, None, {"calibration_file": str(tmp_path / "c.json")})
    assert calibration_file(explicit, toml) == tmp_path / "c.json"
