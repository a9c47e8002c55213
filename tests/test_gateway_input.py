"""Input mapping per layout: deadman, edges, toggles, gestures, hysteresis, debouncing, grasps.

Fixtures are recorded-style: full controller state at 90 Hz, as a source delivers it, built
from a function of time (with contact bounce where a real button would have it).
"""

from __future__ import annotations

from collections.abc import Callable

import pytest
from helpers_gateway import controllers

from astro_teleop.common.config import ConfigError
from astro_teleop.services.tracker_gateway.input_mapping import (
    AxisComparator,
    Debouncer,
    InputMapper,
    load_layouts,
)
from astro_teleop.services.tracker_gateway.operator import OperatorLogic

RATE_HZ = 90.0
LAYOUTS = load_layouts()
GRIP = {
    "quest_touch": "grip",
    "index": "grip",
    "vive_wand": "grip",
    "webxr_generic": "grip",
    "hand": "grip",
}


def play(
    layout: str,
    state: Callable[[float], tuple[dict, dict]],
    duration_s: float,
    grasp_types=("power", "pinch", "hook"),
):
    """Run ``state(t) -> (left, right)`` through the layout; returns per-frame (t, logic
    snapshot, calibrate requested)."""
    mapper = InputMapper(LAYOUTS[layout], debounce_s=0.03)
    logic = OperatorLogic(grasp_types)
    out = []
    for k in range(int(duration_s * RATE_HZ)):
        t = k / RATE_HZ
        left, right = state(t)
        calib = logic.update(mapper.update(controllers(layout, left, right), t))
        out.append((t, logic.state(True), calib))
    return out


def grips(layout: str, left: bool, right: bool, **extra) -> tuple[dict, dict]:
    name = GRIP.get(layout, "enable")
    lb = {name: left, **extra.get("lb", {})}
    rb = {name: right, **extra.get("rb", {})}
    return {"buttons": lb, "axes": extra.get("la", {})}, {
        "buttons": rb,
        "axes": extra.get("ra", {}),
    }


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_deadman_needs_both_and_release_stops_at_once(layout):
    def state(t):
        # right from 0.1 s; left on 0.1-0.3 s, re-pressed at 0.48 s and opened 20 ms later
        # (inside the 30 ms debounce lock-out), then held from 0.6 s
        left = 0.1 <= t < 0.3 or 0.48 <= t < 0.5 or t >= 0.6
        right = t >= 0.1 and not 0.8 <= t < 0.9
        return grips(layout, left, right)

    frames = play(layout, state, 1.2)
    enabled = {round(t * RATE_HZ): s.enabled for t, s, _ in frames}
    assert not enabled[round(0.05 * RATE_HZ)]
    assert enabled[round(0.2 * RATE_HZ)]
    assert not enabled[round(0.4 * RATE_HZ)]
    assert enabled[round(0.49 * RATE_HZ)]
    assert not enabled[round(0.5 * RATE_HZ)]  # the very frame the grip opens, despite lock-out
    assert enabled[round(0.7 * RATE_HZ)]
    assert not enabled[round(0.85 * RATE_HZ)]
    assert enabled[round(1.0 * RATE_HZ)]


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_missing_controller_drops_the_deadman(layout):
    mapper = InputMapper(LAYOUTS[layout])
    logic = OperatorLogic(["power"])
    left, right = grips(layout, True, True)
    logic.update(mapper.update(controllers(layout, left, right), 0.0))
    assert logic.enabled
    only_left = {"left": controllers(layout, left, right)["left"]}
    logic.update(mapper.update(only_left, 0.1))
    assert not logic.enabled


