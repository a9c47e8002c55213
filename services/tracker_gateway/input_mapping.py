"""Controller buttons, triggers and sticks -> operator actions, through a table per layout.

No behaviour is tied to a button index in code: ``layouts.toml`` binds each *action* to
*inputs* named ``"<side>.button.<name>"`` or ``"<side>.axis.<name>"`` (the names a source puts in
:class:`~astro_teleop.common.messages.ControllerInput` for that layout). Actions and their
kinds (fixed here, the layout only binds them):

* hold (the state is the input's state): ``enable`` (deadman), ``clutch_left_arm``,
  ``clutch_right_arm``, ``clutch_head``, ``clutch_torso`` (held = clutched out).
* event (fires once): ``calibrate``, ``hand_lock`` (toggle), ``select_<set>`` (toggle whether the
  trackers command that joint set), ``grasp_cycle_next_<side>``, ``grasp_cycle_prev_<side>``,
  ``episode`` (toggle: start / end a learning episode, ``OperatorState.episode``),
  ``cycle_view`` (the headset's next view: third person, first person).
* analog (0..1): ``grasp_closure_<side>``.

Per input, the chain is: raw value -> pressed (a button's state; an axis compared with
``threshold`` with hysteresis: pressed once ``value >= threshold`` and released once
``value < release`` for a positive threshold, mirrored for a negative one) -> debounced (a change
is accepted at once, then further changes are ignored for ``debounce_s``; a hold action's
*release* is never delayed, so dropping the deadman stops the robot on the very next frame) ->
combined over the action's inputs (``any`` or ``all``) -> gesture:

* ``hold``: the combined state.
* ``press``: fires on the press edge.
* ``tap``: fires on release if the press lasted less than ``tap_max_s``.
* ``long``: fires once when held ``hold_s``.

A missing controller or input reads as released / 0, so losing a controller drops the deadman.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from astro_teleop.common.config import ConfigError, from_mapping
from astro_teleop.common.messages import ControllerInput

JOINT_SETS = ("left_arm", "right_arm", "head", "torso")
SIDES = ("left", "right")

HOLD_ACTIONS = ("enable", *(f"clutch_{s}" for s in JOINT_SETS))
EVENT_ACTIONS = (
    "calibrate",
    "hand_lock",
    *(f"select_{s}" for s in JOINT_SETS),
    *(f"grasp_cycle_{d}_{side}" for side in SIDES for d in ("next", "prev")),
    "episode",
    "cycle_view",
)
ANALOG_ACTIONS = tuple(f"grasp_closure_{side}" for side in SIDES)
ALL_ACTIONS = HOLD_ACTIONS + EVENT_ACTIONS + ANALOG_ACTIONS
REQUIRED_ACTIONS = ("enable", "calibrate")

DEFAULT_LAYOUTS_FILE = Path(__file__).resolve().parent / "layouts.toml"

Gesture = Literal["hold", "press", "tap", "long"]


@dataclass(frozen=True)
class InputRef:
    """One controller input: ``side``, ``kind`` (``button`` / ``axis``) and ``name``."""

    side: str
    kind: str
    name: str

    @staticmethod
    def parse(text: str, key: str) -> InputRef:
        parts = text.split(".")
        if len(parts) != 3 or parts[0] not in SIDES or parts[1] not in ("button", "axis"):
            raise ConfigError(
                key, f"invalid input {text!r}; expected '<left|right>.<button|axis>.<name>'"
            )
        return InputRef(*parts)

    def read(self, controllers: Mapping[str, ControllerInput]) -> float:
        c = controllers.get(self.side)
        if c is None:
            return 0.0
        if self.kind == "button":
            return 1.0 if c.buttons.get(self.name, False) else 0.0
        return float(c.axes.get(self.name, 0.0))


@dataclass
class ActionBinding:
    """How one action is bound in a layout (a table of ``layouts.toml``)."""

    inputs: list[str]
    """Inputs, ``"<side>.button.<name>"`` or ``"<side>.axis.<name>"``."""
    combine: Literal["any", "all"] = "any"
    """Pressed when any / all of the inputs are pressed."""
    gesture: Gesture | None = None
    """``hold``, ``press``, ``tap`` or ``long``; default: ``hold`` for hold actions, ``press``
    for events."""
    threshold: float = 0.5
    """Axis inputs: pressed at ``value >= threshold`` (``<=`` if negative) [1]."""
    release: float | None = None
    """Axis inputs: released below this (above if negative); default ``threshold / 2`` [1]."""
    hold_s: float = 1.0
    """``long``: how long to hold [s]."""
    tap_max_s: float = 0.5
    """``tap``: longest press that still counts as a tap [s]."""
    low: float = 0.0
    """Analog actions: axis value mapped to 0 [1]."""
    high: float = 1.0
    """Analog actions: axis value mapped to 1 [1]."""

    refs: list[InputRef] = field(init=False, default_factory=list)

    def __post_init__(self) -> None:
        if not self.inputs:
            raise ConfigError("inputs", "at least one input is needed")
        self.refs = [InputRef.parse(t, f"inputs[{i}]") for i, t in enumerate(self.inputs)]
        if self.threshold == 0.0:
            raise ConfigError("threshold", "must be non-zero")
        if self.release is None:
            self.release = self.threshold / 2.0
        if self.threshold > 0 and not self.release < self.threshold:
            raise ConfigError("release", f"must be below threshold {self.threshold}")
        if self.threshold < 0 and not self.release > self.threshold:
            raise ConfigError("release", f"must be above threshold {self.threshold}")
        if self.high <= self.low:
            raise ConfigError("high", f"must exceed low ({self.low})")
        if self.hold_s <= 0.0 or self.tap_max_s <= 0.0:
            raise ConfigError("hold_s", "hold_s and tap_max_s must be > 0")


@dataclass
class Layout:
    """One controller layout: a description and its action bindings."""

    name: str
    description: str
    actions: dict[str, ActionBinding]


def _check_action(layout: str, action: str, b: ActionBinding) -> None:
    key = f"{layout}.actions.{action}"
    if action not in ALL_ACTIONS:
        raise ConfigError(key, f"unknown action; valid choices: {', '.join(ALL_ACTIONS)}")
    if action in HOLD_ACTIONS:
        b.gesture = b.gesture or "hold"
        if b.gesture != "hold":
            raise ConfigError(f"{key}.gesture", f"{action} is a hold action; valid choice: 'hold'")
    elif action in EVENT_ACTIONS:
        b.gesture = b.gesture or "press"
        if b.gesture == "hold":
            raise ConfigError(
                f"{key}.gesture", "an event action; valid choices: 'press', 'tap', 'long'"
            )
    else:
        if len(b.refs) != 1 or b.refs[0].kind != "axis":
            raise ConfigError(f"{key}.inputs", "an analog action needs exactly one axis input")


def load_layouts(path: str | Path | None = None) -> dict[str, Layout]:
    """Every layout of a layouts file (default: the shipped ``layouts.toml``), checked."""
    path = Path(path) if path else DEFAULT_LAYOUTS_FILE
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError("input.layouts_file", f"layouts file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("input.layouts_file", f"{path}: invalid TOML: {exc}") from None
    layouts: dict[str, Layout] = {}
    for name, table in data.items():
        if not isinstance(table, Mapping):
            raise ConfigError(name, "expected a table per layout")
        unknown = [k for k in table if k not in ("description", "actions")]
        if unknown:
            raise ConfigError(
                f"{name}.{unknown[0]}", "unknown key; valid keys: actions, description"
            )
        actions: dict[str, ActionBinding] = {}
        for action, spec in dict(table.get("actions", {})).items():
            if not isinstance(spec, Mapping):
                raise ConfigError(f"{name}.actions.{action}", "expected a table")
            b = from_mapping(ActionBinding, spec, prefix=f"{name}.actions.{action}")
            _check_action(name, action, b)
            actions[action] = b
        for action in REQUIRED_ACTIONS:
            if action not in actions:
                raise ConfigError(f"{name}.actions.{action}", "required action is not bound")
        layouts[name] = Layout(name, str(table.get("description", "")), actions)
    return layouts


class AxisComparator:
    """Axis value -> pressed, with hysteresis (``threshold`` / ``release``)."""

    def __init__(self, threshold: float, release: float) -> None:
        self.threshold = threshold
        self.release = release
        self.pressed = False

    def update(self, value: float) -> bool:
        if self.threshold > 0:
            on, off = value >= self.threshold, value < self.release
        else:
            on, off = value <= self.threshold, value > self.release
        if (self.pressed and off) or (not self.pressed and on):
            self.pressed = not self.pressed
        return self.pressed


class Debouncer:
    """Accept a change at once, then ignore changes for ``debounce_s`` (lock-out debouncing).

    With ``immediate_release`` a release is always accepted at once (deadman safety).
    """

    def __init__(self, debounce_s: float, immediate_release: bool = False) -> None:
        self.debounce_s = debounce_s
        self.immediate_release = immediate_release
        self.state = False
        self._changed_s = -float("inf")

    def update(self, raw: bool, t_s: float) -> bool:
        if raw != self.state:
            locked = t_s - self._changed_s < self.debounce_s
            if not locked or (self.immediate_release and not raw):
                self.state = raw
                self._changed_s = t_s
        return self.state


class GestureDetector:
    """Combined pressed state -> hold state or one-shot events (press / tap / long)."""

    def __init__(self, gesture: Gesture, hold_s: float, tap_max_s: float) -> None:
        self.gesture = gesture
        self.hold_s = hold_s
        self.tap_max_s = tap_max_s
        self.pressed = False
        self._since_s = 0.0
        self._long_fired = False

    def update(self, pressed: bool, t_s: float) -> bool:
        """Hold: the state. Others: True on the step the gesture completes."""
        rising = pressed and not self.pressed
        falling = self.pressed and not pressed
        if rising:
            self._since_s = t_s
            self._long_fired = False
        self.pressed = pressed
        if self.gesture == "hold":
            return pressed
        if self.gesture == "press":
            return rising
        if self.gesture == "tap":
            return falling and t_s - self._since_s < self.tap_max_s
        if pressed and not self._long_fired and t_s - self._since_s >= self.hold_s:
            self._long_fired = True
            return True
        return False


@dataclass
class ActionFrame:
    """The mapped actions of one sample."""

    holds: dict[str, bool] = field(default_factory=dict)
    events: set[str] = field(default_factory=set)
    analog: dict[str, float] = field(default_factory=dict)


class _ActionMachine:
    def __init__(self, action: str, b: ActionBinding, debounce_s: float) -> None:
        self.action = action
        self.binding = b
        hold = action in HOLD_ACTIONS
        self.comparators = [
            AxisComparator(b.threshold, float(b.release)) if r.kind == "axis" else None
            for r in b.refs
        ]
        self.debouncers = [Debouncer(debounce_s, immediate_release=hold) for _ in b.refs]
        self.gesture = GestureDetector(b.gesture or "press", b.hold_s, b.tap_max_s)

    def pressed(self, controllers: Mapping[str, ControllerInput], t_s: float) -> bool:
        states = []
        for ref, comp, deb in zip(
            self.binding.refs, self.comparators, self.debouncers, strict=True
        ):
            v = ref.read(controllers)
            raw = comp.update(v) if comp is not None else v > 0.5
            states.append(deb.update(raw, t_s))
        return all(states) if self.binding.combine == "all" else any(states)


class InputMapper:
    """Stateful mapping of one layout; call :meth:`update` once per sample."""

    def __init__(self, layout: Layout, debounce_s: float = 0.03) -> None:
        self.layout = layout
        self._machines = {
            a: _ActionMachine(a, b, debounce_s)
            for a, b in layout.actions.items()
            if a not in ANALOG_ACTIONS
        }
        self._analog = {a: b for a, b in layout.actions.items() if a in ANALOG_ACTIONS}

    def update(self, controllers: Mapping[str, ControllerInput], t_s: float) -> ActionFrame:
        out = ActionFrame()
        for action, m in self._machines.items():
            fired = m.gesture.update(m.pressed(controllers, t_s), t_s)
            if action in HOLD_ACTIONS:
                out.holds[action] = fired
            elif fired:
                out.events.add(action)
        for action, b in self._analog.items():
            v = b.refs[0].read(controllers)
            out.analog[action] = min(1.0, max(0.0, (v - b.low) / (b.high - b.low)))
        return out


def layout_names(layouts: Mapping[str, Any]) -> str:
    return ", ".join(sorted(layouts))
