"""Robot model: a typed robot configuration (TOML) plus the Pinocchio models it describes.

A robot is one URDF and one TOML file. The TOML says everything robot-specific that the IK
and the services need (see ``docs/ik.md`` for every key); the code holds nothing
robot-specific, so a differently shaped upper body works by writing a new config.

Conventions:
    * Joint positions ``q`` [rad] (or [m] for prismatic joints), velocities [rad/s]. Only 1-DoF
      joints (revolute, prismatic) are *active*, so ``nq == nv`` and the order of ``q`` is the
      order of :attr:`RobotModel.joint_names`. Joints listed in ``joints.locked`` (names or
      shell patterns) are removed by ``pinocchio.buildReducedModel`` at their ``neutral``
      position (0 if unlisted), collision and visual geometry included; a ``floating`` root
      joint (a free-flyer) is always locked, at the URDF's root placement (the identity). Every
      joint that is not 1-DoF must be locked. :attr:`RobotModel.hardware_joint_names` are all
      1-DoF joints of the URDF (active and locked), the robot's full joint vector.
    * Extra frames (``frames.<name> = {parent, xyz, rpy}``) are added to the reduced model as
      operational frames; tasks, hands and the teleop frames may name them.
    * Paths in the TOML are relative to it, or ``dist://<distribution>/<path>``: a file of an
      installed Python distribution (``importlib.metadata``), e.g. example-robot-data's meshes.
    * Targets and task poses are expressed in the *base frame* (``base_frame``), a frame fixed
      to the universe (the pedestal). Pinocchio's world is the URDF root link.
    * URDF has no capsule element: with ``collision.cylinders_as_capsules`` (default) every
      collision ``<cylinder radius=r length=l>`` is read as a capsule of radius ``r`` whose
      cylindrical part has length ``l`` (total length ``l + 2 r``), which gives the
      self-collision barrier smooth signed-distance gradients.

Checked collision pairs are chosen by geometry (:mod:`astro_teleop.common.collision_pairs`):
every pair of geometries on two different bodies, except the configured ``collision.ignore``
entries (``[a, b]`` or ``[a, b, reason]``, link or geometry names), the pairs of bodies joined
by joints that are in contact at the neutral posture, and the pairs in contact in every one of a
seeded set of random postures. Other pairs in contact at neutral are a config error.
:attr:`RobotModel.ignored_pairs` lists each ignored pair with its reason.
"""

from __future__ import annotations

import fnmatch
import importlib.metadata
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import pinocchio as pin

from astro_teleop.common.collision_geometry import GeometryMode, LinkShape, convert_geometry
from astro_teleop.common.collision_pairs import IgnoredPair, select_pairs, srdf_ignore_entries
from astro_teleop.common.config import ConfigError, load_toml, require_positive
from astro_teleop.common.messages import TRACKER_NAMES

TaskType = Literal["pose", "orientation", "position_axis", "yaw", "posture", "relative_pose"]
"""Task types understood by the IK (``astro_teleop.services.ik_server.ik.tasks.TASK_TYPES``):

* ``pose``: 6-D pose of ``frame`` (position [m] and orientation [rad]).
* ``orientation``: 3-D orientation of ``frame`` [rad].
* ``position_axis``: 1-D position of ``frame`` along the base-frame ``axis`` [m].
* ``yaw``: 1-D rotation of ``frame`` about the base z axis [rad].
* ``posture``: joint positions of ``joint_set`` towards the neutral posture [rad]; needs no
  target and is active every step.
* ``relative_pose``: 6-D pose of ``frame_b`` in ``frame`` (``T_a^-1 T_b``, position [m] in
  ``frame``'s axes and orientation [rad]); its target is that relative pose (frame-free), given
  by the IK server while the hand-offset lock is engaged (no tracker).
"""

TrackerChoice = Literal["", "head", "left", "right", "waist"]
"""Trackers a task can follow: the wire names of ``TrackerPose.name`` ("" for ``posture``)."""

OperatorGroup = Literal["", "left_arm", "right_arm", "head", "torso"]
"""Operator joint sets (``OperatorState.engaged_sets``) a tracker-driven task belongs to: the
operator clutches them in and out as a whole."""

_ROBOTS_DIR = Path(__file__).resolve().parent / "robots"


