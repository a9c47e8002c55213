"""The page's round-trip estimate (``webxr/round_trip.js``), run in node: one slow pong does not
make the frames after it look old, a lasting slowdown does."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

MODULE = Path(__file__).resolve().parents[1] / "services/tracker_gateway/webxr/round_trip.js"
NODE = shutil.which("node")


def _estimates(samples_ms: list[float]) -> list[float]:
    script = (
        f"import {{ RoundTrip }} from {json.dumps(MODULE.as_uri())};\n"
        "const rt = new RoundTrip();\n"
        f"console.log(JSON.stringify({json.dumps(samples_ms)}.map((s) => rt.add(s))));\n"
    )
    out = subprocess.run(
        [NODE or "node", "--input-type=module", "-e", script],
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    )
    return json.loads(out.stdout)


@pytest.mark.skipif(NODE is None, reason="node is not installed")
def test_one_delayed_pong_does_not_age_every_frame() -> None:
    est = _estimates([2.0, 2.5, 400.0, 2.2, 2.1, 2.4])
    assert est[0] == 2.0
    assert max(est[2:]) <= 2.5, est  # 200 ms of transport age would exceed the IK's 150 ms


@pytest.mark.skipif(NODE is None, reason="node is not installed")
def test_a_lasting_slowdown_is_followed_within_three_pongs() -> None:
    est = _estimates([2.0] * 5 + [300.0] * 3)
    assert est[-1] == 300.0 and est[-3] == 2.0, est
