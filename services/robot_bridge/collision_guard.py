r"""The bridge's collision guard: a reflex on the clearance of the reference it is about to send.

The IK keeps the robot out of self-collision with a barrier; the guard is the layer beneath it,
in the bridge, independent of the IK and of whatever commands arrive. Before each tick the
bridge asks the guard about its **next limited reference** ``q_next`` (the setpoint after the
:class:`~astro_teleop.services.robot_bridge.limiter.MotionLimiter`), with its own copy of the
robot's collision model (:func:`~astro_teleop.common.robot_model.load_robot`: the checked
pairs of ``collision_model``, signed distances by coal through pinocchio's
``computeDistances``). The *clearance* ``c(q)`` is the smallest signed distance over those
pairs [m].

States and transitions (``floor`` = ``collision_floor_m``, ``release`` = ``collision_release_m``,
``floor < release``):

- **clear**: a commanded ``q_next`` with ``c(q_next) >= floor`` is taken. One with
  ``c(q_next) < floor`` is not: the guard **trips** (``latched``, ``collision_guard_trips`` + 1)
  and the bridge brakes instead, with the limiter's own braking from its current state (within
  the acceleration limit; the reference continues from where it is, it never jumps).
- **latched** (bridge mode ``fault``, status ``fault: collision_guard: ...``): braking is never
  blocked; once at rest the reference holds. A commanded ``q_next`` is taken only if it does
  not decrease the clearance, ``c(q_next) >= c(q)``: the operator (or the IK, which re-anchors
  when the bridge leaves ``following``) can pull the arm out, but cannot push it further in.
  The clearance is thus non-decreasing while latched (braking aside). The guard releases when
  the reference's clearance is back at ``release`` or more; the bridge then follows normally.
  A reference that reaches ``c < floor`` without being commanded (braking after a watchdog
  trip, a robot started in contact) latches the guard too.

Why this resumption rule: an explicit reset would leave a held robot stuck until someone
finds the button, and the bridge has no reset channel; resuming on any fresh command would
let the same commander push straight back in. "Only motions that move apart" is what a robot
controller's reflex does: it lets you back out. The hysteresis band ``[floor, release)``
keeps it from chattering: while latched, the mode stays ``fault`` even while pulling out, so
noise around the floor cannot flip it; once released it needs a motion of the whole band
(``release - floor``) towards contact to trip again.

Bound on the floor's overshoot: the guard checks ``q_next`` before it is sent, so the last
reference taken has ``c >= floor``; braking from its velocity ``v`` then moves each joint by at
most ``v_j^2 / (2 a_j)`` (the limiter's discrete braking is a right Riemann sum of the
continuous one). With the lever arms ``R_j`` below, the reference's clearance stays at or above

.. math::

    floor - \sum_j R_j\, v_j^2 / (2 a_j).

The guard is a last resort: for its floor to hold at speed the commands must already respect
braking distance (the IK's job).

**Cost: only what can be within reach.** A full evaluation (forward kinematics, geometry
placements and every pair's distance; only the closest pair is read back, since
``computeDistances`` returns its index and reading every result from Python costs ~3 µs a
pair) takes ~9 µs through the guard for Astro's 65 capsule pairs on an idle 2-core VM
(~20-35 µs under load; convex hulls cost several times more). It is skipped while a rigorous
lower bound already clears ``release``: after a full evaluation at ``q_e`` with clearance
``c_e``,

.. math::

    c(q) \ge c_e - \sum_j R_j\, |q_j - q_{e,j}|,

where ``R_j`` [m/rad, or m/m for a prismatic joint] bounds how far any point of any checked
geometry moves per unit motion of joint ``j`` relative to the other geometry of its pair:
for a revolute joint, the distance from its origin to any point of a geometry it moves
(``sum`` of the link offsets down the chain, plus the geometry's offset and bounding radius);
for a prismatic joint, 1. A joint that moves both geometries of a pair rigidly does not
count for that pair. The signed distance of convex shapes is 1-Lipschitz in each shape's
largest point displacement (the support-function form ``max_n min_b n.b - max_a n.a``), so
the bound holds in penetration too. Far from contact (most of the time) a check is that
17-term bound (~2-4 µs); near contact, one full evaluation a tick; a latched guard refusing a
command, two (the refused reference and the braking one; at rest the second is cached).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from astro_teleop.common.config import ConfigError
from astro_teleop.common.robot_model import RobotModel

log = logging.getLogger("astro_teleop.bridge")


@dataclass(frozen=True)
class Clearance:
    """The clearance of one reference.

    Attributes:
        distance_m: smallest signed distance over the checked pairs [m] when ``pair >= 0``;
            otherwise a lower bound of it, at least the release distance.
        pair: index of the closest pair in the guard's ``pairs``; -1 when only bounded.
    """

    distance_m: float
    pair: int = -1

    @property
    def exact(self) -> bool:
        """True when ``distance_m`` is the computed distance (not a bound)."""
        return self.pair >= 0


def lever_arms(robot: RobotModel) -> np.ndarray:
    """``R_j``: how far any point of a checked geometry can move, relative to the other geometry
    of its pair, per unit motion of joint ``j`` [m/rad; m/m for prismatic joints], in q order.

    Raises:
        ConfigError: a joint that is neither revolute nor prismatic, or a prismatic joint with
            an infinite position limit (no bound on its travel).
    """
    model, geoms = robot.model, robot.collision_model
    n = int(model.nv)
    kinds: dict[int, str] = {}
    for j in range(1, model.njoints):
        short = model.joints[j].shortname()
        if short.startswith("JointModelR"):
            kinds[j] = "revolute"
        elif short.startswith("JointModelP"):
            kinds[j] = "prismatic"
        else:
            raise ConfigError(
                "urdf",
                f"joint {model.names[j]!r} ({short}): the collision guard supports "
                "revolute and prismatic joints",
            )
    # reach[g, v]: bound on the displacement of geometry g per unit motion of dof v; and
    # moved[g, v]: whether dof v moves geometry g at all.
    reach = np.zeros((len(geoms.geometryObjects), n))
    moved = np.zeros_like(reach, dtype=bool)
    for g, obj in enumerate(geoms.geometryObjects):
        shape = obj.geometry
        shape.computeLocalAABB()
        arm = (
            float(np.linalg.norm(obj.placement.translation))
            + float(np.linalg.norm(np.asarray(shape.aabb_center)))
            + float(shape.aabb_radius)
        )  # from the origin of the geometry's joint to any of its points [m]
        j = int(obj.parentJoint)
        while j > 0:
            v = int(model.joints[j].idx_v)
            moved[g, v] = True
            reach[g, v] = 1.0 if kinds[j] == "prismatic" else arm
            if kinds[j] == "prismatic":
                travel = max(abs(model.lowerPositionLimit[v]), abs(model.upperPositionLimit[v]))
                if not np.isfinite(travel):
                    raise ConfigError(
                        "urdf", f"prismatic joint {model.names[j]!r} needs finite limits"
                    )
                arm += float(travel)
            arm += float(np.linalg.norm(model.jointPlacements[j].translation))
            j = int(model.parents[j])
    out = np.zeros(n)
    for pair in geoms.collisionPairs:
        a, b = int(pair.first), int(pair.second)
        only_a = moved[a] & ~moved[b]
        only_b = moved[b] & ~moved[a]
        out = np.maximum(out, np.where(only_a, reach[a], 0.0) + np.where(only_b, reach[b], 0.0))
    return out


class CollisionGuard:
    """Latches on a reference closer than the floor; lets it move only apart until released.

    Args:
        robot: the loaded robot (its ``collision_model`` with its checked pairs); the guard
            keeps its own ``Data`` and ``GeometryData``.
        floor_m: clearance below which a commanded reference is refused and the guard trips
            [m], > 0.
        release_m: clearance at or above which a latched guard releases [m], > ``floor_m``.

    Raises:
        ConfigError: bad distances, no checked pair, or a neutral posture closer than
            ``release_m`` (the guard could never release there).
    """

    def __init__(self, robot: RobotModel, floor_m: float, release_m: float) -> None:
        if not floor_m > 0.0:
            raise ConfigError("collision_floor_m", f"must be > 0 for a guard, got {floor_m}")
        if not release_m > floor_m:
            raise ConfigError(
                "collision_release_m",
                f"must exceed collision_floor_m ({floor_m} m), got {release_m}",
            )
        if not robot.collision_model.collisionPairs:
            raise ConfigError("collision", "the robot has no checked collision pair")
        self.floor_m = float(floor_m)
        self.release_m = float(release_m)
        self._model = robot.model
        self._data = robot.model.createData()
        self._geoms = robot.collision_model
        self._gdata = pin.GeometryData(robot.collision_model)
        self.pairs: list[tuple[str, str]] = list(robot.collision_pairs)
        """Checked pairs by geometry name, in ``collisionPairs`` order."""
        self.lever_arm_m = lever_arms(robot)
        """``R_j`` of the module docstring [m/rad or m/m], q order."""
        self.latched = False
        """Tripped and not yet released (the bridge reports ``fault: collision_guard``)."""
        self.trips = 0
        self.evaluations = 0
        """Full evaluations (all pairs); the other checks were cleared by the bound."""
        self.current = Clearance(np.inf)
        """Clearance of the reference last taken (committed)."""
        self.tripped_at = Clearance(np.inf)
        """Clearance that tripped the guard last (the refused reference's, or a braking one)."""
        self._anchor_q = np.asarray(robot.q_neutral, dtype=float).copy()
        self._anchor_c = -np.inf  # no evaluation yet: the first check evaluates
        self._anchor_k = -1
        neutral = self.clearance(robot.q_neutral)
        if neutral.distance_m < release_m:
            a, b = self.pairs[neutral.pair]
            raise ConfigError(
                "collision_release_m",
                f"{release_m} m exceeds the clearance at the neutral posture "
                f"({a} vs {b} at {neutral.distance_m * 1e3:.1f} mm): the guard could not release",
            )

    # ------------------------------------------------------------------ distances

    def clearance(self, q: np.ndarray) -> Clearance:
        """Clearance of ``q`` [rad], q order: exact when below ``release_m``, else possibly a
        lower bound (at least ``release_m``)."""
        dq = np.abs(q - self._anchor_q)
        bound = self._anchor_c - float(self.lever_arm_m @ dq)
        if bound >= self.release_m:
            return Clearance(bound)
        if self._anchor_k >= 0 and not dq.any():  # the same reference again (held at rest)
            return Clearance(self._anchor_c, self._anchor_k)
        k = int(pin.computeDistances(self._model, self._data, self._geoms, self._gdata, q))
        c = float(self._gdata.distanceResults[k].min_distance)
        self.evaluations += 1
        self._anchor_q = np.array(q, dtype=float)
        self._anchor_c, self._anchor_k = c, k
        return Clearance(c, k)

    # ------------------------------------------------------------------ decisions

    def admit(self, q_next: np.ndarray) -> bool:
        """Whether a *commanded* next reference ``q_next`` [rad] may be taken; trips if not
        latched and it is below the floor. On True, it is the new :attr:`current`."""
        c = self.clearance(q_next)
        if not self.latched:
            if c.distance_m >= self.floor_m:
                self.current = c
                return True
            self._trip(c)
            return False
        if c.distance_m >= self.release_m:
            self._release(c)
            self.current = c
            return True
        if c.distance_m >= self.current.distance_m:
            self.current = c  # moving apart (or sideways at equal clearance): pulled out
            return True
        return False

    def observe(self, q: np.ndarray) -> None:
        """A reference taken without asking (braking, a reset to the measured state): never
        refused; latches the guard below the floor, releases it at ``release_m``."""
        c = self.clearance(q)
        self.current = c
        if not self.latched and c.distance_m < self.floor_m:
            self._trip(c)
        elif self.latched and c.distance_m >= self.release_m:
            self._release(c)

    def _trip(self, c: Clearance) -> None:
        self.latched = True
        self.trips += 1
        self.tripped_at = c
        log.error(
            "collision guard: %s; braking to a hold, following only commands that move apart "
            "until %.1f mm",
            self.describe(c),
            self.release_m * 1e3,
        )

    def _release(self, c: Clearance) -> None:
        self.latched = False
        log.warning("collision guard released: clearance %s", self.describe(c))

    # ------------------------------------------------------------------ reporting

    def describe(self, c: Clearance) -> str:
        """``<geometry> vs <geometry> at <d> mm`` (or ``>= <d> mm`` when only bounded)."""
        if not c.exact:
            return f">= {c.distance_m * 1e3:.1f} mm"
        a, b = self.pairs[c.pair]
        return f"{a} vs {b} at {c.distance_m * 1e3:.1f} mm"

    def status(self) -> str:
        """The bridge's fault status while latched: the tripping pair and the current one."""
        return (
            f"collision_guard: {self.describe(self.current)} (floor "
            f"{self.floor_m * 1e3:.1f} mm, tripped at {self.describe(self.tripped_at)}); "
            f"follows only commands that move apart, until {self.release_m * 1e3:.1f} mm"
        )

    def summary(self) -> str:
        """One line for the start-up log."""
        return (
            f"collision guard on: floor {self.floor_m * 1e3:.1f} mm, release "
            f"{self.release_m * 1e3:.1f} mm, {len(self.pairs)} pairs"
        )
