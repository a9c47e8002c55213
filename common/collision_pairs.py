"""Which collision pairs a robot checks: chosen by geometry, not by kinematic ancestry.

Every pair of collision geometries on two different rigid bodies is checked, except
(each ignored pair keeps its reason, see :class:`IgnoredPair`):

1. ``configured``: the robot config's ``collision.ignore`` (link or geometry names, with the
   config's stated reason), and ``srdf``: the ``<disable_collisions link1 link2 reason>``
   entries of the SRDF named by ``collision.srdf`` (:func:`srdf_ignore_entries`, the SRDF's
   reason kept);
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
:func:`propose_ignore` applies all four, as ``astro-teleop robot pairs`` proposes them.

Checked pairs closer at neutral than ``warn_below_m`` (the barrier's margin plus relaxation:
the barrier already pushes there) are reported in one ``logging.warning``.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from astro_teleop.common.config import ConfigError

CONTACT_SAMPLES = 100
"""Random in-limit postures drawn to find the pairs always in contact [count]."""
SAMPLE_SEED = 20261216
"""Seed of that draw: the same robot config always checks the same pairs."""

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class IgnoredPair:
    """A pair of geometries that is not checked, and why."""

    a: str
    b: str
    reason: str


def _configured(
    model: pin.Model,
    geom_model: pin.GeometryModel,
    ignore: list[tuple[str, ...]],
    srdf: list[tuple[str, str, str]] = (),
) -> dict[frozenset[str], str]:
    """The config's ignore entries (then the SRDF's, for pairs the config does not name) as
    ``{link or geometry names} -> reason``."""
    objects = list(geom_model.geometryObjects)
    known = sorted({model.frames[o.parentFrame].name for o in objects} | {o.name for o in objects})
    out: dict[frozenset[str], str] = {
        frozenset((a, b)): f"srdf: {reason}" for a, b, reason in srdf if a != b
    }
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
    srdf: list[tuple[str, str, str]] = (),
    warn_below_m: float = 0.0,
) -> tuple[list[tuple[int, int]], list[IgnoredPair]]:
    """Geometry index pairs to check, and the pairs ignored with their reasons.

    Args:
        model / geom_model: the robot's kinematic and collision models (no pairs yet).
        q_neutral: the neutral posture [rad].
        q_lower / q_upper: joint limits [rad] of the random postures.
        ignore: ``collision.ignore`` entries, ``[a, b]`` or ``[a, b, reason]``.
        samples: random postures for the "always in contact" rule.
        srdf: ``(link1, link2, reason)`` of the SRDF's disabled pairs (:func:`srdf_ignore_entries`).
        warn_below_m: checked pairs closer than this at neutral [m] are logged as a warning.

    Raises:
        ConfigError: every pair of bodies not joined by a joint in contact at neutral, at once.
    """
    objects = list(geom_model.geometryObjects)
    link_of = [model.frames[o.parentFrame].name for o in objects]
    configured = _configured(model, geom_model, ignore, srdf)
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
    close: list[str] = []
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
            if at_neutral[k] < warn_below_m:
                close.append(f"({name_a}, {name_b}) at {at_neutral[k] * 1e3:.1f} mm")
    if close and not wrong:
        log.warning(
            "%d checked pair(s) closer at the neutral posture than the barrier's margin + "
            "relaxation (%.1f mm), so the barrier pushes them apart from the start: %s",
            len(close),
            warn_below_m * 1e3,
            ", ".join(close),
        )
    if wrong:
        raise ConfigError(
            "collision.ignore",
            f"{len(wrong)} pair(s) of bodies not joined by a joint are in contact at the neutral "
            f"posture: {', '.join(wrong)}; change the neutral posture or the shapes, or add the "
            "pairs to the ignore list with a reason",
        )
    return checked, ignored


def srdf_ignore_entries(
    model: pin.Model, geom_model: pin.GeometryModel, srdf_path: Path
) -> list[tuple[str, str, str]]:
    """``(link1, link2, reason)`` of every ``<disable_collisions>`` entry of an SRDF whose two
    links carry collision geometry (the others name no pair; pinocchio's
    ``removeCollisionPairs`` skips them too). Reason "" becomes ``"(no reason given)"``.

    Raises:
        ConfigError: ``collision.srdf`` for a missing or unreadable file, or a link the URDF
            does not have.
    """
    key = "collision.srdf"
    if not srdf_path.is_file():
        raise ConfigError(key, f"SRDF file not found: {srdf_path}")
    try:
        root = ET.parse(srdf_path).getroot()
    except ET.ParseError as exc:
        raise ConfigError(key, f"cannot parse {srdf_path}: {exc}") from None
    with_geometry = {model.frames[o.parentFrame].name for o in geom_model.geometryObjects}
    entries: list[tuple[str, str, str]] = []
    for k, element in enumerate(root.iter("disable_collisions")):
        links = (element.get("link1", ""), element.get("link2", ""))
        for name in links:
            if not model.existFrame(name):
                raise ConfigError(
                    key, f"{srdf_path.name}: disable_collisions #{k} names unknown link {name!r}"
                )
        if links[0] in with_geometry and links[1] in with_geometry:
            reason = element.get("reason") or "(no reason given)"
            entries.append((links[0], links[1], reason))
    return entries


@dataclass(frozen=True)
class ProposedPair:
    """A pair of links the MoveIt-style rules propose to ignore, and the rule that did."""

    a: str
    b: str
    reason: str


def propose_ignore(
    model: pin.Model,
    geom_model: pin.GeometryModel,
    q_neutral: np.ndarray,
    q_lower: np.ndarray,
    q_upper: np.ndarray,
    samples: int,
    seed: int = SAMPLE_SEED,
) -> tuple[list[ProposedPair], int]:
    """Link pairs to ignore by the MoveIt setup assistant's rules, and the pairs kept [count].

    Over every pair of links carrying geometry on two different bodies (contact between two
    links: any of their geometry pairs at signed distance <= 0), in this order:

    * ``Adjacent``: the two bodies are joined by a joint (no body with geometry between);
    * ``Default``: in contact at the neutral posture;
    * ``Always``: in contact in every one of ``samples`` random in-limit postures;
    * ``Never``: in contact in none of them. MoveIt's default is 10 000 samples; fewer
      samples make "never" less certain (a pair that rarely meets may be listed).

    The draw is seeded (``seed``): the same robot gets the same proposal.
    """
    objects = list(geom_model.geometryObjects)
    link_of = [model.frames[o.parentFrame].name for o in objects]
    body = {link_of[i]: objects[i].parentJoint for i in range(len(objects))}
    with_geometry = set(body.values())

    def geometry_parent(joint: int) -> int:
        j = int(model.parents[joint]) if joint > 0 else 0
        while j > 0 and j not in with_geometry:
            j = int(model.parents[j])
        return j

    links = sorted(body, key=lambda n: link_of.index(n))
    link_pairs = [(a, b) for i, a in enumerate(links) for b in links[i + 1 :] if body[a] != body[b]]
    probe = geom_model.copy()
    probe.removeAllCollisionPairs()
    owner: list[int] = []
    for p, (la, lb) in enumerate(link_pairs):
        for ga in (g for g in range(len(objects)) if link_of[g] == la):
            for gb in (g for g in range(len(objects)) if link_of[g] == lb):
                probe.addCollisionPair(pin.CollisionPair(ga, gb))
                owner.append(p)
    owner_arr = np.array(owner, dtype=np.intp)
    probe_data = pin.GeometryData(probe)
    data = model.createData()

    def contact(q: np.ndarray) -> np.ndarray:
        pin.computeCollisions(model, data, probe, probe_data, q, False)
        hit = np.array([r.isCollision() for r in probe_data.collisionResults], dtype=bool)
        out = np.zeros(len(link_pairs), dtype=bool)
        out[owner_arr[hit]] = True
        return out

    at_neutral = contact(q_neutral)
    rng = np.random.default_rng(seed)
    count = np.zeros(len(link_pairs), dtype=np.int64)
    for _ in range(samples):
        count += contact(rng.uniform(q_lower, q_upper))
    proposed: list[ProposedPair] = []
    for p, (la, lb) in enumerate(link_pairs):
        ja, jb = body[la], body[lb]
        if geometry_parent(ja) == jb or geometry_parent(jb) == ja:
            reason = "Adjacent"
        elif at_neutral[p]:
            reason = "Default"
        elif samples and count[p] == samples:
            reason = f"Always (in contact in all {samples} samples)"
        elif samples and count[p] == 0:
            reason = f"Never (in contact in none of {samples} samples)"
        else:
            continue
        proposed.append(ProposedPair(la, lb, reason))
    return proposed, len(link_pairs) - len(proposed)
