"""Hand tracking end to end: emulated hands (iwer's, no controllers) in headless Chromium run the
real operator page, its hand joints reach the WebXR source, and the gateway's per-sample step
(the recogniser, the ``hand`` layout, the operator logic) turns a pinch into grasp closure and
both hands' grip into the deadman.

iwer's hands are input sources with a ``hand`` and a gamepad holding only a pinch button (as a
Quest's); ``primaryInputMode = "hand"`` swaps the controllers for them. Its hand poses: the
relaxed ``default`` (thumb-index 94 mm, ring tip 180 mm from the wrist), ``point`` (ring and
little fingers curled: 69 mm) and ``pinch`` (thumb on index: 2 mm), blended towards ``pinch``
by the pinch value.

Skipped only when Chromium or the npm packages are missing, like ``test_webxr_browser.py``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from test_webxr_browser import LONG, EmulatedHeadset, pytestmark, wait_sample  # noqa: F401

from astro_teleop.common.config import from_mapping
from astro_teleop.common.messages import TrackerFrame
from astro_teleop.services.tracker_gateway.config import GatewayConfig
from astro_teleop.services.tracker_gateway.gateway import TrackerGateway
from astro_teleop.services.tracker_gateway.robot_neutral import astro_fallback
from astro_teleop.services.tracker_gateway.sources.base import RawTrackerSample
from astro_teleop.services.tracker_gateway.sources.webxr import WebXRConfig, WebXRSource


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[tuple[WebXRSource, EmulatedHeadset, TrackerGateway]]:
    cfg = from_mapping(
        GatewayConfig,
        {
            "source": {"type": "webxr"},
            "calibration": {"file": str(tmp_path / "cal.json"), "load_on_start": False},
        },
    )
    with WebXRSource(WebXRConfig(host="127.0.0.1", port=0)) as src:
        gateway = TrackerGateway(cfg, source=src, robot=astro_fallback())
        headset = EmulatedHeadset(src.operator_url)
        try:
            yield src, headset, gateway
        finally:
            headset.close()


def test_emulated_hands_pinch_closes_the_grasp_and_both_grips_enable(
    rig: tuple[WebXRSource, EmulatedHeadset, TrackerGateway],
) -> None:
    src, headset, gateway = rig
    assert headset.ready["ready"], headset.ready
    frames: list[tuple[RawTrackerSample, TrackerFrame]] = []

    def step(pred: object, timeout_s: float = LONG["timeout_s"]) -> TrackerFrame:
        """Run the gateway on every sample until ``pred(sample, frame)``."""

        def through(s: RawTrackerSample) -> bool:
            frame = gateway.process(s)
            frames.append((s, frame))
            return bool(pred(s, frame))  # type: ignore[operator]

        wait_sample(src, through, timeout_s)
        return frames[-1][1]

    headset.pose("head", [0.0, 1.65, 0.0])
    assert headset.cmd(cmd="input_mode", mode="hand")["mode"] == "hand"
    headset.cmd(cmd="hand", side="left", p=[-0.2, 1.05, -0.35], pose="default", pinch=0.0)
    headset.cmd(cmd="hand", side="right", p=[0.2, 1.05, -0.35], pose="default", pinch=0.0)

    # Both hands arrive as "hand" controllers with a palm pose; nothing pressed, fingers apart.
    first = step(
        lambda s, f: (
            {c.layout for c in s.controllers.values()} == {"hand"}
            and {"left", "right"} <= s.poses.keys()
        )
    )
    sample = frames[-1][0]
    assert not any(sample.controllers["right"].buttons.values())
    assert sample.controllers["right"].axes["pinch"] == 0.0
    assert not first.operator.enabled
    assert [g.closure for g in first.operator.grasps] == [0.0, 0.0]

    # Pinch the right hand: the right grasp closes, the left stays open.
    headset.cmd(cmd="hand", side="right", pinch=1.0)
    closed = step(lambda s, f: f.operator.grasps[1].closure > 0.99)
    assert closed.operator.grasps[0].closure == 0.0
    assert not closed.operator.enabled
    closures = [f.operator.grasps[1].closure for _, f in frames]
    assert max(closures) > 0.99 and closures[0] == 0.0

    # Release the pinch: open again.
    headset.cmd(cmd="hand", side="right", pinch=0.0)
    step(lambda s, f: f.operator.grasps[1].closure == 0.0)

    # Ring and little fingers curled on one hand: still disabled; on both: the deadman.
    headset.cmd(cmd="hand", side="left", pose="point")
    step(lambda s, f: s.controllers["left"].buttons["grip"])
    n = len(frames)
    step(lambda s, f: len(frames) > n + 30)  # ~0.4 s more
    assert not any(f.operator.enabled for _, f in frames[n:])
    headset.cmd(cmd="hand", side="right", pose="point")
    t_both = None

    def enabled(s: RawTrackerSample, f: TrackerFrame) -> bool:
        nonlocal t_both
        if t_both is None and s.controllers["right"].buttons["grip"]:
            t_both = s.sensed_ns
        return f.operator.enabled

    on = step(enabled)
    assert on.operator.enabled and t_both is not None
    # Opening one hand drops it.
    headset.cmd(cmd="hand", side="right", pose="default")
    off = step(lambda s, f: not f.operator.enabled)
    assert not off.operator.enabled
    assert src.status()["rejected"] == {}
    report = headset.cmd(cmd="report")
    assert report["errors"] == 0, report
