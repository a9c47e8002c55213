"""Tracked hands -> the ``hand`` layout's inputs -> operator actions, on a stepped clock.

Hands are built from the distances the recogniser reads (thumb-index, thumb-middle,
thumb-ring, ring tip to wrist), fed at 90 Hz with tracking noise, through the recogniser, the
shipped ``[hand]`` layout (``InputMapper``) and ``OperatorLogic``, exactly as the gateway runs
them. Then the WebXR protocol's ``hands`` entry: validated, converted to z-up, and turned by the
WebXR source into the pose and inputs of a ``hand`` controller.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable

import numpy as np
import pytest

from astro_teleop.common.config import ConfigError
from astro_teleop.common.messages import Pose
from astro_teleop.services.tracker_gateway.hand_gestures import (
    HAND_LAYOUT,
    DistanceGesture,
    DwellHysteresis,
    HandGestureConfig,
    HandGestureRecogniser,
    HandJoints,
    palm_pose,
    palm_up_angle_deg,
    pinch_closure,
)
from astro_teleop.services.tracker_gateway.input_mapping import InputMapper, load_layouts
from astro_teleop.services.tracker_gateway.operator import OperatorLogic
from astro_teleop.services.tracker_gateway.sources import source_config
from astro_teleop.services.tracker_gateway.sources.webxr import WebXRConfig, WebXRSource
from astro_teleop.services.tracker_gateway.sources.webxr_protocol import (
    ProtocolError,
    hands_to_zup,
    parse_frame,
)

RATE_HZ = 90.0
CFG = HandGestureConfig()
LAYOUT = load_layouts()["hand"]
PALM_DOWN = [0.0, 0.0, 0.0, 1.0]  # wrist -z (the palm's normal) points down
PALM_UP = [1.0, 0.0, 0.0, 0.0]  # rolled 180 deg about x: the palm faces up
OPEN = {"pinch": 0.10, "middle": 0.12, "ring": 0.12, "grip": 0.17}
"""A relaxed open hand [m] (the WebXR emulator's relaxed pose: 94, 132, -, 180 mm)."""


def hand(
    pinch: float = OPEN["pinch"],
    middle: float = OPEN["middle"],
    ring: float = OPEN["ring"],
    grip: float = OPEN["grip"],
    q: list[float] | None = None,
    at: tuple[float, float, float] = (0.3, 0.2, 1.0),
) -> HandJoints:
    """A hand with these joint distances [m]: thumb-index, thumb-middle, thumb-ring and ring
    tip to wrist (the wrist at ``at``, the thumb tip 8 cm from it)."""
    thumb = np.array([0.08, 0.0, 0.0])
    # the ring tip at distance ``grip`` from the wrist and ``ring`` from the thumb tip
    x = (grip**2 - ring**2 + thumb[0] ** 2) / (2 * thumb[0])
    z2 = grip**2 - x**2
    if z2 < 0:
        raise ValueError(f"no hand has grip {grip} and ring pinch {ring}")
    ring_tip = np.array([x, 0.0, math.sqrt(z2)])
    w = np.array(at)
    return HandJoints(
        wrist=Pose(position_m=list(w), orientation_xyzw=list(q or PALM_DOWN)),
        tips_m={
            "thumb-tip": list(w + thumb),
            "index-finger-tip": list(w + thumb + [pinch, 0.0, 0.0]),
            "middle-finger-tip": list(w + thumb + [0.0, middle, 0.0]),
            "ring-finger-tip": list(w + ring_tip),
        },
    )


def run(
    hands_at: Callable[[float], dict[str, HandJoints | None]], duration_s: float
) -> list[tuple[float, dict, object]]:
    """Feed ``hands_at(t)`` at 90 Hz through the recogniser, the ``hand`` layout and the
    operator logic: per frame (t, recogniser outputs, operator state)."""
    rec = HandGestureRecogniser(CFG)
    mapper = InputMapper(LAYOUT, debounce_s=0.03)
    logic = OperatorLogic(["power", "pinch"])
    out = []
    for k in range(int(duration_s * RATE_HZ)):
        t = k / RATE_HZ
        outputs = rec.update(hands_at(t), t)
        logic.update(mapper.update({s: o.controller for s, o in outputs.items()}, t))
        out.append((t, outputs, logic.state(True)))
    return out


def transitions(values: list[bool]) -> int:
    return sum(a != b for a, b in itertools.pairwise(values))


# ------------------------------------------------------------------ gestures


def test_noise_near_the_deadman_threshold_does_not_chatter() -> None:
    rng = np.random.default_rng(4)
    g = CFG.grip
    sigma_m = 0.004  # hand-tracking jitter of a fingertip, ~ a few mm
    # 3 s open, then 6 s hovering right at the engage threshold, then 3 s at the release one
    level = [(3.0, OPEN["grip"]), (9.0, g.engage_m), (12.0, g.release_m)]
    noise = rng.normal(0.0, sigma_m, size=(int(12 * RATE_HZ) + 1, 2))

    def at(t: float) -> dict[str, HandJoints | None]:
        base = next(v for end, v in level if t < end)
        k = round(t * RATE_HZ)
        return {"left": hand(grip=base + noise[k, 0]), "right": hand(grip=base + noise[k, 1])}

    frames = run(at, 12.0)
    enabled = [s.enabled for _, _, s in frames]
    grips = [o["left"].controller.buttons["grip"] for _, o, _ in frames]
    # A single threshold on the same samples flips dozens of times ...
    raw = [at(t)["left"].distance_m("ring-finger-tip", "wrist") < g.engage_m for t, _, _ in frames]
    assert transitions(raw) > 50
    # ... the recogniser and the deadman once on, once off at most.
    assert transitions(grips) <= 2, transitions(grips)
    assert transitions(enabled) <= 2, transitions(enabled)
    assert not any(enabled[: int(3 * RATE_HZ)])


def test_deadman_needs_both_hands_held_and_drops_at_once() -> None:
    fist = hand(grip=0.07, ring=0.10)

    def at(t: float) -> dict[str, HandJoints | None]:
        left = fist if 0.5 <= t < 6.0 else hand()
        right = fist if t >= 2.0 and not 4.0 <= t < 4.2 else hand()
        if 5.0 <= t < 5.05:
            return {"left": left, "right": None}  # the right hand's tracking lost
        return {"left": left, "right": right}

    frames = run(at, 7.0)
    on = {round(t * RATE_HZ): s.enabled for t, _, s in frames}

    def enabled(t: float) -> bool:
        return on[round(t * RATE_HZ)]

    assert not any(enabled(t) for t in (0.4, 1.0, 1.9, 2.2))  # one hand alone: never
    assert not enabled(2.25) and enabled(2.35)  # both, after the 0.3 s dwell
    assert enabled(3.9)
    assert not enabled(4.1)  # the right hand opened (release dwell 0.05 s)
    assert not enabled(4.35) and enabled(4.6)  # closed again: another 0.3 s to engage
    assert not enabled(5.0)  # tracking lost: off on that very frame
    assert not enabled(5.2) and enabled(5.5)
    assert not enabled(6.1)


def test_a_short_grip_does_not_engage() -> None:
    fist = hand(grip=0.07, ring=0.10)
    frames = run(lambda t: {s: fist if 0.5 <= t < 0.75 else hand() for s in ("left", "right")}, 2)
    assert not any(s.enabled for _, _, s in frames)


def test_pinch_gives_a_monotonic_closure_to_the_grasp() -> None:
    d = np.linspace(0.12, 0.0, 200)
    c = [pinch_closure(float(v), CFG) for v in d]
    assert c[0] == 0.0 and c[-1] == 1.0
    assert all(b >= a for a, b in itertools.pairwise(c))
    assert pinch_closure(CFG.pinch_open_m, CFG) == 0.0
    assert pinch_closure(CFG.pinch_closed_m, CFG) == 1.0
    assert pinch_closure(None, CFG) == 0.0
    # through the layout and the operator logic, on both hands
    frames = run(lambda t: {"left": hand(), "right": hand(pinch=0.12 - 0.12 * t / 2)}, 2.0)
    right = [s.grasps[1].closure for _, _, s in frames]
    assert all(b >= a for a, b in itertools.pairwise(right))
    assert right[0] == 0.0 and right[-1] == pytest.approx(1.0)
    assert all(s.grasps[0].closure == 0.0 for _, _, s in frames)


def test_a_held_middle_pinch_clutches_that_arm() -> None:
    def at(t: float) -> dict[str, HandJoints | None]:
        left = hand(middle=0.01) if 1.0 <= t < 2.0 else hand(middle=0.05 if t >= 2.0 else 0.12)
        return {"left": left, "right": hand()}

    frames = run(at, 3.0)
    engaged = {round(t * RATE_HZ): s.engaged_sets for t, _, s in frames}
    assert "left_arm" in engaged[round(0.9 * RATE_HZ)]
    assert "left_arm" in engaged[round(1.05 * RATE_HZ)]  # the 0.1 s dwell
    assert "left_arm" not in engaged[round(1.2 * RATE_HZ)]
    assert "left_arm" not in engaged[round(1.9 * RATE_HZ)]
    assert "left_arm" in engaged[round(2.2 * RATE_HZ)]  # released: re-engaged
    assert all("right_arm" in s.engaged_sets for _, _, s in frames)


def test_ring_pinches_palm_down_and_up_and_the_open_palm() -> None:
    def at(t: float) -> dict[str, HandJoints | None]:
        # a left ring pinch tap palm down (head toggle), then one palm up (next grasp type),
        # then a long right ring pinch palm down (hand lock), then the open left palm up 1.2 s
        left = hand()
        if 0.5 <= t < 0.8:
            left = hand(ring=0.01, grip=0.085)
        elif 1.5 <= t < 1.8:
            left = hand(ring=0.01, grip=0.085, q=PALM_UP)
        elif 4.0 <= t < 5.4:
            left = hand(q=PALM_UP)
        right = hand(ring=0.01, grip=0.085) if 2.5 <= t < 3.5 else hand()
        return {"left": left, "right": right}

    frames = run(at, 6.0)
    last = frames[-1][2]
    assert "head" not in last.engaged_sets  # toggled off by the tap
    assert last.grasps[0].grasp_type == "pinch"  # cycled once (palm up)
    assert last.grasps[1].grasp_type == "power"
    assert last.hand_lock  # long right ring pinch
    assert last.episode == 0  # the right palm never went up
    states = {round(t * RATE_HZ): o for t, o, _ in frames}
    assert states[round(0.7 * RATE_HZ)]["left"].controller.buttons["ring_pinch"]
    assert states[round(1.7 * RATE_HZ)]["left"].controller.buttons["ring_pinch_up"]
    assert not states[round(1.7 * RATE_HZ)]["left"].controller.buttons["ring_pinch"]
    assert states[round(4.5 * RATE_HZ)]["left"].controller.buttons["palm_up"]
    assert not states[round(1.7 * RATE_HZ)]["left"].controller.buttons["palm_up"]  # pinching


def test_the_pose_is_the_palm_s_and_the_palm_normal_angle() -> None:
    s = math.sqrt(0.5)
    wrist = Pose([0.2, 0.1, 1.0], [0.0, 0.0, s, s])  # turned 90 deg left
    p = palm_pose(wrist, CFG.palm_offset_m)
    np.testing.assert_allclose(p.position_m, [0.2, 0.17, 0.98], atol=1e-12)
    assert p.orientation_xyzw == wrist.orientation_xyzw
    assert palm_up_angle_deg(Pose([0, 0, 0], PALM_DOWN)) == pytest.approx(180.0)
    assert palm_up_angle_deg(Pose([0, 0, 0], PALM_UP)) == pytest.approx(0.0, abs=1e-6)
    out = HandGestureRecogniser().update({"left": hand(at=(0.2, 0.1, 1.0))}, 0.0)
    assert set(out) == {"left"} and out["left"].controller.layout == HAND_LAYOUT
    np.testing.assert_allclose(out["left"].pose.position_m, [0.27, 0.1, 0.98], atol=1e-12)


def test_a_missing_joint_releases_and_dwell_hysteresis_counts() -> None:
    det = DwellHysteresis(DistanceGesture(0.02, 0.035, 0.1, 0.05))
    assert [det.update(v, t) for v, t in [(0.01, 0.0), (0.01, 0.05), (0.01, 0.1)]] == [
        False,
        False,
        True,
    ]
    assert det.update(0.03, 0.2) and det.update(0.04, 0.3) and not det.update(0.04, 0.36)
    assert det.update(0.01, 0.4) is False and det.update(0.01, 0.5) is True
    assert det.update(None, 0.51) is False and det.transitions == 4
    j = hand()
    del j.tips_m["index-finger-tip"]
    assert j.distance_m("thumb-tip", "index-finger-tip") is None


@pytest.mark.parametrize(
    ("options", "key"),
    [
        ({"hands": {"grip": {"engage_m": 0.2, "release_m": 0.1}}}, "hands.grip.release_m"),
        ({"hands": {"pinch_open_m": 0.01}}, "hands.pinch_open_m"),
        ({"hands": {"palm_offset_m": [0.1]}}, "hands.palm_offset_m"),
        ({"hands": {"palm_up": {"engage_deg": 60, "release_deg": 50}}}, "hands.palm_up"),
        ({"hands": {"pinch_opne_m": 0.1}}, "hands.pinch_opne_m"),
    ],
)
def test_bad_hand_options_are_named(options: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        source_config("webxr", options)
    assert err.value.key.startswith(f"source.options.{key}"), err.value


# ------------------------------------------------------------------ the WebXR protocol


def _frame(**extra: object) -> dict:
    return {"v": 1, "type": "pose", "seq": 1, "t_ms": 1.0, "sent_ms": 2.0, "poses": {}, **extra}


HAND_XR = {
    "wrist": {"p": [0.2, 1.1, -0.3], "q": [0.0, 0.0, 0.0, 1.0]},
    "thumb-tip": [0.25, 1.12, -0.38],
    "index-finger-tip": [0.26, 1.12, -0.38],
    "middle-finger-tip": [0.2, 1.1, -0.48],
    "ring-finger-tip": [0.19, 1.1, -0.47],
}


def test_the_hands_entry_is_parsed_converted_and_small() -> None:
    text = json.dumps(
        _frame(
            poses={"head": {"p": [0, 1.7, 0], "q": [0, 0, 0, 1]}},
            hands={"left": HAND_XR, "right": HAND_XR},
        )
    )
    assert len(text) < 900
    frame = parse_frame(text, 16384)
    hands = hands_to_zup(frame)
    assert set(hands) == {"left", "right"}
    left = hands["left"]
    assert left.wrist.position_m == [0.3, -0.2, 1.1]  # x_zup = -z, y_zup = -x, z_zup = y
    assert left.tips_m["thumb-tip"] == [0.38, -0.25, 1.12]
    assert left.distance_m("thumb-tip", "index-finger-tip") == pytest.approx(0.01)
    partial = parse_frame(json.dumps(_frame(hands={"right": {"wrist": HAND_XR["wrist"]}})), 16384)
    assert hands_to_zup(partial)["right"].tips_m == {}


@pytest.mark.parametrize(
    ("hands", "extra", "says"),
    [
        ({"left": {"thumb-tip": [0, 0, 0]}}, {}, "missing ['wrist']"),
        ({"left": {**HAND_XR, "pinky-finger-tip": [0, 0, 0]}}, {}, "unknown ['pinky-finger-tip']"),
        ({"middle": HAND_XR}, {}, "unknown ['middle']"),
        ({"left": {**HAND_XR, "thumb-tip": [0, 0]}}, {}, "expected 3 numbers"),
        ({"left": {**HAND_XR, "thumb-tip": [0, 0, 1e9]}}, {}, "outside"),
        ({"left": {**HAND_XR, "wrist": {"p": [0, 1, 0], "q": [0, 0, 0, 1.2]}}}, {}, "norm"),
        ({"left": HAND_XR}, {"poses": {"left": HAND_XR["wrist"]}}, "also a controller"),
        ([1, 2], {}, "expected an object"),
    ],
)
def test_bad_hands_entries_are_refused(hands: object, extra: dict, says: str) -> None:
    with pytest.raises(ProtocolError) as err:
        parse_frame(json.dumps(_frame(hands=hands, **extra)), 16384)
    assert err.value.code == "invalid" and says in err.value.detail, err.value


def test_the_webxr_source_turns_hands_into_hand_controllers() -> None:
    src = WebXRSource(WebXRConfig(host="127.0.0.1", port=0))  # not opened: no server
    pinched = {**HAND_XR, "index-finger-tip": HAND_XR["thumb-tip"]}
    frame = parse_frame(json.dumps(_frame(hands={"right": pinched})), 16384)
    src._publish(frame, 10**18)
    s = src.read(0.1)
    assert s is not None and set(s.controllers) == {"right"} and "left" not in s.poses
    c = s.controllers["right"]
    assert c.layout == "hand" and c.axes["pinch"] == 1.0
    assert set(c.buttons) == {"grip", "middle_pinch", "ring_pinch", "ring_pinch_up", "palm_up"}
    wrist = hands_to_zup(frame)["right"].wrist
    np.testing.assert_allclose(
        s.poses["right"].position_m, palm_pose(wrist, CFG.palm_offset_m).position_m
    )