@dataclass
class TaskConfig:
    """One IK task: which frame follows which tracker, through which joints."""

    type: TaskType
    """Task type (valid choices in :data:`TaskType`)."""
    joint_set: str
    """Name of the joint set (key of ``joint_sets``) the task may move; others get zero columns."""
    frame: str = ""
    """Frame whose pose is controlled (unused by ``posture``); for ``relative_pose`` the
    reference frame ``a`` of the relative pose ``T_a^-1 T_b``."""
    frame_b: str = ""
    """``relative_pose`` only (required there): the frame ``b`` whose pose in ``frame`` is
    controlled."""
    tracker: TrackerChoice = ""
    """Tracker whose calibrated pose is the target: ``head`` (headset), ``left`` / ``right``
    (controllers), ``waist`` ("" for ``posture``)."""
    group: OperatorGroup = ""
    """Operator joint set that engages this task (required when ``tracker`` is set)."""
    weight: float = 1.0
    """Task weight ``w_i`` [cost / (task unit/s)^2]; for ``pose`` it weighs the position rows."""
    orientation_weight: float = 1.0
    """``pose`` only: weight of the orientation rows relative to ``weight`` [m^2/rad^2]."""
    gain_per_s: float = 20.0
    """Proportional gain ``K_p`` [1/s]: the task asks for the velocity ``K_p e``."""
    axis: Literal["x", "y", "z"] = "x"
    """``position_axis`` only: base-frame axis along which the frame position is controlled."""
    max_position_error_m: float = 0.1
    """Position errors are saturated to this norm [m] before the gain (bounds the pull)."""
    max_orientation_error_rad: float = 0.6
    """Orientation / yaw errors are saturated to this norm [rad] before the gain."""

    def __post_init__(self) -> None:
        require_positive(self, ("weight", "orientation_weight", "gain_per_s"), allow_zero=True)
        require_positive(self, ("max_position_error_m", "max_orientation_error_rad"))
        if self.type != "posture" and not self.frame:
            raise ConfigError("frame", f"required for task type {self.type!r}")
        if self.type == "relative_pose":
            if not self.frame_b:
                raise ConfigError("frame_b", "required for task type 'relative_pose'")
            if self.frame_b == self.frame:
                raise ConfigError("frame_b", f"must differ from frame ({self.frame!r})")
            if self.tracker:
                raise ConfigError(
                    "tracker",
                    "must be empty for 'relative_pose' (its target is the relative pose the IK "
                    "server holds while the hand-offset lock is engaged)",
                )
        elif self.frame_b:
            raise ConfigError("frame_b", f"only for task type 'relative_pose', not {self.type!r}")
        if self.tracker and not self.group:
            raise ConfigError(
                "group", "required with a tracker; valid choices: left_arm, right_arm, head, torso"
            )


@dataclass
class HandConfig:
    """A hand (gripper) of the robot."""

    palm_frame: str
    """Frame at the palm centre."""
    tool_frame: str
    """Frame between the fingertips (tool centre point)."""
    task: str = ""
    """Name of the task that moves this hand ("" if none)."""


@dataclass
class BarrierConfig:
    """Relaxed log barrier on each checked pair's signed distance (see ``ik/barriers.py``)."""

    weight: float = 1.5
    """Barrier weight ``mu`` [cost]."""
    horizon_s: float = 0.05
    """Look-ahead ``tau`` [s]: the barrier is expanded at ``h(q + tau qdot)``."""
    relaxation_m: float = 0.01
    """Relaxation threshold ``delta`` [m]: below it the log is replaced by a quadratic."""

    def __post_init__(self) -> None:
        require_positive(self, ("weight", "horizon_s", "relaxation_m"))


