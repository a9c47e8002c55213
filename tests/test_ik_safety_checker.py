"""Harness of the IK safety suite: an independent collision checker, the executed trajectory
(the IK's commands through the bridge's ``MotionLimiter``) and the adversarial scenarios.

The checker builds its own Pinocchio and coal models from the robot's URDF (it shares no
object with the IK) and checks **every** pair of bodies not joined by a joint, not only the
IK's checked list: two geometries are skipped only when they are on the same rigid body, on
the two sides of one joint, or in contact at the neutral posture (reported, never silently).

An executed run feeds each IK step to the limiter exactly as the IK server sends it
(``position_rad = q_next``, ``velocity_rad_s = qdot``) and checks the limited reference at
every tick and at the midpoint of every tick (joints are 1-DoF, so the midpoint is the mean).
The tests at the bottom check the harness itself.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import coal
import numpy as np
import pinocchio as pin
import pytest

from astro_teleop.common.robot_model import RobotModel
from astro_teleop.services.ik_server.ik import TeleopIk
from astro_teleop.services.robot_bridge.limiter import MotionLimiter
from astro_teleop.services.robot_bridge.spec import RobotSpec

Targets = dict[str, pin.SE3]
Scenario = Callable[[int, float], Targets]
"""(step index, time [s]) -> targets of that step (base frame; relative for the lock)."""


class IndependentChecker:
    """Signed distances of all pairs of bodies not joined by a joint, from the URDF alone."""

    def __init__(self, robot: RobotModel) -> None:
        dirs = [str(p) for p in robot.package_dirs]
        urdf = str(robot.urdf_path)
        self.model = pin.buildModelFromUrdf(urdf)
        self.data = self.model.createData()
        self.geom = pin.buildGeomFromUrdf(self.model, urdf, pin.COLLISION, package_dirs=dirs)
        if robot.config.collision.cylinders_as_capsules:
            for obj in self.geom.geometryObjects:
                if isinstance(obj.geometry, coal.Cylinder):
                    obj.geometry = coal.Capsule(obj.geometry.radius, 2.0 * obj.geometry.halfLength)
        names = [self.model.names[j] for j in range(1, self.model.njoints)]
        self.order = np.array([names.index(n) for n in robot.joint_names])
        objects = list(self.geom.geometryObjects)
        parents = self.model.parents
        candidates = []
        for a in range(len(objects)):
            for b in range(a + 1, len(objects)):
                ja, jb = objects[a].parentJoint, objects[b].parentJoint
                if ja == jb or parents[ja] == jb or parents[jb] == ja:
                    continue
                candidates.append((a, b))
        for a, b in candidates:
            self.geom.addCollisionPair(pin.CollisionPair(a, b))
        gdata = pin.GeometryData(self.geom)
        pin.computeDistances(self.model, self.data, self.geom, gdata, self._q(robot.q_neutral))
        at_neutral = [r.min_distance for r in gdata.distanceResults]
        self.ignored_in_contact = [
            (objects[a].name, objects[b].name)
            for (a, b), d in zip(candidates, at_neutral, strict=True)
            if d <= 0.0
        ]
        self.geom.removeAllCollisionPairs()
        kept = [p for p, d in zip(candidates, at_neutral, strict=True) if d > 0.0]
        for a, b in kept:
            self.geom.addCollisionPair(pin.CollisionPair(a, b))
        self.gdata = pin.GeometryData(self.geom)
        for req in self.gdata.distanceRequests:
            req.enable_signed_distance = True
        self.pair_names = [(objects[a].name, objects[b].name) for a, b in kept]
        self._masks: dict[tuple, np.ndarray] = {}

    def listed_mask(self, pairs: list[tuple[str, str]]) -> np.ndarray:
        """Mask of the checker's pairs that are in ``pairs`` (e.g. the IK's checked list)."""
        key = tuple(pairs)
        if key not in self._masks:
            wanted = {frozenset(p) for p in pairs}
            self._masks[key] = np.array([frozenset(p) in wanted for p in self.pair_names])
        return self._masks[key]

    def _q(self, q: np.ndarray) -> np.ndarray:
        out = np.zeros(self.model.nq)
        out[self.order] = q
        return out

    def distances(self, q: np.ndarray) -> np.ndarray:
        """Signed distance [m] of every pair at ``q`` (robot joint order)."""
        pin.computeDistances(self.model, self.data, self.geom, self.gdata, self._q(q))
        return np.array([r.min_distance for r in self.gdata.distanceResults])

    def closest(self, q: np.ndarray) -> tuple[float, tuple[str, str]]:
        """Minimum signed distance [m] at ``q`` and its pair."""
        d = self.distances(q)
        i = int(np.argmin(d))
        return float(d[i]), self.pair_names[i]


@dataclass
class RunReport:
    """What an executed run measured (distances on the limiter's reference)."""

    min_executed_m: float = math.inf
    """Minimum over ticks and tick midpoints of the executed reference, all pairs [m]."""
    closest_pair: tuple[str, str] = ("", "")
    min_commanded_m: float = math.inf
    """Minimum over the IK's commanded positions, all pairs [m]."""
    min_listed_m: float = math.inf
    """Minimum of the executed reference over the pairs the IK checks (its robot's list) [m]."""
    max_ref_error_rad: float = 0.0
    """max |executed reference - commanded position - qdot dt| (the limiter's reading of a
    command: be at ``position_rad`` moving at ``velocity_rad_s``) [rad]."""
    max_accel_rad_s2: float = 0.0
    """Largest commanded |qdot_k - qdot_k-1| / dt [rad/s^2]."""
    failures: int = 0
    distances: list[float] = field(default_factory=list)
    """Executed minimum distance of each tick [m]."""


def run_executed(
    ik: TeleopIk,
    checker: IndependentChecker,
    scenario: Scenario,
    steps: int,
    q0: np.ndarray | None = None,
    skip_until: int = 0,
) -> RunReport:
    """Run the IK in closed loop on its own commands (as the IK server does), feed every
    command to the bridge's limiter, and check the limited reference at each tick and
    midpoint. Ticks before ``skip_until`` (starts in penetration or beyond the limits, which
    the limiter clips) are recorded in ``distances`` but not in the minima or errors."""
    robot = ik.robot
    dt = ik.dt_s
    q = robot.q_neutral.copy() if q0 is None else q0.copy()
    limiter = MotionLimiter(RobotSpec.from_robot_model(robot))
    limiter.reset(q)
    ref_prev = limiter.q.copy()
    report = RunReport()
    qdot_prev = np.zeros(robot.nv)
    for k in range(steps):
        s = ik.step(q, scenario(k, k * dt))
        report.failures += int(not s.ok)
        report.max_accel_rad_s2 = max(
            report.max_accel_rad_s2, float(np.max(np.abs(s.qdot - qdot_prev))) / dt
        )
        qdot_prev = s.qdot
        ref, _ = limiter.step(dt, s.q_next, s.qdot)
        if k > max(skip_until, 0):
            err = np.max(
                np.abs(ref - np.clip(s.q_next + s.qdot * dt, robot.q_lower, robot.q_upper))
            )
            report.max_ref_error_rad = max(report.max_ref_error_rad, float(err))
        d_ref = np.minimum(checker.distances(ref), checker.distances(0.5 * (ref + ref_prev)))
        i = int(np.argmin(d_ref))
        d_end, pair = float(d_ref[i]), checker.pair_names[i]
        d_cmd = float(checker.distances(s.q_next).min())
        report.distances.append(d_end)
        if k >= skip_until:
            if d_end < report.min_executed_m:
                report.min_executed_m, report.closest_pair = d_end, pair
            report.min_commanded_m = min(report.min_commanded_m, d_cmd)
            listed = d_ref[checker.listed_mask(ik.pair_names)]
            report.min_listed_m = min(report.min_listed_m, float(listed.min(initial=math.inf)))
        q, ref_prev = s.q_next, ref
    return report


def with_all_pairs(robot: RobotModel) -> RobotModel:
    """A copy of ``robot`` whose checked pairs are the checker's (every pair of bodies not
    joined by a joint and apart at neutral): the IK then guards all of them."""
    checker = IndependentChecker(robot)
    geom = robot.collision_model.copy()
    geom.removeAllCollisionPairs()
    index = {o.name: i for i, o in enumerate(geom.geometryObjects)}
    for a, b in checker.pair_names:
        geom.addCollisionPair(pin.CollisionPair(index[a], index[b]))
    return dataclasses.replace(
        robot,
        collision_model=geom,
        collision_data=pin.GeometryData(geom),
        collision_pairs=list(checker.pair_names),
    )


# -- Scenarios ------------------------------------------------------------------------------


@dataclass
class RobotTasks:
    """Names of a robot's operator tasks, from its config (no robot-specific names here)."""

    left: str
    right: str
    head: str
    lock: str

    @classmethod
    def of(cls, robot: RobotModel) -> RobotTasks:
        cfg = robot.config
        head = next(n for n, t in cfg.tasks.items() if t.tracker == "head" and t.group == "head")
        return cls(cfg.hands["left"].task, cfg.hands["right"].task, head, cfg.hand_lock_task)


def body_points(robot: RobotModel, q: np.ndarray) -> dict[str, np.ndarray]:
    """Base-frame centre of every collision geometry at ``q`` (targets inside the body)."""
    data = robot.model.createData()
    gdata = pin.GeometryData(robot.collision_model)
    pin.updateGeometryPlacements(robot.model, data, robot.collision_model, gdata, q)
    base_inv = robot.base_placement.inverse()
    return {
        obj.name: base_inv.act(gdata.oMg[i].translation)
        for i, obj in enumerate(robot.collision_model.geometryObjects)
    }


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix."""
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    return pin.Quaternion(quat[3], *quat[:3]).toRotationMatrix()


def in_body_targets(robot: RobotModel, ik: TeleopIk, seed: int, hold_s: float = 0.3) -> Scenario:
    """Both hands to random points inside the torso, head or other arm, random orientations;
    head and torso targets random too; new targets every ``hold_s``."""
    rng = np.random.default_rng(seed)
    names = RobotTasks.of(robot)
    start = ik.task_poses(robot.q_neutral)
    centres = body_points(robot, robot.q_neutral)
    side = {names.left: "left", names.right: "right"}
    hand_geoms = {
        hand: [g for g in centres if not g.startswith(side[hand]) and g[:2] != side[hand][:2]]
        for hand in (names.left, names.right)
    }
    segments: list[Targets] = []
    for _ in range(64):
        out = dict(start)
        for hand in (names.left, names.right):
            g = hand_geoms[hand][rng.integers(len(hand_geoms[hand]))]
            out[hand] = pin.SE3(random_rotation(rng), centres[g] + rng.normal(scale=0.03, size=3))
        out[names.head] = pin.SE3(
            pin.exp3(rng.normal(scale=0.5, size=3)) @ start[names.head].rotation, np.zeros(3)
        )
        segments.append(out)
    return lambda k, t: segments[int(t / hold_s) % len(segments)]


def swap_hands(robot: RobotModel, ik: TeleopIk, speed_m_s: float = 3.0) -> Scenario:
    """Hand targets swap places and back, moving at ``speed_m_s``, orientations kept."""
    names = RobotTasks.of(robot)
    start = ik.task_poses(robot.q_neutral)
    pl, pr = start[names.left].translation, start[names.right].translation
    span = float(np.linalg.norm(pr - pl))

    def targets(k: int, t: float) -> Targets:
        u = (t * speed_m_s / span) % 2.0
        a = u if u < 1.0 else 2.0 - u
        out = dict(start)
        out[names.left] = pin.SE3(start[names.left].rotation, (1 - a) * pl + a * pr)
        out[names.right] = pin.SE3(start[names.right].rotation, (1 - a) * pr + a * pl)
        return out

    return targets


def teleports(robot: RobotModel, ik: TeleopIk, seed: int, every_s: float = 0.25) -> Scenario:
    """Every ``every_s`` each hand target jumps 0.5 m (towards and through the body) and its
    orientation flips by 180 degrees about a random axis."""
    rng = np.random.default_rng(seed)
    names = RobotTasks.of(robot)
    start = ik.task_poses(robot.q_neutral)
    segments: list[Targets] = []
    current = {h: pin.SE3(start[h]) for h in (names.left, names.right)}
    centre = np.mean([start[names.left].translation, start[names.right].translation], axis=0)
    for _ in range(64):
        out = dict(start)
        for hand in (names.left, names.right):
            direction = centre - current[hand].translation + rng.normal(scale=0.15, size=3)
            direction /= np.linalg.norm(direction)
            axis = rng.normal(size=3)
            flip = pin.exp3(math.pi * axis / np.linalg.norm(axis))
            current[hand] = pin.SE3(
                flip @ current[hand].rotation, current[hand].translation + 0.5 * direction
            )
            if np.linalg.norm(current[hand].translation - centre) > 0.6:
                current[hand].translation = centre + rng.normal(scale=0.1, size=3)
            out[hand] = pin.SE3(current[hand])
        segments.append(out)
    return lambda k, t: segments[int(t / every_s) % len(segments)]


def oscillation(robot: RobotModel, ik: TeleopIk, hz: float = 5.0, amp_m: float = 0.15) -> Scenario:
    """Both hand targets oscillate at ``hz`` through the chest (out of phase), head nods."""
    names = RobotTasks.of(robot)
    start = ik.task_poses(robot.q_neutral)
    centres = body_points(robot, robot.q_neutral)
    torso = np.mean(
        [c for g, c in centres.items() if not g.startswith(("l", "r", "head", "base", "mount"))],
        axis=0,
    )

    def targets(k: int, t: float) -> Targets:
        s = math.sin(2 * math.pi * hz * t)
        out = dict(start)
        for sign, hand in ((1.0, names.left), (-1.0, names.right)):
            p = 0.5 * (start[hand].translation + torso)
            p = p + sign * s * amp_m * np.array([1.0, -0.5 * sign, 0.3])
            out[hand] = pin.SE3(start[hand].rotation, p)
        out[names.head] = pin.SE3(
            pin.exp3(np.array([0.0, 0.4 * s, 0.0])) @ start[names.head].rotation, np.zeros(3)
        )
        return out

    return targets


def lock_held_inside(robot: RobotModel, ik: TeleopIk) -> Scenario:
    """The hand-offset lock engaged at neutral (weight as configured), then the left hand
    held at a target inside the head and the right hand inside the left forearm."""
    names = RobotTasks.of(robot)
    q = robot.q_neutral
    start = ik.task_poses(q)
    relative = ik.relative_poses(q)[names.lock]
    centres = body_points(robot, q)
    head = next(c for g, c in centres.items() if g.startswith(("head", "skull")))
    forearm = next(
        c for g, c in centres.items() if g.startswith(("left_forearm", "l_fore", "l_ulna"))
    )
    out = dict(start)
    out[names.left] = pin.SE3(start[names.left].rotation, head)
    out[names.right] = pin.SE3(start[names.right].rotation, forearm)
    out[names.lock] = relative
    return lambda k, t: out


def in_penetration_beyond_limits(robot: RobotModel, side: str = "left") -> np.ndarray:
    """Every joint of one arm 0.05 rad beyond its upper limit (rest at neutral)."""
    q = robot.q_neutral.copy()
    arm = robot.config.hands[side].task
    dofs = robot.joint_set_dofs(robot.config.tasks[arm].joint_set)
    q[dofs] = robot.q_upper[dofs] + 0.05
    return q


# -- Tests of the harness ---------------------------------------------------------------------


@pytest.mark.parametrize("robot_name", ["ik_astro", "ik_twin7"])
def test_checker_covers_every_listed_pair_and_more(
    robot_name: str, request: pytest.FixtureRequest
) -> None:
    """The independent checker's pairs include every pair the IK checks, and agree on their
    distances; at neutral nothing is in contact."""
    robot: RobotModel = request.getfixturevalue(robot_name)
    checker = IndependentChecker(robot)
    ik = TeleopIk(robot)
    mine = {frozenset(p): i for i, p in enumerate(checker.pair_names)}
    listed = [frozenset(p) for p in ik.pair_names]
    ignored = {frozenset(p) for p in checker.ignored_in_contact}
    assert all(p in mine or p in ignored for p in listed)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(robot.q_lower, robot.q_upper)
        d_ik, d_ch = ik.pair_distances(q), checker.distances(q)
        for p, d in zip(listed, d_ik, strict=True):
            if p in mine:
                assert d == pytest.approx(d_ch[mine[p]], abs=1e-9)
    assert checker.closest(robot.q_neutral)[0] > 0.0


def test_checker_sees_pairs_beyond_the_adjacency_rule(ik_astro: RobotModel) -> None:
    """torso_link - upper arm (no joint between them, three joints apart) is checked."""
    checker = IndependentChecker(ik_astro)
    names = {frozenset(p) for p in checker.pair_names}
    assert frozenset(("torso_link_0", "left_upper_arm_0")) in names


def test_executed_run_follows_a_feasible_command_and_flags_contact(ik_astro: RobotModel) -> None:
    """A run at rest measures zero reference error; a configuration in penetration is seen."""
    ik = TeleopIk(ik_astro)
    checker = IndependentChecker(ik_astro)
    report = run_executed(ik, checker, lambda k, t: {}, 20)
    assert report.max_ref_error_rad == 0.0 and report.failures == 0
    assert report.min_executed_m == pytest.approx(checker.closest(ik_astro.q_neutral)[0])
    q = in_penetration_beyond_limits(ik_astro)
    assert checker.closest(np.clip(q, ik_astro.q_lower, ik_astro.q_upper))[0] < 0.0
