"""Operator intent from mapped actions: deadman, clutch and selection per joint set, grasp type
cycling and closure per hand, hand-offset lock toggle, calibration requests, episode marks.

This is state only; the behaviour (holding, re-anchoring, rigid hand pair) is the IK server's.
``engaged_sets`` are the joint sets that are selected (``select_<set>`` toggles) and not clutched
out (``clutch_<set>`` held), in the order of :data:`JOINT_SETS`; when a set re-enters it, the IK
server re-anchors that set's targets to the current robot pose, so clutching never jumps.

Episode marks: each ``episode`` event toggles a learning episode; starting one numbers it (1, 2,
... for this gateway run) and ``OperatorState.episode`` carries that number until it ends (0
between episodes). The recorder writes each change as an event and ``astro-teleop export`` cuts
the recording there; the robot's behaviour does not depend on it.

View changes: each ``cycle_view`` event counts (``view_cycles``); the gateway passes the count
to the headset page, which steps to its next view when it changes. The robot ignores it.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from astro_teleop.common.config import ConfigError
from astro_teleop.common.messages import GraspIntent, OperatorState
from astro_teleop.services.tracker_gateway.input_mapping import JOINT_SETS, SIDES, ActionFrame


class OperatorLogic:
    """Turns :class:`ActionFrame` s into :class:`OperatorState` s.

    Args:
        grasp_types: the robot config's grasp types, in cycling order.
        selected_sets: joint sets the trackers command at start.
    """

    def __init__(
        self, grasp_types: Sequence[str], selected_sets: Iterable[str] = JOINT_SETS
    ) -> None:
        if not grasp_types:
            raise ConfigError("input.grasp_types", "at least one grasp type is needed")
        self.grasp_types = list(grasp_types)
        self.selected = set(selected_sets)
        bad = self.selected - set(JOINT_SETS)
        if bad:
            raise ConfigError(
                "input.selected_sets",
                f"unknown joint set {sorted(bad)[0]!r}; valid choices: {', '.join(JOINT_SETS)}",
            )
        self.grasp_index = {side: 0 for side in SIDES}
        self.closure = {side: 0.0 for side in SIDES}
        self.hand_lock = False
        self.enabled = False
        self.clutched_out: set[str] = set()
        self.episodes_started = 0
        """Episodes started so far [count]; the last one's number."""
        self.in_episode = False
        self.view_cycles = 0
        """``cycle_view`` events so far [count]."""

    def update(self, actions: ActionFrame) -> bool:
        """Apply one frame of actions; returns True if a calibration was requested."""
        self.enabled = actions.holds.get("enable", False)
        self.clutched_out = {s for s in JOINT_SETS if actions.holds.get(f"clutch_{s}", False)}
        for s in JOINT_SETS:
            if f"select_{s}" in actions.events:
                self.selected ^= {s}
        if "hand_lock" in actions.events:
            self.hand_lock = not self.hand_lock
        if "cycle_view" in actions.events:
            self.view_cycles += 1
        if "episode" in actions.events:
            self.in_episode = not self.in_episode
            if self.in_episode:
                self.episodes_started += 1
        n = len(self.grasp_types)
        for side in SIDES:
            if f"grasp_cycle_next_{side}" in actions.events:
                self.grasp_index[side] = (self.grasp_index[side] + 1) % n
            if f"grasp_cycle_prev_{side}" in actions.events:
                self.grasp_index[side] = (self.grasp_index[side] - 1) % n
            self.closure[side] = actions.analog.get(f"grasp_closure_{side}", 0.0)
        return "calibrate" in actions.events

    @property
    def episode(self) -> int:
        """The number of the episode in progress, 0 between episodes."""
        return self.episodes_started if self.in_episode else 0

    @property
    def engaged_sets(self) -> list[str]:
        return [s for s in JOINT_SETS if s in self.selected and s not in self.clutched_out]

    def state(self, calibrated: bool) -> OperatorState:
        return OperatorState(
            enabled=self.enabled,
            engaged_sets=self.engaged_sets,
            grasps=[
                GraspIntent(
                    side=side,  # type: ignore[arg-type]
                    grasp_type=self.grasp_types[self.grasp_index[side]],
                    closure=self.closure[side],
                )
                for side in SIDES
            ],
            hand_lock=self.hand_lock,
            calibrated=calibrated,
            episode=self.episode,
        )