@dataclass
class CollisionConfig:
    """Which collision pairs are checked, the comfort barrier and the safety layer beneath it.

    The relaxed barrier (``barrier``, ``activation_distance_m``, ``safety_margin_m``) is a
    cost: comfort. The safety layer is a hard constraint on every pair within reach: no
    commanded motion, followed by the bridge's one-step lead and a stop at the robot's
    acceleration limit, takes a pair below ``safety_floor_m`` (``ik/safety.py``).
    """

    activation_distance_m: float = 0.05
    """Pairs farther apart than this [m] contribute nothing (zero value, gradient, Hessian)."""
    safety_margin_m: float = 0.0
    """Clearance the barrier keeps [m]: it acts on ``h - safety_margin_m``, so its log pole
    (before relaxation) sits at this signed distance instead of at contact."""
    ignore: list[tuple[str, ...]] = field(default_factory=list)
    """Pairs never checked: ``[a, b]`` or ``[a, b, reason]`` by link or geometry name (on top of
    the pairs in contact at neutral across a joint and those always in contact)."""
    cylinders_as_capsules: bool = True
    """Read URDF collision cylinders as capsules (URDF has no capsule element)."""
    geometry: GeometryMode = "primitives"
    """What URDF meshes become (:mod:`astro_teleop.common.collision_geometry`): ``primitives``
    (a mesh is a config error: non-convex meshes give unsigned distances), ``convex_hull``
    (each mesh's convex hull, cached in ``<config dir>/.hull-cache``) or ``mesh_as_hull``
    (the meshes are already convex: checked, and used as their own hulls)."""
    links: dict[str, LinkShape] = field(default_factory=dict)
    """Link name -> ``capsule``, ``sphere``, ``box`` or ``fit`` (the tightest capsule): the
    link's geometries are replaced by that shape fitted around them (before ``geometry``)."""
    srdf: Path | None = None
    """SRDF file (relative to the TOML) whose ``<disable_collisions>`` entries are ignored
    pairs, with the SRDF's reason (merged into ``ignore``)."""
    barrier: BarrierConfig = field(default_factory=BarrierConfig)
    safety_floor_m: float = 0.005
    """Floor ``h_safe`` of the safety layer [m]: the signed distance no stop path of a
    command goes below. > 0: it absorbs the linearisation error of one step."""
    safety_gain: float = 0.5
    """``gamma`` in (0, 1]: fraction of the clearance above the floor that this step, the
    bridge's lead and a stop may use (1: all of it; smaller brakes earlier)."""
    separation_speed_m_s: float = 0.1
    """Fastest separation [m/s] the safety layer demands from a pair below the floor (a start
    in penetration separates at about this speed, within the acceleration limit)."""
    recovery_weight: float = 100.0
    """Weight [cost/(rad/s)^2] of the recovery out of a contact: the joints that move two
    bodies in contact (a start in penetration) go towards the neutral posture, which the
    loader checked is contact-free, at ``ik.recovery_speed_rad_s``."""
    safety_penalty_factor: float = 10.0
    """Weight of the slack of each safety row as a multiple (>= 1) of a bound on that row's
    multiplier, computed each step from the QP's own cost: exact penalty, so the slack is
    used only where the constraint is infeasible, whatever the task weights."""

    def __post_init__(self) -> None:
        if self.safety_margin_m < 0.0:
            raise ConfigError("safety_margin_m", f"must be >= 0, got {self.safety_margin_m}")
        if self.activation_distance_m <= self.safety_margin_m + self.barrier.relaxation_m:
            raise ConfigError(
                "activation_distance_m",
                "must exceed safety_margin_m + barrier.relaxation_m "
                f"({self.safety_margin_m + self.barrier.relaxation_m:g}), "
                f"got {self.activation_distance_m}",
            )
        if not self.safety_floor_m > 0.0:
            raise ConfigError(
                "safety_floor_m",
                f"must be > 0, got {self.safety_floor_m}: the floor absorbs the linearisation "
                "error of a step (at 0 the robot would touch)",
            )
        if not 0.0 < self.safety_gain <= 1.0:
            raise ConfigError("safety_gain", f"must be in (0, 1], got {self.safety_gain}")
        require_positive(self, ("separation_speed_m_s", "recovery_weight"))
        if not self.safety_penalty_factor >= 1.0:
            raise ConfigError(
                "safety_penalty_factor",
                f"must be >= 1, got {self.safety_penalty_factor}: below the multiplier bound a "
                "task weight could outweigh the safety constraint",
            )


@dataclass
class IkConfig:
    """Solver settings (robot-tunable). The acceleration limit is the robot's
    ``acceleration_limit_rad_s2`` (top level), shared with the bridge."""

    damping_bias: float = 1e-3
    """Constant part ``w_bar`` [cost s^2] of the damping ``W = w_bar I + sum_i E_i S_i``."""
    damping_error_gain: float = 1.0
    """``lambda_e``: weight of each task's error energy ``E_i = 1/2 |e_i|^2_(W_i)`` in the
    damping of its own joint set ``S_i``."""
    backend: Literal["piqp_dense", "qpsolvers"] = "piqp_dense"
    """QP backend: piqp's dense solver called directly, or ``qpsolvers.solve_qp(solver=piqp)``."""
    acceleration_share: float = 0.5
    """Share in (0, 1] of the robot's acceleration limit the IK's commands use; the rest is the
    bridge limiter's headroom to follow them. The limiter reads a command as the state to be
    in now and runs one step ahead of it. In a test with commands at the full limit, its
    reference left the commanded path by up to 225 mrad; at 0.5 of the limit, by 0.24 mrad."""
    recovery_speed_rad_s: float = 0.5
    """Speed [rad/s] at which the IK brings a joint back: into its position limits from
    outside them, and towards the neutral posture out of a contact (at most the joint's
    velocity limit; ramped within the acceleration limit)."""
    max_acceleration_rad_s2: float | None = None
    """Removed: the IK uses the robot's ``acceleration_limit_rad_s2`` (top level). Setting it
    raises a ConfigError that names the new key."""

    def __post_init__(self) -> None:
        if self.max_acceleration_rad_s2 is not None:
            raise ConfigError(
                "max_acceleration_rad_s2",
                "removed: the IK uses the robot's acceleration_limit_rad_s2 (top level of the "
                "robot TOML, the one the bridge enforces); delete this key",
            )
        if self.damping_bias <= 0.0:
            raise ConfigError("damping_bias", f"must be > 0, got {self.damping_bias}")
        if self.damping_error_gain < 0.0:
            raise ConfigError("damping_error_gain", f"must be >= 0, got {self.damping_error_gain}")
        require_positive(self, ("recovery_speed_rad_s",))
        if not 0.0 < self.acceleration_share <= 1.0:
            raise ConfigError(
                "acceleration_share", f"must be in (0, 1], got {self.acceleration_share}"
            )