def test_quest_y_tap_toggles_head_and_long_press_calibrates_once():
    def state(t):
        bouncy_tap = 0.2 <= t < 0.4 and not 0.21 <= t < 0.225  # contact bounce after pressing
        long_press = 1.0 <= t < 3.0
        return grips("quest_touch", True, True, lb={"y": bouncy_tap or long_press})

    frames = play("quest_touch", state, 3.5)
    head = [("head" in s.engaged_sets) for _, s, _ in frames]
    calib_times = [t for t, _, c in frames if c]
    assert head[0] and not head[round(0.5 * RATE_HZ)]  # one tap (bounce ignored) -> off
    assert not head[-1]  # the long press did not toggle it back
    assert len(calib_times) == 1
    assert calib_times[0] == pytest.approx(2.5, abs=1.5 / RATE_HZ)  # after hold_s = 1.5 s


def test_vive_menu_tap_and_long_press_share_a_button():
    def state(t):
        tap = 0.2 <= t < 0.3
        hold = 1.0 <= t < 2.0
        return grips("vive_wand", True, True, rb={"menu": tap or hold})

    frames = play("vive_wand", state, 2.5)
    torso = [("torso" in s.engaged_sets) for _, s, _ in frames]
    lock = [s.hand_lock for _, s, _ in frames]
    assert torso[0] and not torso[round(0.5 * RATE_HZ)] and not torso[-1]
    assert not lock[round(1.5 * RATE_HZ)] and lock[round(1.85 * RATE_HZ)] and lock[-1]


@pytest.mark.parametrize(
    ("layout", "button"), [("quest_touch", "x"), ("index", "a"), ("vive_wand", "touchpad")]
)
def test_clutch_holds_the_arm_while_pressed(layout, button):
    def state(t):
        return grips(layout, True, True, lb={button: 0.3 <= t < 0.6})

    frames = play(layout, state, 1.0)
    at = {round(t * RATE_HZ): s.engaged_sets for t, s, _ in frames}
    assert "left_arm" in at[round(0.2 * RATE_HZ)]
    assert at[round(0.45 * RATE_HZ)] == ["right_arm", "head", "torso"]
    assert "left_arm" in at[round(0.8 * RATE_HZ)]


def test_hand_lock_toggles_on_each_press():
    def state(t):
        presses = any(a <= t < a + 0.1 for a in (0.2, 0.6, 1.0))
        return grips("index", True, True, rb={"b": presses})

    frames = play("index", state, 1.3)
    lock = {round(t * RATE_HZ): s.hand_lock for t, s, _ in frames}
    assert [lock[round(x * RATE_HZ)] for x in (0.1, 0.4, 0.8, 1.2)] == [False, True, False, True]


@pytest.mark.parametrize("layout", ["quest_touch", "index", "scripted"])
def test_grasp_type_cycling_wraps_around_the_configured_list(layout):
    flicks = [(0.2, 0.9), (0.5, 0.8), (0.8, 1.0), (1.1, 0.75), (1.4, -0.9)]

    def state(t):
        x = 0.0
        for start, v in flicks:
            if start <= t < start + 0.15:
                x = v
        # stick noise around the threshold while held must not re-fire (hysteresis)
        if 0.5 <= t < 0.65:
            x = 0.72 if int(t * RATE_HZ) % 2 else 0.65
        return grips(layout, True, True, ra={"thumbstick_x": x})

    frames = play(layout, state, 1.7)
    types = {round(t * RATE_HZ): [g.grasp_type for g in s.grasps] for t, s, _ in frames}
    seq = [types[round(x * RATE_HZ)][1] for x in (0.1, 0.4, 0.7, 1.0, 1.3, 1.6)]
    assert seq == ["power", "pinch", "hook", "power", "pinch", "power"]
    assert all(v[0] == "power" for v in types.values())  # the left hand never cycled


