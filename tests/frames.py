"""Tracker frames as an operator's gateway writes them, for tests that play the operator."""

from __future__ import annotations

from astro_teleop.common.messages import (
    ControllerInput,
    GraspIntent,
    Header,
    OperatorState,
    Pose,
    TrackerFrame,
    TrackerPose,
    now_ns,
)

ALL_SETS = ["left_arm", "right_arm", "head", "torso"]


def operator_frame(
    seq: int,
    run_id: int,
    positions_m: dict[str, tuple[float, float, float]],
    source: str = "gateway/0",
    controllers: bool = False,
) -> TrackerFrame:
    """A frame stamped now: every tracker of ``positions_m`` (name -> [m], identity
    orientation) valid and sensed now, the deadman pressed with every joint set engaged,
    both hands open in the power grasp; ``controllers``: Quest Touch controller entries."""
    t = now_ns()
    return TrackerFrame(
        header=Header(seq, t, t, source, run_id),
        trackers=[
            TrackerPose(name, Pose(list(p), [0.0, 0.0, 0.0, 1.0]), True, t)  # type: ignore[arg-type]
            for name, p in positions_m.items()
        ],
        controllers=(
            [ControllerInput("left", "quest_touch"), ControllerInput("right", "quest_touch")]
            if controllers
            else []
        ),
        operator=OperatorState(
            enabled=True,
            engaged_sets=list(ALL_SETS),
            grasps=[GraspIntent("left", "power", 0.0), GraspIntent("right", "power", 0.0)],
            hand_lock=False,
            calibrated=True,
        ),
        frame="robot_base",
    )