@dataclass
class JointsConfig:
    """Which URDF joints are locked (``[joints]``): removed from the model, held in place."""

    locked: list[str] = field(default_factory=list)
    """Joint names or shell-style patterns (``"LFinger*"``) locked at their ``neutral``
    position (0 if unlisted). Each entry must match a joint. Locked joints are not in
    ``joint_state`` / ``joint_command``; the bridge's driver holds them. Zero velocity limits
    are allowed on them."""


@dataclass
class FrameConfig:
    """An extra frame (``[frames.<name>]``), fixed to a parent frame."""

    parent: str
    """Frame (link, joint or earlier extra frame) the new frame is fixed to."""
    xyz: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    """Position of the new frame in the parent frame [m]."""
    rpy: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    """Orientation in the parent frame: roll, pitch, yaw [rad] (URDF convention,
    ``R = Rz(yaw) Ry(pitch) Rx(roll)``)."""

    def __post_init__(self) -> None:
        for name in ("xyz", "rpy"):
            values = getattr(self, name)
            if len(values) != 3 or not all(math.isfinite(v) for v in values):
                raise ConfigError(name, f"expected 3 finite numbers, got {values}")


@dataclass
class WorkspaceBox:
    """An axis-aligned box in the robot base frame [m]."""

    min_m: list[float]
    """Lower corner (x, y, z) [m]."""
    max_m: list[float]
    """Upper corner (x, y, z) [m]."""

    def __post_init__(self) -> None:
        if len(self.min_m) != 3 or len(self.max_m) != 3:
            raise ConfigError("min_m", "min_m and max_m need 3 values (x, y, z)")
        for i, (lo, hi) in enumerate(zip(self.min_m, self.max_m, strict=True)):
            if lo > hi:
                raise ConfigError(f"max_m[{i}]", f"{hi} is below min_m[{i}] = {lo}")


