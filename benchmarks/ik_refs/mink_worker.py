"""Worker: mink (differential IK on MuJoCo), in its own venv.

The robot as a MuJoCo model (:func:`urdf_to_mjcf`): one body per URDF link, placed by its
joint's origin, a hinge / slide joint with the URDF's axis and range for each revolute /
prismatic joint (fixed joints weld), a token inertia on every body (kinematics only), and the
problem's collision geometry as MuJoCo geoms of the same names (URDF cylinders become the
capsules the project reads: MuJoCo capsule size = radius and half the cylindrical length).

Set-up: ``mink.Configuration``; FrameTasks on the link bodies with pink's cost convention
(``cost = sqrt(weight)``) and gain ``min(1, K_p dt)``: hands (position and orientation), head
(orientation only), lean (head position cost on its x axis only) and yaw (torso orientation
cost on its z axis only), costs in the frames' own axes as in pink; PostureTask (cost
``posture_cost``) towards ``q0``; ConfigurationLimit, VelocityLimit (the problem's ``v_max``)
and CollisionAvoidanceLimit over the problem's pairs (``minimum_distance_from_collisions`` =
``collision_margin_m``, ``collision_detection_distance`` = ``collision_activation_m``, mink's
default gain 0.85: the approach speed of a pair is bounded by ``gain (d - d_min) / dt``);
``solve_ik(..., solver="daqp")``. A step: ``configuration.update(q)``, the targets,
``solve_ik``, ``configuration.integrate``; ``NoSolutionFound`` holds ``q``.

Run by the benchmark as ``python -m ik_refs.mink_worker`` (``benchmarks/`` on the path).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import mink
import mujoco
import numpy as np
from mink.exceptions import NoSolutionFound

from ik_refs.protocol import GeometrySpec, Problem
from ik_refs.worker import IkSolver, package_versions, serve

QP_SOLVER = "daqp"
TOKEN_MASS_KG = 0.01
"""Mass given to every body [kg] (MuJoCo needs one on moving bodies; IK ignores it)."""


def _floats(text: str | None, default: str) -> list[float]:
    return [float(v) for v in (text or default).split()]


def rpy_matrix(rpy: list[float]) -> np.ndarray:
    """URDF roll-pitch-yaw [rad] as a rotation matrix ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_quat(R: np.ndarray) -> list[float]:
    """Rotation matrix as MuJoCo's quaternion ``(w, x, y, z)``."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R, dtype=float).reshape(-1))
    return quat.tolist()


def _pose_attrs(element: ET.Element, position: np.ndarray, R: np.ndarray) -> None:
    element.set("pos", " ".join(f"{v:.17g}" for v in position))
    element.set("quat", " ".join(f"{v:.17g}" for v in matrix_quat(R)))


def _geom(parent: ET.Element, spec: GeometrySpec) -> None:
    T = np.reshape(spec.placement, (4, 4))
    if spec.shape == "capsule":
        size = [spec.size[0], 0.5 * spec.size[1]]
    elif spec.shape == "sphere":
        size = [spec.size[0]]
    elif spec.shape == "box":
        size = [0.5 * v for v in spec.size]
    else:
        raise ValueError(f"geometry {spec.name!r}: unknown shape {spec.shape!r}")
    geom = ET.SubElement(parent, "geom", name=spec.name, type=spec.shape)
    geom.set("size", " ".join(f"{v:.17g}" for v in size))
    _pose_attrs(geom, T[:3, 3], T[:3, :3])


def urdf_to_mjcf(urdf_path: str, geometries: list[GeometrySpec], name: str = "robot") -> str:
    """MJCF text of a URDF's kinematic tree, with ``geometries`` as its collision geoms.

    Raises:
        ValueError: a joint type other than revolute, continuous, prismatic or fixed, a tree
            without a single root, or a geometry on an unknown link.
    """
    urdf = ET.parse(urdf_path).getroot()
    links = [link.get("name", "") for link in urdf.findall("link")]
    joints = urdf.findall("joint")
    children: dict[str, list[ET.Element]] = {link: [] for link in links}
    child_links = set()
    for joint in joints:
        children[joint.find("parent").get("link")].append(joint)  # type: ignore[union-attr]
        child_links.add(joint.find("child").get("link"))  # type: ignore[union-attr]
    roots = [link for link in links if link not in child_links]
    if len(roots) != 1:
        raise ValueError(f"{urdf_path}: expected one root link, found {roots}")
    geoms: dict[str, list[GeometrySpec]] = {link: [] for link in links}
    for spec in geometries:
        if spec.link not in geoms:
            raise ValueError(f"geometry {spec.name!r} on unknown link {spec.link!r}")
        geoms[spec.link].append(spec)

    mjcf = ET.Element("mujoco", model=name)
    ET.SubElement(mjcf, "compiler", angle="radian", autolimits="true")
    world = ET.SubElement(mjcf, "worldbody")

    def add_body(parent: ET.Element, link: str, joint: ET.Element | None) -> None:
        body = ET.SubElement(parent, "body", name=link)
        if joint is not None:
            origin = joint.find("origin")
            xyz = _floats(None if origin is None else origin.get("xyz"), "0 0 0")
            rpy = _floats(None if origin is None else origin.get("rpy"), "0 0 0")
            _pose_attrs(body, np.array(xyz), rpy_matrix(rpy))
            kind = joint.get("type")
            if kind in ("revolute", "continuous", "prismatic"):
                axis = joint.find("axis")
                element = ET.SubElement(
                    body,
                    "joint",
                    name=joint.get("name", ""),
                    type="slide" if kind == "prismatic" else "hinge",
                    axis=" ".join(
                        str(v) for v in _floats(None if axis is None else axis.get("xyz"), "1 0 0")
                    ),
                )
                limit = joint.find("limit")
                if kind != "continuous" and limit is not None:
                    element.set(
                        "range", f"{float(limit.get('lower', 0))} {float(limit.get('upper', 0))}"
                    )
            elif kind != "fixed":
                raise ValueError(f"joint {joint.get('name')!r}: unsupported type {kind!r}")
        ET.SubElement(
            body,
            "inertial",
            pos="0 0 0",
            mass=str(TOKEN_MASS_KG),
            diaginertia=" ".join([str(TOKEN_MASS_KG * 1e-2)] * 3),
        )
        for spec in geoms[link]:
            _geom(body, spec)
        for child_joint in children[link]:
            add_body(body, child_joint.find("child").get("link"), child_joint)  # type: ignore[union-attr]

    add_body(world, roots[0], None)
    return ET.tostring(mjcf, encoding="unicode")


class MinkSolver(IkSolver):
    """mink on the problem's MuJoCo model (see the module docstring)."""

    name = "mink"

    def __init__(self, problem: Problem) -> None:
        super().__init__(problem)
        self.model = model = mujoco.MjModel.from_xml_string(
            urdf_to_mjcf(problem.urdf_path, problem.geometries)
        )
        self.q_index = np.array([model.joint(n).qposadr[0] for n in problem.joint_names])
        if sorted(self.q_index.tolist()) != list(range(model.nq)) or model.nq != problem.nv:
            raise ValueError(f"MuJoCo model has nq = {model.nq}, the problem {problem.nv} joints")
        for name, lo, hi in zip(problem.joint_names, problem.q_lower, problem.q_upper, strict=True):
            model.jnt_range[model.joint(name).id] = (lo, hi)  # the problem's, not the URDF's
        self.configuration = mink.Configuration(model)
        self.q_mj = np.zeros(model.nq)
        self.dt_s = problem.dt_s
        self.frame_tasks: list[mink.FrameTask] = []
        for spec in problem.tasks:
            w = math.sqrt(spec.weight)
            gain = min(1.0, spec.gain_per_s * problem.dt_s)
            if spec.type == "pose":
                position, orientation = w, math.sqrt(spec.weight * spec.orientation_weight)
            elif spec.type == "orientation":
                position, orientation = 0.0, w
            elif spec.type == "position_axis":
                position, orientation = [w if a == spec.axis else 0.0 for a in "xyz"], 0.0
            elif spec.type == "yaw":
                position, orientation = 0.0, [0.0, 0.0, w]
            else:
                raise ValueError(f"task {spec.name!r}: mink worker has no type {spec.type!r}")
            self.frame_tasks.append(
                mink.FrameTask(
                    spec.frame,
                    "body",
                    position_cost=position,
                    orientation_cost=orientation,
                    gain=gain,
                )
            )
        posture = mink.PostureTask(model, cost=problem.posture_cost)
        posture.set_target(self._to_mujoco(np.asarray(problem.q0)))
        self.tasks = [*self.frame_tasks, posture]
        collisions = mink.CollisionAvoidanceLimit(
            model,
            geom_pairs=[([a], [b]) for a, b in problem.pairs],
            minimum_distance_from_collisions=problem.collision_margin_m,
            collision_detection_distance=problem.collision_activation_m,
        )
        self.limits = [
            mink.ConfigurationLimit(model),
            mink.VelocityLimit(model, dict(zip(problem.joint_names, problem.v_max, strict=True))),
            collisions,
        ]
        self.n_pairs = len(collisions.geom_id_pairs)
        kept = {
            tuple(sorted((model.geom(a).name, model.geom(b).name)))
            for a, b in collisions.geom_id_pairs
        }
        dropped = [p for p in problem.pairs if tuple(sorted(p)) not in kept]
        self.notes = [
            f"CollisionAvoidanceLimit: approach speed <= {collisions.gain:g} (d - "
            f"{problem.collision_margin_m * 1e3:g} mm) / dt below "
            f"{problem.collision_activation_m * 1e3:g} mm; ConfigurationLimit gain 0.95; "
            "costs on the frames' own axes; every task moves every joint; no acceleration "
            f"limit; QP {QP_SOLVER}",
        ]
        if dropped:
            self.notes.append(
                f"mink drops {len(dropped)} pairs of parent-child or welded bodies: {dropped}"
            )

    def _to_mujoco(self, q: np.ndarray) -> np.ndarray:
        q_mj = np.empty(self.model.nq)
        q_mj[self.q_index] = q
        return q_mj

    def versions(self) -> dict[str, str]:
        return package_versions(["mink", "mujoco", "daqp", "qpsolvers", "numpy"])

    def reset(self, q: np.ndarray) -> None:
        self.configuration.update(self._to_mujoco(q))

    def prepare(self, targets: np.ndarray) -> list[mink.SE3]:
        return [mink.SE3.from_matrix(np.array(t, dtype=float)) for t in targets]

    def step(self, q: np.ndarray, targets: object) -> tuple[np.ndarray, bool]:
        q_mj = self.q_mj
        q_mj[self.q_index] = q
        self.configuration.update(q_mj)
        for task, target in zip(self.frame_tasks, targets, strict=True):  # type: ignore[call-overload]
            task.set_target(target)
        try:
            velocity = mink.solve_ik(
                self.configuration, self.tasks, self.dt_s, solver=QP_SOLVER, limits=self.limits
            )
        except NoSolutionFound:
            return np.array(q, dtype=float), False
        return self.configuration.integrate(velocity, self.dt_s)[self.q_index], True


if __name__ == "__main__":
    serve(MinkSolver)