@pytest.mark.parametrize(
    ("layout", "low", "high"), [("quest_touch", 0.05, 0.95), ("scripted", 0, 1)]
)
def test_closure_follows_the_trigger(layout, low, high):
    def state(t):
        return grips(
            layout, True, True, la={"trigger": min(1.0, t)}, ra={"trigger": 1.0 - min(1.0, t)}
        )

    for t, s, _ in play(layout, state, 1.2):
        left, right = s.grasps
        v = min(1.0, t)
        assert left.closure == pytest.approx(min(1, max(0, (v - low) / (high - low))))
        assert right.closure == pytest.approx(min(1, max(0, (1 - v - low) / (high - low))))
        assert 0.0 <= left.closure <= 1.0


def test_axis_comparator_hysteresis_both_signs():
    pos = AxisComparator(0.7, 0.3)
    assert [pos.update(v) for v in (0.5, 0.71, 0.4, 0.69, 0.29, 0.7)] == [
        False,
        True,
        True,
        True,
        False,
        True,
    ]
    neg = AxisComparator(-0.7, -0.3)
    assert [neg.update(v) for v in (-0.5, -0.7, -0.35, -0.2, -0.8)] == [
        False,
        True,
        True,
        False,
        True,
    ]


def test_debouncer_locks_out_bounces_but_not_a_deadman_release():
    d = Debouncer(0.03)
    assert [
        d.update(v, t) for v, t in ((True, 0.0), (False, 0.01), (True, 0.02), (False, 0.05))
    ] == [
        True,
        True,
        True,
        False,
    ]
    deadman = Debouncer(0.03, immediate_release=True)
    assert deadman.update(True, 0.0) and not deadman.update(False, 0.005)
    assert not deadman.update(True, 0.01)  # re-press inside the lock-out is ignored


def write_layouts(tmp_path, text: str):
    path = tmp_path / "layouts.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (
            '[x.actions]\nenable = { inputs = ["left.button.a"] }\n'
            'calibrate = { inputs = ["left.button.b"] }\nenabel = { inputs = ["left.button.a"] }\n',
            r"x\.actions\.enabel: unknown action; valid choices: enable, clutch_left_arm",
        ),
        (
            '[x.actions]\nenable = { inputs = ["left.button.a"], gesture = "press" }\n'
            'calibrate = { inputs = ["left.button.b"] }\n',
            r"x\.actions\.enable\.gesture: enable is a hold action; valid choice: 'hold'",
        ),
        (
            '[x.actions]\nenable = { inputs = ["left.button.a"] }\n',
            r"x\.actions\.calibrate: required action is not bound",
        ),
        (
            '[x.actions]\nenable = { inputs = ["middle.button.a"] }\n'
            'calibrate = { inputs = ["left.button.b"] }\n',
            r"x\.actions\.enable\.inputs\[0\]: invalid input 'middle.button.a'",
        ),
        (
            '[x.actions]\nenable = { inputs = ["left.button.a"], gesture = "hodl" }\n'
            'calibrate = { inputs = ["left.button.b"] }\n',
            r"x\.actions\.enable\.gesture: .*valid choices: 'hold', 'press', 'tap', 'long'",
        ),
        (
            '[x.actions]\nenable = { inputs = ["left.button.a"] }\n'
            'calibrate = { inputs = ["left.button.b"] }\n'
            'grasp_closure_left = { inputs = ["left.button.trigger"] }\n',
            r"x\.actions\.grasp_closure_left\.inputs: an analog action needs exactly one axis",
        ),
    ],
)
def test_bad_layout_tables_name_the_key_and_the_choices(tmp_path, text, match):
    with pytest.raises(ConfigError, match=match):
        load_layouts(write_layouts(tmp_path, text))


def test_every_shipped_layout_binds_every_hand_action():
    for name, layout in LAYOUTS.items():
        for action in (
            "enable",
            "calibrate",
            "clutch_left_arm",
            "clutch_right_arm",
            "select_head",
            "select_torso",
            "hand_lock",
            "grasp_cycle_next_left",
            "grasp_cycle_prev_right",
            "grasp_closure_left",
            "grasp_closure_right",
        ):
            assert action in layout.actions, (name, action)