@dataclass
class TeleopConfig:
    """How an operator's trackers meet this robot (``[teleop]``): read by the tracker gateway
    (calibration, workspace clamp) and the MR preview (virtual trackers, first-person view).

    The tracker frames are not a key: each tracker's frame is the ``frame`` of the first task
    it drives (``tasks.<name>.tracker``); a tracker no task follows uses ``base_frame``.
    """

    base_height_m: float = 0.70
    """Height of the base frame above the floor the operator stands on [m]: the calibration
    scales the operator's head height to the head frame's height above that floor."""
    first_person_frame: str = ""
    """Frame the preview's first-person camera rides on (x forward, z up); "" = the head
    tracker's frame."""
    workspace: dict[str, WorkspaceBox] = field(default_factory=dict)
    """Hand tracker (``left``, ``right``) -> box the gateway clamps its targets into (base
    frame) [m]; a hand without a box is not clamped."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.base_height_m <= 3.0:
            raise ConfigError("base_height_m", f"must be in [0, 3], got {self.base_height_m}")
        for side in self.workspace:
            if side not in ("left", "right"):
                raise ConfigError(
                    f"workspace.{side}", "unknown hand tracker; valid choices: left, right"
                )


@dataclass
class RobotConfig:
    """Everything robot-specific, loaded from the robot's TOML file."""

    name: str
    """Robot name."""
    urdf: Path
    """URDF path, relative to the TOML file, or ``dist://<distribution>/<path in it>``."""
    base_frame: str
    """Frame (fixed to the universe) in which targets and task poses are expressed."""
    joint_sets: dict[str, list[str]]
    """Joint set name -> joint names (e.g. ``left_arm``, ``head``, ``torso_yaw``). Sets may
    overlap (e.g. ``arms`` = both arms, for a relative task between the hands)."""
    tasks: dict[str, TaskConfig]
    """Task name -> task."""
    neutral: dict[str, float] = field(default_factory=dict)
    """Neutral posture, joint name -> position [rad]; joints not listed are at 0. Locked joints
    are held at their entry here."""
    hands: dict[str, HandConfig] = field(default_factory=dict)
    """Hand name (``left``, ``right``) -> hand frames."""
    grasp_types: list[str] = field(default_factory=lambda: ["power", "pinch"])
    """Grasp types the hands support."""
    velocity_limit_scale: float = 1.0
    """Fraction of the URDF velocity limits the IK may use."""
    acceleration_limit_rad_s2: float = 10.0
    """Joint acceleration limit of every setpoint the robot executes [rad/s^2]: the bridge's
    limiter enforces it, and the IK commands within ``ik.acceleration_share`` of it."""
    package_dirs: list[Path] = field(default_factory=list)
    """Extra mesh search directories, relative to the TOML file or ``dist://`` (the URDF's
    folder is added)."""
    hand_lock_task: str = ""
    """Name of the ``relative_pose`` task that holds the hands' relative pose while the
    hand-offset lock is engaged ("" if the robot has none)."""
    joints: JointsConfig = field(default_factory=JointsConfig)
    frames: dict[str, FrameConfig] = field(default_factory=dict)
    """Extra frame name -> its parent and placement (added before any name is checked)."""
    teleop: TeleopConfig = field(default_factory=TeleopConfig)
    collision: CollisionConfig = field(default_factory=CollisionConfig)
    ik: IkConfig = field(default_factory=IkConfig)

    def __post_init__(self) -> None:
        if not self.acceleration_limit_rad_s2 > 0.0:
            raise ConfigError(
                "acceleration_limit_rad_s2", f"must be > 0, got {self.acceleration_limit_rad_s2}"
            )
        if not 0.0 < self.velocity_limit_scale <= 1.0:
            raise ConfigError(
                "velocity_limit_scale", f"must be in (0, 1], got {self.velocity_limit_scale}"
            )
        valid_sets = ", ".join(sorted(self.joint_sets))
        for name, task in self.tasks.items():
            if task.joint_set not in self.joint_sets:
                raise ConfigError(
                    f"tasks.{name}.joint_set",
                    f"unknown joint set {task.joint_set!r}; valid choices: {valid_sets}",
                )
        valid_tasks = ", ".join(sorted(self.tasks))
        if self.hand_lock_task:
            relative = sorted(n for n, t in self.tasks.items() if t.type == "relative_pose")
            if self.tasks.get(self.hand_lock_task) is None or (
                self.tasks[self.hand_lock_task].type != "relative_pose"
            ):
                raise ConfigError(
                    "hand_lock_task",
                    f"{self.hand_lock_task!r} is not a relative_pose task; valid choices: "
                    f"{', '.join(relative) or '(none: add a task of type relative_pose)'}",
                )
        for name, hand in self.hands.items():
            if hand.task and hand.task not in self.tasks:
                raise ConfigError(
                    f"hands.{name}.task",
                    f"unknown task {hand.task!r}; valid choices: {valid_tasks}",
                )

    @property
    def trackers(self) -> dict[str, list[str]]:
        """Tracker name -> names of the tasks whose target is that tracker's pose."""
        out: dict[str, list[str]] = {}
        for name, task in self.tasks.items():
            if task.tracker:
                out.setdefault(task.tracker, []).append(name)
        return out


