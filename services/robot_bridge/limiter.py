r"""Rate limiting of the setpoint sent to the driver: velocity, acceleration and position limits.

The limiter keeps its own reference state ``(q, v)`` and moves it towards the latest valid
command (or brakes it to rest when there is none) in discrete steps of ``dt``:

.. math::

    v_{k+1} = v_k + \mathrm{clip}(v^{des} - v_k, -a\,dt, a\,dt), \qquad
    q_{k+1} = q_k + v_{k+1}\,dt

The desired velocity is the command's feed-forward velocity plus a braking-aware correction
towards the commanded position, ``sign(e) v_stop(|e|)``, clipped to ``±v_max`` and to the
braking envelope of each position limit.

``v_stop(d)`` (towards a target) is the largest speed from which the discrete scheme above
stops within exactly a distance ``d`` decelerating at most at ``a`` with a constant ``dt``: the
stop from ``v`` moves ``v dt, (v - a dt) dt, ...`` for ``n + 1`` steps, ``n = floor(v / (a dt))``,
so ``D(v) = dt ((n + 1) v - a dt n (n + 1) / 2)``, piecewise linear in ``v``; its inverse is

.. math::

    n = \lfloor m \rfloor, \quad m = \sqrt{1/4 + 2 d / (a\,dt^2)} - 1/2, \qquad
    v_{stop}(d) = \frac{d / dt + a\,dt\,n (n + 1) / 2}{n + 1}

(``m`` solves ``a dt^2 m (m + 1) / 2 = d``; for ``d < a dt^2`` this is ``d / dt``, a deadbeat
last step), so a target is reached exactly, at rest. This bound is only applied to the
desired velocity: with steps of varying length it may ask for a harder stop than ``a`` allows,
and the acceleration clip wins (a target is then overshot by a hair, then reached).

The position limits' envelope must hold for steps of any length, so it keeps, after this
step, room to stop in continuous time: ``v dt + v^2 / (2 a) <= d``, i.e.

.. math::

    v_{env}(d) = \sqrt{(a\,dt)^2 + 2\,a\,d} - a\,dt

From ``v <= v_{env}`` the next step can always take ``v - a dt'`` for any ``dt'``, so the
envelope never demands more than ``a_max``, and ``q`` never crosses a limit (it approaches it
in a few steps once within ``a dt^2``). Hence ``|v| <= v_max``, ``|dv/dt| <= a_max`` and
``q_lower <= q <= q_upper`` at every step, whatever the commands (steps of any size, a resumed
command far from the current position, commands at or beyond a limit); ``q`` is also clipped
as a last guard.
"""

from __future__ import annotations

import numpy as np

from astro_teleop.services.robot_bridge.spec import RobotSpec


def stopping_speed(distance: np.ndarray, accel: np.ndarray, dt_s: float) -> np.ndarray:
    """Largest speed [rad/s] that stops within ``distance`` >= 0 [rad] at ``accel`` [rad/s^2].

    Exact for the discrete scheme of this module with a constant time step ``dt_s`` [s].
    """
    d = np.maximum(distance, 0.0)
    step = accel * dt_s * dt_s
    m = np.sqrt(0.25 + 2.0 * d / step) - 0.5
    n = np.floor(m)
    return (d / dt_s + accel * dt_s * n * (n + 1.0) / 2.0) / (n + 1.0)


def limit_envelope(distance: np.ndarray, accel: np.ndarray, dt_s: float) -> np.ndarray:
    """Largest speed [rad/s] for this step of ``dt_s`` [s] that still leaves room to stop
    before a limit ``distance`` >= 0 [rad] away at ``accel`` [rad/s^2], for any later steps."""
    adt = accel * dt_s
    return np.sqrt(adt * adt + 2.0 * accel * np.maximum(distance, 0.0)) - adt


class MotionLimiter:
    """The reference trajectory sent to the driver, limited in velocity and acceleration.

    Args:
        spec: the robot's limits.
        max_dt_s: longest step [s]; longer ones are shortened to it (the reference then lags).

    Call :meth:`reset` with the measured state before the first :meth:`step`.
    """

    def __init__(self, spec: RobotSpec, max_dt_s: float = 0.02) -> None:
        if not max_dt_s > 0.0:
            raise ValueError(f"max_dt_s must be > 0, got {max_dt_s}")
        self.spec = spec
        self.max_dt_s = max_dt_s
        self.q = spec.q_neutral.copy()
        self.v = np.zeros(spec.n)
        self.initialised = False

    def reset(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        """Start the reference at ``q`` [rad] moving at ``v`` [rad/s] (clipped into limits)."""
        s = self.spec
        self.q = np.clip(np.asarray(q, dtype=float), s.q_lower, s.q_upper)
        v0 = np.zeros(s.n) if v is None else np.asarray(v, dtype=float)
        self.v = np.clip(v0, -s.v_max, s.v_max)
        self.initialised = True

    @property
    def at_rest(self) -> bool:
        """True when the reference velocity is (numerically) zero."""
        return bool(np.all(np.abs(self.v) < 1e-9))

    def step(
        self,
        dt_s: float,
        q_target: np.ndarray | None = None,
        v_target: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance the reference by ``dt_s`` [s] towards ``q_target`` [rad], or brake to rest.

        Args:
            dt_s: time step [s], > 0 (longer steps count as ``max_dt_s``).
            q_target: commanded positions [rad], robot order; None brakes to a hold.
            v_target: commanded feed-forward velocities [rad/s] (None: zero).

        Returns:
            Copies of the new reference ``(q [rad], v [rad/s])``.
        """
        q_new, v_new = self.propose(dt_s, q_target, v_target)
        self.commit(q_new, v_new)
        return q_new.copy(), v_new.copy()

    def commit(self, q: np.ndarray, v: np.ndarray) -> None:
        """Take ``(q [rad], v [rad/s])``, a result of :meth:`propose` from the current state,
        as the new reference (the limiter keeps these arrays: do not modify them)."""
        self.q, self.v = q, v

    def propose(
        self,
        dt_s: float,
        q_target: np.ndarray | None = None,
        v_target: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The reference :meth:`step` would move to, without taking it (new arrays).

        A caller may check it (the bridge's collision guard) and then :meth:`commit` it, or
        propose another one from the same state instead (braking, ``q_target`` None).
        """
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        dt_s = min(dt_s, self.max_dt_s)
        s = self.spec
        q, v = self.q, self.v
        if q_target is None:
            v_des = np.zeros(s.n)
        else:
            e = np.asarray(q_target, dtype=float) - q
            v_ff = np.zeros(s.n) if v_target is None else np.asarray(v_target, dtype=float)
            v_ff = np.clip(v_ff, -s.v_max, s.v_max)
            v_des = v_ff + np.sign(e) * stopping_speed(np.abs(e), s.a_max, dt_s)
        v_up = limit_envelope(s.q_upper - q, s.a_max, dt_s)
        v_down = limit_envelope(q - s.q_lower, s.a_max, dt_s)
        v_hi = np.minimum(s.v_max, v_up)
        v_lo = -np.minimum(s.v_max, v_down)
        dv_max = s.a_max * dt_s
        v_des = np.minimum(np.maximum(v_des, v_lo), v_hi)
        v_new = v + np.minimum(np.maximum(v_des - v, -dv_max), dv_max)
        v_new = np.minimum(np.maximum(v_new, v_lo), v_hi)
        q_new = np.minimum(np.maximum(q + v_new * dt_s, s.q_lower), s.q_upper)
        v_new = (q_new - q) / dt_s
        return q_new, v_new
