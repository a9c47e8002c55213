"""Which collision pairs a robot checks: chosen by geometry, not by kinematic ancestry.

Every pair of collision geometries on two different rigid bodies is checked, except
(each ignored pair keeps its reason, see :class:`IgnoredPair`):

1. ``configured``: the robot config's ``collision.ignore`` (link or geometry names, with the
   config's stated reason);
2. ``in contact at the neutral posture, across a joint``: two bodies joined by joints (with no
   body carrying geometry between them: a shoulder housed in the torso, an elbow's two halves)
   whose shapes overlap where the robot starts: a barrier cannot act on a pair it starts
   inside. Two bodies *not* so joined that overlap at neutral are a config error (the neutral
   posture, or the shapes, are wrong), reported all at once;
3. ``always in contact``: they overlap in every one of ``samples`` random in-limit postures
   (a seeded, repeatable draw): no motion can separate them, so checking them only costs.

Two geometries on the same joint (one rigid body) are never a pair. Bodies joined by a joint
are *not* skipped for that reason alone: an upper arm is checked against the lower torso it
can swing into, and only its housing in the shoulder (in contact at neutral) is ignored. This
is the MoveIt setup assistant's "default" and "always" rules, without its "adjacent" and
"never in contact" ones (a pair that random samples never bring together may still meet).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from astro_teleop.common.config import ConfigError

CONTACT_SAMPLES = 100
"""Random in-limit postures drawn to find the pairs always in contact [count]."""
SAMPLE_SEED = 20261216
"""Seed of that draw: the same robot config always checks the same pairs."""


@dataclass(frozen=True)
class IgnoredPair:
    """A pair of geometries that is not checked, and why."""

    a: str
    b: str
    reason: str


def _configured(
    model: pin.Model, geom_model: pin.GeometryModel, ignore: list[tuple[str, ...]]
) -> dict[frozenset[str], str]:
    """The config's ignore entries as ``{link or geometry names} -> reason``."""
    objects = list(geom_model.geometryObjects)
    known = sorted({model.frames[o.parentFrame].name for o in objects} | {o.name for o in objects})
    out: dict[frozenset[str], str] = {}
    for k, entry in enumerate(ignore):
        if len(entry) not in (2, 3):
            raise ConfigError(
                f"collision.ignore[{k}]", f"expected [a, b] or [a, b, reason], got {list(entry)}"
            )
        for side, name in enumerate(entry[:2]):
            if name not in known:
                raise ConfigError(
                    f"collision.ignore[{k}][{side}]",
                    f"unknown link or geometry {name!r}; valid choices: {', '.join(known)}",
                )
        reason = entry[2] if len(entry) == 3 else "listed in collision.ignore"
        out[frozenset(entry[:2])] = f"configured: {reason}"
    return out


def select_pairs(
    model: pin.Model,
    geom_model: pin.GeometryModel,
    q_neutral: np.ndarray,
    q_lower: np.ndarray,
    q_upper: np.ndarray,
    ignore: list[tuple[str, ...]],
    samples: int = CONTACT_SAMPLES,
) -> tuple[list[tuple[int, int]], list[IgnoredPair]]:
    """Geometry index pairs to check, and the pairs ignored with their reasons.

    Args:
        model / geom_model: the robot's kinematic and collision models (no pairs yet).
        q_neutral: the neutral posture [rad].
        q_lower / q_upper: joint limits [rad] of the random postures.
        ignore: ``collision.ignore`` entries, ``[a, b]`` or ``[a, b, reason]``.
        samples: random postures for the "always in contact" rule.
    """
    objects = list(geom_model.geometryObjects)
    link_of = [model.frames[o.parentFrame].name for o in objects]
    configured = _configured(model, geom_model, ignore)
    with_geometry = {o.parentJoint for o in objects}

    def geometry_parent(joint: int) -> int | None:
        """The nearest ancestor joint of ``joint`` that carries geometry (0: the root body)."""
        j = int(model.parents[joint]) if joint > 0 else None
        while j is not None and j not in with_geometry and j > 0:
            j = int(model.parents[j])
        return j

    def joined(ja: int, jb: int) -> bool:
        return geometry_parent(ja) == jb or geometry_parent(jb) == ja

    ignored: list[IgnoredPair] = []
    candidates: list[tuple[int, int]] = []
    for a in range(len(objects)):
        for b in range(a + 1, len(objects)):
            if objects[a].parentJoint == objects[b].parentJoint:
                continue  # one rigid body
            names_a = {link_of[a], objects[a].name}
            names_b = {link_of[b], objects[b].name}
            reason = next(
                (
                    configured[frozenset((x, y))]
                    for x in names_a
                    for y in names_b
                    if frozenset((x, y)) in configured
                ),
                None,
            )
            if reason is not None:
                ignored.append(IgnoredPair(objects[a].name, objects[b].name, reason))
            else:
                candidates.append((a, b))
    if not candidates:
        return [], ignored

    probe = geom_model.copy()
    probe.removeAllCollisionPairs()
    for a, b in candidates:
        probe.addCollisionPair(pin.CollisionPair(a, b))
    probe_data = pin.GeometryData(probe)
    data = model.createData()

    def distances(q: np.ndarray) -> np.ndarray:
        pin.computeDistances(model, data, probe, probe_data, q)
        return np.array([r.min_distance for r in probe_data.distanceResults])

    at_neutral = distances(q_neutral)
    rng = np.random.default_rng(SAMPLE_SEED)
    always = np.ones(len(candidates), dtype=bool)
    for _ in range(samples):
        always &= distances(rng.uniform(q_lower, q_upper)) <= 0.0
        if not always.any():
            break
    checked: list[tuple[int, int]] = []
    wrong: list[str] = []
    for k, (a, b) in enumerate(candidates):
        name_a, name_b = objects[a].name, objects[b].name
        if at_neutral[k] <= 0.0 and not joined(objects[a].parentJoint, objects[b].parentJoint):
            wrong.append(f"({name_a}, {name_b}) at {at_neutral[k] * 1e3:.1f} mm")
        elif at_neutral[k] <= 0.0:
            ignored.append(
                IgnoredPair(
                    name_a,
                    name_b,
                    f"in contact at the neutral posture, across a joint "
                    f"({at_neutral[k] * 1e3:.1f} mm)",
                )
            )
        elif always[k]:
            ignored.append(
                IgnoredPair(name_a, name_b, f"always in contact ({samples} random postures)")
            )
        else:
            checked.append((a, b))
    if wrong:
        raise ConfigError(
            "collision.ignore",
            f"{len(wrong)} pair(s) of bodies not joined by a joint are in contact at the neutral "
            f"posture: {', '.join(wrong)}; change the neutral posture or the shapes, or add the "
            "pairs to the ignore list with a reason",
        )
    return checked, ignored