@dataclass
class RobotModel:
    """A loaded robot: its config and the Pinocchio kinematic, collision and visual models.

    ``data`` and ``collision_data`` are convenience buffers for single-threaded users; the IK
    keeps its own.
    """

    config: RobotConfig
    config_path: Path
    urdf_path: Path
    package_dirs: list[Path]
    model: pin.Model
    data: pin.Data
    collision_model: pin.GeometryModel
    collision_data: pin.GeometryData
    visual_model: pin.GeometryModel
    joint_names: list[str]
    """Active (actuated, not locked) joints, in ``q`` / ``v`` order: the joints of
    ``joint_state`` and ``joint_command``."""
    q_neutral: np.ndarray
    """Neutral posture [rad]."""
    q_lower: np.ndarray
    """Lower position limits [rad]."""
    q_upper: np.ndarray
    """Upper position limits [rad]."""
    v_max: np.ndarray
    """Velocity limits [rad/s], URDF limits times ``velocity_limit_scale``."""
    a_max: np.ndarray
    """Acceleration limits [rad/s^2] (``acceleration_limit_rad_s2`` for every joint)."""
    base_placement: pin.SE3
    """Pose of the base frame in Pinocchio's world (``world_T_base``)."""
    collision_pairs: list[tuple[str, str]] = field(default_factory=list)
    """Checked pairs as geometry names, in the order of ``collision_model.collisionPairs``."""
    ignored_pairs: list[IgnoredPair] = field(default_factory=list)
    """Pairs of geometries on different bodies that are not checked, with the reason
    (:mod:`astro_teleop.common.collision_pairs`)."""
    hardware_joint_names: list[str] = field(default_factory=list)
    """Every 1-DoF joint of the URDF, active and locked, in URDF (Pinocchio) order: the
    robot's full joint vector, which the bridge's driver maps ``q`` onto."""
    locked_positions: dict[str, float] = field(default_factory=dict)
    """Locked 1-DoF joint -> the position it is held at [rad] (its ``neutral`` entry or 0)."""
    tracker_frames: dict[str, str] = field(default_factory=dict)
    """Tracker (``head``, ``left``, ``right``, ``waist``) -> the frame of the first task it
    drives, or ``base_frame`` if it drives none."""
    first_person_frame: str = ""
    """``teleop.first_person_frame``, or the head tracker's frame when that is empty."""

    @property
    def nv(self) -> int:
        """Number of actuated joints."""
        return int(self.model.nv)

    def frame_id(self, name: str, key: str = "frame") -> int:
        """Frame index of ``name``; raises :class:`ConfigError` naming ``key`` if unknown."""
        if not self.model.existFrame(name):
            valid = ", ".join(f.name for f in self.model.frames)
            raise ConfigError(key, f"unknown frame {name!r}; valid choices: {valid}")
        return int(self.model.getFrameId(name))

    def joint_set_dofs(self, name: str) -> np.ndarray:
        """Velocity indices of the joints of joint set ``name``."""
        if name not in self.config.joint_sets:
            valid = ", ".join(sorted(self.config.joint_sets))
            raise ConfigError("joint_set", f"unknown joint set {name!r}; valid choices: {valid}")
        index = {n: i for i, n in enumerate(self.joint_names)}
        return np.array([index[j] for j in self.config.joint_sets[name]], dtype=np.intp)

    def q_from_dict(self, positions: dict[str, float]) -> np.ndarray:
        """Neutral posture with the given joints (name -> [rad]) replaced."""
        q = self.q_neutral.copy()
        index = {n: i for i, n in enumerate(self.joint_names)}
        for name, value in positions.items():
            if name not in index:
                raise ConfigError(name, f"unknown joint; valid choices: {', '.join(index)}")
            q[index[name]] = value
        return q


def resolve_robot_config(value: str | Path = "", robot_id: str = "astro") -> Path:
    """The robot TOML a service's ``robot_config`` names: a path (it has a ``.toml`` suffix or
    a directory part), the name of a built-in robot, or "" for the built-in robot named
    ``robot_id`` (``[network] robot_id``) if there is one, else Astro."""
    text = str(value)
    if not text:
        name = robot_id if (_ROBOTS_DIR / robot_id / f"{robot_id}.toml").is_file() else "astro"
        return builtin_robot_config(name)
    path = Path(text)
    if path.suffix or len(path.parts) > 1:
        return path
    return builtin_robot_config(text)


def builtin_robot_config(name: str = "astro") -> Path:
    """Path of the TOML config of a robot shipped with the package (``common/robots/<name>``)."""
    path = _ROBOTS_DIR / name / f"{name}.toml"
    if not path.is_file():
        valid = sorted(p.name for p in _ROBOTS_DIR.iterdir() if (p / f"{p.name}.toml").is_file())
        raise ConfigError("robot", f"unknown built-in robot {name!r}; valid choices: {valid}")
    return path


def load_robot(config_path: str | Path, choose_pairs: bool = True) -> RobotModel:
    """Load a robot from its TOML config: parse, build the models, check every name.

    With ``choose_pairs=False`` no collision pair is chosen (``collision_pairs`` and
    ``ignored_pairs`` stay empty, nothing is checked at neutral): for tools that propose
    the ignore list (``astro-teleop robot pairs``).

    Raises:
        ConfigError: naming the dotted key of any bad value (unknown joint, frame, joint set,
            link, task type...) with the valid choices, or a pair in contact at the neutral
            posture.
    """
    config_path = Path(config_path).resolve()
    config = load_toml(RobotConfig, config_path)
    try:
        return _build(config, config_path, choose_pairs)
    except ConfigError as exc:
        raise ConfigError(exc.key, exc.reason, str(config_path)) from None


def resolve_config_path(root: Path, path: Path, key: str) -> Path:
    """``path`` relative to ``root``, or ``dist://<distribution>/<path>`` in an installed
    Python distribution."""
    text = str(path)
    if not text.startswith("dist:"):
        return (root / path).resolve()
    dist_name, _, inner = text.removeprefix("dist:").lstrip("/").partition("/")
    try:
        dist = importlib.metadata.distribution(dist_name)
    except importlib.metadata.PackageNotFoundError:
        raise ConfigError(
            key, f"{text}: Python distribution {dist_name!r} is not installed"
        ) from None
    return Path(str(dist.locate_file(inner))).resolve()


