"""The IK server never catches up on a gap: after the robot held or its own loop stalled, it
restarts from the measured state and re-anchors (issue 8's SIGSTOP row, on the server's own
methods: no Zenoh, no processes, the loop's time given by the test).

The operator is engaged and moves the right controller 0.3 m while the gap lasts. Catching up
would chase that motion at full speed; re-anchoring makes the step after the gap start from zero.
"""

from __future__ import annotations

import numpy as np
import pytest
from frames import operator_frame

from astro_teleop.common.config import from_mapping
from astro_teleop.common.messages import (
    Header,
    JointState,
    encode,
    now_ns,
)
from astro_teleop.common.robot_model import builtin_robot_config, load_robot
from astro_teleop.services.ik_server.config import IkServerConfig
from astro_teleop.services.ik_server.server import IkServer

MS = 1_000_000
PERIOD_NS = 4 * MS  # 250 Hz


class Rig:
    """Drives one IkServer tick by tick; a perfect robot follows every command."""

    def __init__(self) -> None:
        self.ik = IkServer(
            from_mapping(IkServerConfig, {}), load_robot(builtin_robot_config("astro"))
        )
        self.t_ns = now_ns()
        self.state_seq = 0
        self.frame_seq = 0
        self.q = np.clip(self.ik.robot.q_neutral, self.ik.robot.q_lower, self.ik.robot.q_upper)
        self.hand_dx_m = 0.0

    def state(self, mode: str) -> None:
        msg = JointState(
            header=Header(self.state_seq, self.t_ns, self.t_ns, "bridge/0", 1),
            names=list(self.ik.robot.joint_names),
            position_rad=self.q.tolist(),
            velocity_rad_s=[0.0] * len(self.q),
            mode=mode,  # type: ignore[arg-type]
            grasps=[],
            last_command_seq=-1,
            command_latency_ms=-1.0,
            end_to_end_latency_ms=-1.0,
        )
        self.state_seq += 1
        assert self.ik.joint_state.receive(encode(msg), self.t_ns) is not None

    def frame(self) -> None:
        # The server checks frame stamps against its wall clock: stamped now.
        msg = operator_frame(
            self.frame_seq,
            2,
            {
                "head": (0.1, 0.0, 0.6),
                "left": (0.3, 0.2, 0.1),
                "right": (0.3 + self.hand_dx_m, -0.2, 0.1),
                "waist": (0.0, 0.0, 0.0),
            },
        )
        self.frame_seq += 1
        assert self.ik.trackers.receive(encode(msg), self.t_ns) is not None

    def tick(self, gap_ns: int = PERIOD_NS, modes: tuple[str, ...] = ("following",)) -> float:
        """One loop iteration ``gap_ns`` after the previous, the bridge having reported
        ``modes`` meanwhile; the step's largest |qdot| [rad/s]."""
        self.t_ns += gap_ns
        for mode in modes:
            self.state(mode)
        self.frame()
        assert self.ik._sync_with_robot(self.t_ns)
        rec = self.ik.trackers.latest()
        step = self.ik._step(rec.msg if rec else None, True)
        self.q = np.asarray(self.ik.q_cmd)  # the robot follows exactly
        return float(np.max(np.abs(step.qdot)))


@pytest.fixture
def rig() -> Rig:
    r = Rig()
    r.tick(modes=("holding",))
    for _ in range(50):  # engaged and tracking, holding still
        r.tick()
    return r


CHASE_TICKS = 25  # 100 ms: the commands accelerate within the robot's acceleration limit


def _chase(r: Rig, first: float) -> float:
    """Largest |qdot| [rad/s] over a first tick (its value given) and CHASE_TICKS more."""
    return max([first, *(r.tick() for _ in range(CHASE_TICKS))])


def _moving_speed(r: Rig) -> float:
    """How fast the IK chases a 0.3 m hand motion made at once (reference: no gap)."""
    r.hand_dx_m += 0.3
    return _chase(r, r.tick())


def test_a_hand_motion_without_a_gap_is_followed(rig: Rig) -> None:
    assert _moving_speed(rig) > 0.1, "the reference motion does not move the arm"
    assert rig.ik.counters.reanchors == 0


def test_after_its_loop_stalled_the_ik_reanchors_instead_of_catching_up(rig: Rig) -> None:
    rig.hand_dx_m += 0.3  # the operator moved while this process was stopped
    fastest = _chase(rig, rig.tick(gap_ns=500 * MS))  # the robot still reports following
    assert rig.ik.counters.reanchors == 1
    assert fastest < 1e-6, f"the IK caught up on the gap at {fastest:.2f} rad/s"
    # And it follows the operator again from there.
    assert _moving_speed(rig) > 0.1


def test_after_the_robot_held_the_ik_reanchors(rig: Rig) -> None:
    rig.hand_dx_m += 0.3
    # The bridge held (watchdog, fault, lost commander) for a moment, then followed again.
    fastest = _chase(rig, rig.tick(modes=("holding", "following")))
    assert rig.ik.counters.reanchors == 1
    assert fastest < 1e-6, f"the IK caught up after the hold at {fastest:.2f} rad/s"


def test_each_step_names_the_joint_state_it_started_from(rig: Rig) -> None:
    """The command carries ``state_seq``: the state the step synced on, the latest accepted
    (the re-run feeds exactly up to it), not one that arrived after the step began."""
    rig.tick(modes=("following", "following", "following"))
    assert rig.ik._state_seq == rig.state_seq - 1, "the latest state at the step's start"
    rig.state("following")  # arrives after the step: the next step names it
    assert rig.ik._state_seq == rig.state_seq - 2
    rig.tick()
    assert rig.ik._state_seq == rig.state_seq - 1
