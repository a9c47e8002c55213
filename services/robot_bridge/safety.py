"""The bridge's own safety layer, independent of the IK: command validation and the watchdog.

Validation (:class:`CommandValidator`) runs on every inbound command, in the subscriber's
callback, before the :class:`~astro_teleop.common.runtime.Inbox` takes it as the latest:

- joint names must be exactly the robot's actuated joints (any order);
- every value finite; positions within ``[q_lower, q_upper]`` (beyond a tiny numerical
  tolerance the command is **rejected and counted**, never clipped silently), feed-forward
  velocities within ``±v_max``;
- the command's age at arrival, ``now - header.stamp_ns``, within ``max_command_age_ms``
  (also a stamp that far in the future: the clocks are not in sync);
- grasp types from the robot config, closures in ``[0, 1]``.

The Inbox then drops commands whose ``header.seq`` is not strictly increasing per source.

The :class:`Watchdog`: with no valid command received for ``watchdog_timeout_ms`` the bridge
brakes its setpoint to rest within the acceleration limit and holds; it resumes only when a
command received after the trip (hence valid, fresh and in order) arrives. The motion
limiter (:mod:`~astro_teleop.services.robot_bridge.limiter`) keeps the resumption smooth.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from astro_teleop.common.messages import (
    DropCounter,
    GraspCommand,
    JointCommand,
    MessageError,
    now_ns,
)
from astro_teleop.services.robot_bridge.spec import RobotSpec


class CommandRejectedError(MessageError):
    """A decoded command the bridge will not apply.

    Attributes:
        category: ``invalid`` (names, values, limits) or ``stale`` (too old or from the future).
    """

    def __init__(self, category: str, field_path: str, reason: str, code: str = "") -> None:
        self.category = category
        super().__init__(field_path, reason, code or category)


class RejectionCounter(DropCounter):
    """A :class:`DropCounter` that files :class:`CommandRejectedError` under its category.

    With it, an Inbox's counts read ``malformed_<type>`` (did not decode), ``invalid``,
    ``stale`` and ``out_of_order``.
    """

    def drop(self, reason: str, error: Exception | str = "") -> None:
        if isinstance(error, CommandRejectedError):
            reason = error.category
        super().drop(reason, error)


class CommandValidator:
    """Checks commands against the robot spec and the command age limit.

    Args:
        spec: the robot's joints and limits.
        max_command_age_ms: largest accepted ``now - header.stamp_ns`` at arrival [ms].
        position_tolerance_rad: positions this far outside a limit are accepted (and clipped
            to it when applied), for the IK's numerical round-off [rad].
        clock: wall clock [ns] (tests may pass their own).
    """

    def __init__(
        self,
        spec: RobotSpec,
        max_command_age_ms: float,
        position_tolerance_rad: float = 1e-6,
        clock: Callable[[], int] = now_ns,
    ) -> None:
        self.spec = spec
        self.max_age_ns = int(max_command_age_ms * 1e6)
        self.tol = position_tolerance_rad
        self.clock = clock
        self._orders: dict[tuple[str, ...], np.ndarray] = {
            tuple(spec.joint_names): np.arange(spec.n)
        }

    def _check_age(self, stamp_ns: int) -> None:
        age_ns = self.clock() - stamp_ns
        if age_ns > self.max_age_ns:
            raise CommandRejectedError(
                "stale",
                "header.stamp_ns",
                f"command is {age_ns * 1e-6:.1f} ms old "
                f"(max_command_age_ms = {self.max_age_ns * 1e-6:g})",
                "too_old",
            )
        if age_ns < -self.max_age_ns:
            raise CommandRejectedError(
                "stale",
                "header.stamp_ns",
                f"command stamped {-age_ns * 1e-6:.1f} ms in the "
                "future: the clocks of the IK and bridge machines are not in sync",
                "from_the_future",
            )

    def too_old(self, cmd: JointCommand, t_ns: int) -> bool:
        """Whether ``cmd`` is older than the age limit at ``t_ns`` (when it would be applied)."""
        return t_ns - cmd.header.stamp_ns > self.max_age_ns

    def order(self, names: list[str]) -> np.ndarray:
        """Index array mapping the spec's joint order into ``names``' order."""
        key = tuple(names)
        idx = self._orders.get(key)
        if idx is None:
            if len(names) != self.spec.n or set(names) != set(self.spec.joint_names):
                missing = sorted(set(self.spec.joint_names) - set(names))
                unknown = sorted(set(names) - set(self.spec.joint_names))
                raise CommandRejectedError(
                    "invalid",
                    "names",
                    f"joint names do not match the robot's: missing "
                    f"{missing}, unknown {unknown}, {len(names)} given for {self.spec.n} joints",
                    "wrong_joint_names",
                )
            pos = {n: i for i, n in enumerate(names)}
            idx = np.array([pos[n] for n in self.spec.joint_names])
            if len(self._orders) < 16:
                self._orders[key] = idx
        return idx

    def joint_command(self, cmd: JointCommand) -> None:
        """Raise :class:`CommandRejectedError` unless ``cmd`` may be applied."""
        s = self.spec
        idx = self.order(cmd.names)
        q = np.asarray(cmd.position_rad, dtype=float)[idx]
        v = np.asarray(cmd.velocity_rad_s, dtype=float)[idx]
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            raise CommandRejectedError("invalid", "position_rad", "non-finite value", "non_finite")
        out = (q < s.q_lower - self.tol) | (q > s.q_upper + self.tol)
        if np.any(out):
            i = int(np.flatnonzero(out)[0])
            raise CommandRejectedError(
                "invalid",
                f"position_rad[{s.joint_names[i]}]",
                f"{q[i]:.6g} rad outside [{s.q_lower[i]:.6g}, {s.q_upper[i]:.6g}] "
                f"({int(out.sum())} joint(s) out of limits)",
                "position_limit",
            )
        fast = np.abs(v) > s.v_max * (1.0 + 1e-6) + self.tol
        if np.any(fast):
            i = int(np.flatnonzero(fast)[0])
            raise CommandRejectedError(
                "invalid",
                f"velocity_rad_s[{s.joint_names[i]}]",
                f"|{v[i]:.6g}| rad/s exceeds v_max {s.v_max[i]:.6g} rad/s",
                "velocity_limit",
            )
        self._check_age(cmd.header.stamp_ns)

    def joint_targets(self, cmd: JointCommand) -> tuple[np.ndarray, np.ndarray]:
        """A validated command's ``(q [rad], v [rad/s])`` in robot order, clipped to limits."""
        s = self.spec
        idx = self.order(cmd.names)
        q = np.clip(np.asarray(cmd.position_rad, dtype=float)[idx], s.q_lower, s.q_upper)
        v = np.clip(np.asarray(cmd.velocity_rad_s, dtype=float)[idx], -s.v_max, s.v_max)
        return q, v

    def grasp_command(self, cmd: GraspCommand) -> None:
        """Raise :class:`CommandRejectedError` unless ``cmd`` may be applied."""
        sides = [g.side for g in cmd.grasps]
        if len(set(sides)) != len(sides):
            raise CommandRejectedError(
                "invalid", "grasps", f"a side appears twice: {sides}", "duplicate_side"
            )
        for i, g in enumerate(cmd.grasps):
            if g.grasp_type not in self.spec.grasp_types:
                raise CommandRejectedError(
                    "invalid",
                    f"grasps[{i}].grasp_type",
                    f"{g.grasp_type!r} not one of {list(self.spec.grasp_types)}",
                    "unknown_grasp_type",
                )
            if not 0.0 <= g.closure <= 1.0:
                raise CommandRejectedError(
                    "invalid", f"grasps[{i}].closure", f"{g.closure} not in [0, 1]", "closure_range"
                )
        self._check_age(cmd.header.stamp_ns)


class Watchdog:
    """Follow only while valid commands keep arriving; after a trip, resume on a newer one.

    Args:
        timeout_ms: longest gap between valid commands before holding [ms].
    """

    def __init__(self, timeout_ms: float) -> None:
        self.timeout_ns = int(timeout_ms * 1e6)
        self.following = False
        self.trips = 0
        self.tripped_at_ns = 0
        """When the last trip happened [ns]."""
        self._expired_ns = 0
        """Arrival time of the command that timed out [ns]: only a newer one can resume."""

    def update(self, last_valid_received_ns: int | None, now: int) -> bool:
        """Whether to follow commands now, given when the latest valid command arrived [ns]."""
        last = last_valid_received_ns
        fresh = last is not None and last > self._expired_ns and now - last <= self.timeout_ns
        if self.following and not fresh:
            self.following = False
            self.trips += 1
            self.tripped_at_ns = now
            self._expired_ns = last if last is not None else 0
        elif not self.following and fresh:
            self.following = True
        return self.following