def _locked_joints(model: pin.Model, config: RobotConfig) -> list[int]:
    """Joint indices to lock: ``joints.locked`` (names or patterns), plus a floating root."""
    names = [model.names[j] for j in range(1, model.njoints)]
    locked: set[int] = set()
    for k, pattern in enumerate(config.joints.locked):
        hits = [n for n in names if fnmatch.fnmatchcase(n, pattern)]
        if not hits:
            raise ConfigError(
                f"joints.locked[{k}]",
                f"{pattern!r} matches no joint; valid choices: {', '.join(names)}",
            )
        locked.update(int(model.getJointId(n)) for n in hits)
    for j in range(1, model.njoints):
        if model.joints[j].shortname() == "JointModelFreeFlyer":
            locked.add(j)  # a floating base: held at the URDF's root placement
        elif j not in locked and (model.joints[j].nq != 1 or model.joints[j].nv != 1):
            raise ConfigError(
                "urdf",
                f"joint {model.names[j]!r} has nq={model.joints[j].nq}, nv={model.joints[j].nv};"
                " only 1-DoF joints (revolute, prismatic) can be active: add it to "
                "joints.locked",
            )
    return sorted(locked)


def _add_frames(model: pin.Model, config: RobotConfig) -> None:
    """Add the ``frames`` table's extra frames (operational frames) to ``model``."""
    for name, frame in config.frames.items():
        key = f"frames.{name}"
        if model.existFrame(name):
            raise ConfigError(key, f"a frame named {name!r} exists already")
        parent_id = _frame_id(model, frame.parent, f"{key}.parent")
        parent = model.frames[parent_id]
        local = pin.SE3(pin.rpy.rpyToMatrix(*frame.rpy), np.array(frame.xyz, dtype=float))
        model.addFrame(
            pin.Frame(name, parent.parentJoint, parent_id, parent.placement * local, pin.OP_FRAME)
        )


def _build(config: RobotConfig, config_path: Path, select: bool = True) -> RobotModel:
    root = config_path.parent
    urdf_path = resolve_config_path(root, config.urdf, "urdf")
    if not urdf_path.is_file():
        raise ConfigError("urdf", f"URDF file not found: {urdf_path}")
    package_dirs = [urdf_path.parent] + [
        resolve_config_path(root, p, f"package_dirs[{k}]")
        for k, p in enumerate(config.package_dirs)
    ]
    dirs = [str(p) for p in package_dirs]
    full = pin.buildModelFromUrdf(str(urdf_path))
    full_collision = pin.buildGeomFromUrdf(full, str(urdf_path), pin.COLLISION, package_dirs=dirs)
    full_visual = pin.buildGeomFromUrdf(full, str(urdf_path), pin.VISUAL, package_dirs=dirs)

    locked = _locked_joints(full, config)
    full_names = [full.names[j] for j in range(1, full.njoints)]
    hardware_names = [
        full.names[j] for j in range(1, full.njoints) if full.joints[j].nq == full.joints[j].nv == 1
    ]
    valid_all = ", ".join(full_names)
    for name in config.neutral:
        if name not in full_names:
            raise ConfigError(f"neutral.{name}", f"unknown joint; valid choices: {valid_all}")
    q_ref = pin.neutral(full)
    locked_positions: dict[str, float] = {}
    for j in locked:
        name, jm = full.names[j], full.joints[j]
        if jm.nq != 1:
            continue  # a free-flyer or other multi-DoF joint: at its neutral (identity)
        value = float(config.neutral.get(name, 0.0))
        lo, hi = full.lowerPositionLimit[jm.idx_q], full.upperPositionLimit[jm.idx_q]
        if not lo <= value <= hi:
            raise ConfigError(
                f"neutral.{name}",
                f"locked joint: {value} outside the limits [{lo}, {hi}] (set its neutral entry)",
            )
        q_ref[jm.idx_q] = value
        locked_positions[name] = value
    if locked:
        model, (collision_model, visual_model) = pin.buildReducedModel(
            full, [full_collision, full_visual], locked, q_ref
        )
    else:
        model, collision_model, visual_model = full, full_collision, full_visual
    if model.njoints < 2:
        raise ConfigError("joints.locked", "every joint is locked: nothing left to move")
    _add_frames(model, config)

    joint_names = [model.names[j] for j in range(1, model.njoints)]
    valid_joints = ", ".join(joint_names)

    base_id = _frame_id(model, config.base_frame, "base_frame")
    if model.frames[base_id].parentJoint != 0:
        raise ConfigError(
            "base_frame", f"frame {config.base_frame!r} must be fixed to the universe (pedestal)"
        )
    data = model.createData()
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    base_placement = pin.SE3(data.oMf[base_id])

    q_lower = np.array(model.lowerPositionLimit, dtype=float)
    q_upper = np.array(model.upperPositionLimit, dtype=float)
    v_max = np.array(model.velocityLimit, dtype=float) * config.velocity_limit_scale
    for i, name in enumerate(joint_names):
        if not q_lower[i] <= q_upper[i]:
            raise ConfigError("urdf", f"joint {name!r} has lower limit above upper limit")
        if not v_max[i] > 0.0:
            raise ConfigError(
                "urdf",
                f"joint {name!r} has no positive velocity limit (lock it: joints.locked)",
            )

    q_neutral = np.zeros(model.nq)
    for name, value in config.neutral.items():
        if name not in joint_names:
            continue  # a locked joint (checked above)
        i = joint_names.index(name)
        if not q_lower[i] <= value <= q_upper[i]:
            raise ConfigError(
                f"neutral.{name}", f"{value} outside the limits [{q_lower[i]}, {q_upper[i]}]"
            )
        q_neutral[i] = value
    for i, name in enumerate(joint_names):
        if name not in config.neutral and not q_lower[i] <= 0.0 <= q_upper[i]:
            raise ConfigError(f"neutral.{name}", "required: 0 is outside the joint limits")

    for set_name, members in config.joint_sets.items():
        if not members:
            raise ConfigError(f"joint_sets.{set_name}", "a joint set needs at least one joint")
        for k, joint in enumerate(members):
            if joint not in joint_names:
                why = " (it is locked)" if joint in locked_positions else ""
                raise ConfigError(
                    f"joint_sets.{set_name}[{k}]",
                    f"unknown joint {joint!r}{why}; valid choices: {valid_joints}",
                )
        if len(set(members)) != len(members):
            raise ConfigError(f"joint_sets.{set_name}", "a joint is listed twice")
    for name, task in config.tasks.items():
        if task.frame:
            _frame_id(model, task.frame, f"tasks.{name}.frame")
        if task.frame_b:
            _frame_id(model, task.frame_b, f"tasks.{name}.frame_b")
    for name, hand in config.hands.items():
        _frame_id(model, hand.palm_frame, f"hands.{name}.palm_frame")
        _frame_id(model, hand.tool_frame, f"hands.{name}.tool_frame")
    tracker_frames: dict[str, str] = {}
    for task in config.tasks.values():
        if task.tracker and task.frame:
            tracker_frames.setdefault(task.tracker, task.frame)
    tracker_frames = {t: tracker_frames.get(t, config.base_frame) for t in TRACKER_NAMES}
    first_person = config.teleop.first_person_frame or tracker_frames["head"]
    _frame_id(model, first_person, "teleop.first_person_frame")

    cc = config.collision
    convert_geometry(
        model,
        collision_model,
        cc.geometry,
        cc.links,
        root / ".hull-cache",
        cylinders_as_capsules=cc.cylinders_as_capsules,
    )
    srdf = []
    if cc.srdf is not None:
        srdf_path = resolve_config_path(root, cc.srdf, "collision.srdf")
        srdf = srdf_ignore_entries(model, collision_model, srdf_path)
    pairs: list[tuple[int, int]] = []
    ignored_pairs: list[IgnoredPair] = []
    if select:
        pairs, ignored_pairs = select_pairs(
            model,
            collision_model,
            q_neutral,
            q_lower,
            q_upper,
            cc.ignore,
            srdf=srdf,
            warn_below_m=cc.safety_margin_m + cc.barrier.relaxation_m,
        )
    for a, b in pairs:
        collision_model.addCollisionPair(pin.CollisionPair(a, b))
    collision_data = pin.GeometryData(collision_model)
    names = [
        (collision_model.geometryObjects[a].name, collision_model.geometryObjects[b].name)
        for a, b in pairs
    ]
    return RobotModel(
        config=config,
        config_path=config_path,
        urdf_path=urdf_path,
        package_dirs=package_dirs,
        model=model,
        data=data,
        collision_model=collision_model,
        collision_data=collision_data,
        visual_model=visual_model,
        joint_names=joint_names,
        q_neutral=q_neutral,
        q_lower=q_lower,
        q_upper=q_upper,
        v_max=v_max,
        a_max=np.full(len(joint_names), config.acceleration_limit_rad_s2),
        base_placement=base_placement,
        collision_pairs=names,
        ignored_pairs=ignored_pairs,
        hardware_joint_names=hardware_names,
        locked_positions=locked_positions,
        tracker_frames=tracker_frames,
        first_person_frame=first_person,
    )


def _frame_id(model: pin.Model, name: str, key: str) -> int:
    if not model.existFrame(name):
        valid = ", ".join(f.name for f in model.frames if f.name != "universe")
        raise ConfigError(key, f"unknown frame {name!r}; valid choices: {valid}")
    return int(model.getFrameId(name))
