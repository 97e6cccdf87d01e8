"""The position controller's kinematic target (ArduCopter's AC_PosControl and AP_Math
``control.cpp``): where the vehicle should be, how fast and how hard it should accelerate.

The target is a position, velocity and acceleration per axis, moved each FC loop by
jerk-limited square-root shaping, as AC_PosControl moves its ``_pos_target`` / ``_vel_desired``
/ ``_accel_desired``:

* :meth:`PosControl.input_pos_xy` / :meth:`~PosControl.input_pos_z` (``input_pos_xyz``): the
  target heads for a destination at up to the speed limits, accelerates and brakes within the
  acceleration limit, and changes its acceleration no faster than the jerk limit; the braking
  is planned from the square-root controller and the rate at which the target closes on the
  destination (``sqrt_controller_accel``), so it arrives without passing it.
* :meth:`PosControl.input_vel` / :meth:`~PosControl.input_vel_xy` (``input_vel_accel_xy`` /
  ``_z``): the target's velocity is shaped to a demanded velocity and its position follows;
  with zero it brakes to a stop (LAND's horizontal control, GUIDED's velocity targets and
  stops).
* :meth:`PosControl.stopping_point` (``get_stopping_point_xy_cm`` / ``_z_cm``): where the
  vehicle stops from its current velocity under the same controller (the inverse of the
  square-root controller: ``stopping_distance``); the modes that start a position hold hold
  there, not where they began.

The cascade (:mod:`.control`) tracks the target with its position P, velocity PI and the
target's velocity and acceleration as feed-forward, as AC_PosControl's ``update_xy_controller``
does. Limits: WPNAV_SPEED (or DO_REPOSITION / DO_CHANGE_SPEED), WPNAV_SPEED_UP / _DN,
WPNAV_ACCEL horizontally, PILOT_ACCEL_Z vertically, and the jerk limits :data:`JERK_XY_M_S3`
and :data:`JERK_Z_M_S3` (ArduPilot's PSC_JERK_XY and PSC_JERK_Z defaults, 5 m/s^3). The braking
gains are ArduPilot's: ``k_v = jerk / accel`` (the inner velocity-loop gain of the shaping).

Plain floats, not numpy arrays: 3-vectors in numpy cost more per call than the arithmetic.
"""

from __future__ import annotations

import math

import numpy as np

JERK_XY_M_S3 = 5.0
JERK_Z_M_S3 = 5.0
MAX_ACCEL_Z_M_S2 = 7.5          # AC_PosControl caps the vertical acceleration of input_pos_xyz here


def sqrt_controller(error: float, p: float, second_ord_lim: float, dt_s: float) -> float:
    """Correction rate for an error: linear (``p * error``) near zero, ``sqrt(2 a |e|)``-shaped
    beyond ``second_ord_lim / p**2`` so the rate of the correction stays within
    ``second_ord_lim``; never more than removes the error in one ``dt_s``."""
    if second_ord_lim <= 0.0:
        rate = error * p
    elif p == 0.0:
        rate = math.copysign(math.sqrt(2.0 * second_ord_lim * abs(error)), error) if error else 0.0
    else:
        linear_dist = second_ord_lim / (p * p)
        if error > linear_dist:
            rate = math.sqrt(2.0 * second_ord_lim * (error - linear_dist / 2.0))
        elif error < -linear_dist:
            rate = -math.sqrt(2.0 * second_ord_lim * (-error - linear_dist / 2.0))
        else:
            rate = error * p
    if dt_s > 0.0:
        lim = abs(error) / dt_s
        rate = max(-lim, min(lim, rate))
    return rate


def sqrt_controller_rate(error: float, rate_cmd: float, rate_state: float, p: float, second_ord_lim: float) -> float:
    """How fast the :func:`sqrt_controller` command changes while the state closes on the
    target at ``rate_state`` (its slope times the closing rate; zero when moving away)."""
    if rate_cmd * rate_state <= 0.0:
        return 0.0
    if second_ord_lim <= 0.0:
        return -p * rate_state
    if p <= 0.0 or abs(error) > second_ord_lim / (p * p):
        return -(second_ord_lim / abs(rate_cmd)) * rate_state if rate_cmd else 0.0
    return -p * rate_state


def stopping_distance(speed_m_s: float, p: float, accel_max_m_s2: float) -> float:
    """Distance the square-root controller needs to stop from ``speed_m_s`` (its inverse)."""
    if accel_max_m_s2 <= 0.0:
        return speed_m_s / p if p > 0.0 else 0.0
    if p <= 0.0:
        return speed_m_s * speed_m_s / (2.0 * accel_max_m_s2)
    if speed_m_s < accel_max_m_s2 / p:
        return speed_m_s / p
    return accel_max_m_s2 / (2.0 * p * p) + speed_m_s * speed_m_s / (2.0 * accel_max_m_s2)


def _limit_accel_corner(vx: float, vy: float, ax: float, ay: float, amax: float) -> tuple[float, float]:
    """Limit a horizontal acceleration to ``amax``, braking along the velocity first
    (ArduPilot's limit_accel_corner_xy): the along-track brake gets its share before the
    cross-track part; accelerating, the cross-track part goes first."""
    v = math.hypot(vx, vy)
    a = math.hypot(ax, ay)
    if v == 0.0:
        if a > amax:
            ax, ay = ax * amax / a, ay * amax / a
        return ax, ay
    if a > 2.0 * amax:
        ax, ay = ax * 2.0 * amax / a, ay * 2.0 * amax / a
    ux, uy = vx / v, vy / v
    along = ax * ux + ay * uy
    cx, cy = ax - along * ux, ay - along * uy
    cross = math.hypot(cx, cy)
    if along > 0.0:
        if cross > amax:
            cx, cy, cross = cx * amax / cross, cy * amax / cross, amax
        along = min(along, math.sqrt(max(amax * amax - cross * cross, 0.0)))
    else:
        along = max(along, -amax)
        room = math.sqrt(max(amax * amax - along * along, 0.0))
        if cross > room:
            cx, cy = cx * room / cross, cy * room / cross
    return cx + along * ux, cy + along * uy


def _kinematic_limit(dx: float, dy: float, dz: float, speed_xy: float, up: float, down: float) -> tuple[float, float]:
    """(horizontal, vertical) speed limits for a straight line along (dx, dy, dz) NED within
    the horizontal and the up / down limits (ArduPilot's kinematic_limit)."""
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    if length == 0.0:
        return 0.0, 0.0
    fxy = math.hypot(dx, dy) / length
    fz = abs(dz) / length
    zlim = down if dz > 0.0 else up
    speed = math.inf
    if fxy > 0.0:
        speed = speed_xy / fxy
    if fz > 0.0:
        speed = min(speed, zlim / fz)
    return speed * fxy, speed * fz


class PosControl:
    """The kinematic target of the position controller, NED, SI units.

    Args:
        position_ned_m: where the target starts (at rest).
        speed_xy_m_s, climb_m_s, descent_m_s: speed limits (positive).
        accel_xy_m_s2, accel_z_m_s2: acceleration limits (positive).
        pos_xy_p, pos_z_p: the position loop's P gains (PSC_POSXY_P, PSC_POSZ_P), 1/s: the
            stopping point is where the controller with these gains stops.

    Raises:
        ValueError: a limit that is not positive and finite.
    """

    def __init__(self, position_ned_m, speed_xy_m_s: float, climb_m_s: float, descent_m_s: float,
                 accel_xy_m_s2: float, accel_z_m_s2: float, pos_xy_p: float = 1.0, pos_z_p: float = 1.0,
                 jerk_xy_m_s3: float = JERK_XY_M_S3, jerk_z_m_s3: float = JERK_Z_M_S3):
        for name, v in (("speed_xy_m_s", speed_xy_m_s), ("climb_m_s", climb_m_s), ("descent_m_s", descent_m_s),
                        ("accel_xy_m_s2", accel_xy_m_s2), ("accel_z_m_s2", accel_z_m_s2),
                        ("jerk_xy_m_s3", jerk_xy_m_s3), ("jerk_z_m_s3", jerk_z_m_s3)):
            if not (v > 0.0 and math.isfinite(v)):
                raise ValueError(f"PosControl: {name} must be positive, got {v!r}")
        self.speed_xy_m_s = float(speed_xy_m_s)
        self.climb_m_s = float(climb_m_s)
        self.descent_m_s = float(descent_m_s)
        self.accel_xy_m_s2 = float(accel_xy_m_s2)
        self.accel_z_m_s2 = float(accel_z_m_s2)
        self.pos_xy_p = float(pos_xy_p)
        self.pos_z_p = float(pos_z_p)
        self.jerk_xy_m_s3 = float(jerk_xy_m_s3)
        self.jerk_z_m_s3 = float(jerk_z_m_s3)
        self._p = [0.0, 0.0, 0.0]
        self._v = [0.0, 0.0, 0.0]
        self._a = [0.0, 0.0, 0.0]
        self._j = [0.0, 0.0, 0.0]
        self.reset(position_ned_m)

    # -- state
    @property
    def pos(self) -> np.ndarray:
        return np.array(self._p)

    @property
    def vel(self) -> np.ndarray:
        return np.array(self._v)

    @property
    def accel(self) -> np.ndarray:
        return np.array(self._a)

    @property
    def jerk(self) -> np.ndarray:
        """How fast the target's acceleration changed in the last loop, NED m/s^3."""
        return np.array(self._j)

    def reset(self, position_ned_m, velocity_ned_m_s=None) -> None:
        """Start the target at a position and velocity (default at rest), zero acceleration
        (ArduCopter's init_xy_controller / init_z_controller)."""
        self._p = [float(position_ned_m[0]), float(position_ned_m[1]), float(position_ned_m[2])]
        if velocity_ned_m_s is None:
            self._v = [0.0, 0.0, 0.0]
        else:
            self._v = [float(velocity_ned_m_s[0]), float(velocity_ned_m_s[1]), float(velocity_ned_m_s[2])]
        self._a = [0.0, 0.0, 0.0]
        self._j = [0.0, 0.0, 0.0]

    def reset_z(self, position_down_m: float, velocity_down_m_s: float = 0.0) -> None:
        """Restart the vertical target only."""
        self._p[2], self._v[2], self._a[2], self._j[2] = float(position_down_m), float(velocity_down_m_s), 0.0, 0.0

    def stopping_point(self, position_ned_m, velocity_ned_m_s) -> np.ndarray:
        """Where the vehicle stops from ``velocity_ned_m_s`` under this controller (NED m)."""
        px, py, pz = (float(c) for c in position_ned_m[:3])
        vx, vy, vz = (float(c) for c in velocity_ned_m_s[:3])
        v = math.hypot(vx, vy)
        if v > 0.0:
            d = stopping_distance(min(v, self.speed_xy_m_s), self.pos_xy_p, self.accel_xy_m_s2)
            px, py = px + vx * d / v, py + vy * d / v
        if vz != 0.0:
            pz += math.copysign(stopping_distance(abs(vz), self.pos_z_p, self.accel_z_m_s2), vz)
        return np.array([px, py, pz])

    # -- one loop
    def _advance(self, axes: range, dt_s: float) -> None:
        p, v, a = self._p, self._v, self._a
        for i in axes:
            p[i] += v[i] * dt_s + 0.5 * a[i] * dt_s * dt_s
            v[i] += a[i] * dt_s

    def input_pos_xy(self, north_m: float, east_m: float, dt_s: float, speed_xy_m_s: float | None = None) -> None:
        """Move the horizontal target toward (north_m, east_m) for one loop."""
        self._advance(range(2), dt_s)
        vmax = self.speed_xy_m_s if speed_xy_m_s is None else speed_xy_m_s
        amax, jerk = self.accel_xy_m_s2, self.jerk_xy_m_s3
        k_v = jerk / amax
        p, v = self._p, self._v
        ex, ey = north_m - p[0], east_m - p[1]
        dist = math.hypot(ex, ey)
        cx = cy = 0.0
        if dist > 0.0:
            closing = (v[0] * ex + v[1] * ey) / dist
            cmd = sqrt_controller(dist, k_v, amax, dt_s)
            cmd += sqrt_controller_rate(dist, cmd, closing, k_v, amax) / k_v
            cmd = max(-vmax, min(vmax, cmd))
            cx, cy = ex * cmd / dist, ey * cmd / dist
        ax, ay = (cx - v[0]) * k_v, (cy - v[1]) * k_v
        ax, ay = _limit_accel_corner(v[0], v[1], ax, ay, amax)
        self._shape_accel_xy(ax, ay, jerk, dt_s)

    def input_vel_xy(self, north_m_s: float, east_m_s: float, dt_s: float,
                     accel_xy_m_s2: float | None = None) -> None:
        """Shape the horizontal target's velocity toward (north_m_s, east_m_s) for one loop
        (zero: brake to a stop and stay there), within ``accel_xy_m_s2`` (default the limit)."""
        self._advance(range(2), dt_s)
        amax = self.accel_xy_m_s2 if accel_xy_m_s2 is None else accel_xy_m_s2
        jerk = self.jerk_xy_m_s3
        v = self._v
        ex, ey = north_m_s - v[0], east_m_s - v[1]
        err = math.hypot(ex, ey)
        ax = ay = 0.0
        if err > 0.0:
            rate = sqrt_controller(err, jerk / amax, jerk, dt_s)
            ax, ay = ex * rate / err, ey * rate / err
        ax, ay = _limit_accel_corner(v[0], v[1], ax, ay, amax)
        self._shape_accel_xy(ax, ay, jerk, dt_s)

    def input_vel_z(self, down_m_s: float, dt_s: float) -> None:
        """Shape the vertical target's velocity toward ``down_m_s`` (NED, down positive)."""
        self._advance(range(2, 3), dt_s)
        amax = min(self.accel_z_m_s2, MAX_ACCEL_Z_M_S2)
        jerk = self.jerk_z_m_s3
        a = self._a
        target = sqrt_controller(down_m_s - self._v[2], jerk / amax, jerk, dt_s)
        target = max(-amax, min(amax, target))
        step = jerk * dt_s
        da = max(-step, min(step, target - a[2]))
        a[2] += da
        self._j[2] = da / dt_s

    def input_vel(self, velocity_ned_m_s, dt_s: float,
                  accel_xy_m_s2: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Shape the target's velocity toward a demanded NED velocity for one loop (ArduCopter's
        input_vel_accel_xy / _z: the position target integrates the shaped velocity); returns
        (position, velocity, acceleration) of the target."""
        self.input_vel_xy(float(velocity_ned_m_s[0]), float(velocity_ned_m_s[1]), dt_s, accel_xy_m_s2)
        self.input_vel_z(float(velocity_ned_m_s[2]), dt_s)
        return self.pos, self.vel, self.accel

    def input_pos_z(self, down_m: float, dt_s: float, climb_m_s: float | None = None,
                    descent_m_s: float | None = None) -> None:
        """Move the vertical target toward ``down_m`` (NED) for one loop."""
        self._advance(range(2, 3), dt_s)
        up = self.climb_m_s if climb_m_s is None else climb_m_s
        down = self.descent_m_s if descent_m_s is None else descent_m_s
        amax = min(self.accel_z_m_s2, MAX_ACCEL_Z_M_S2)
        jerk = self.jerk_z_m_s3
        k_v = jerk / amax
        p, v, a = self._p, self._v, self._a
        err = down_m - p[2]
        cmd = sqrt_controller(err, k_v, amax, dt_s)
        cmd += sqrt_controller_rate(err, cmd, v[2], k_v, amax) / k_v
        cmd = max(-up, min(down, cmd))
        target = (cmd - v[2]) * k_v
        target = max(-amax, min(amax, target))
        step = jerk * dt_s
        da = max(-step, min(step, target - a[2]))
        a[2] += da
        self._j[2] = da / dt_s

    def input_pos(self, target_ned_m, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Move the target toward a 3D destination for one loop, along the straight line at
        the speeds it allows (ArduCopter's input_pos_xyz); returns (position, velocity,
        acceleration) of the target, NED."""
        tn, te, td = float(target_ned_m[0]), float(target_ned_m[1]), float(target_ned_m[2])
        p = self._p
        vxy, vz = _kinematic_limit(tn - p[0], te - p[1], td - p[2], self.speed_xy_m_s, self.climb_m_s,
                                   self.descent_m_s)
        self.input_pos_xy(tn, te, dt_s, speed_xy_m_s=vxy if vxy > 0.0 else self.speed_xy_m_s)
        z_up = vz if td < p[2] and vz > 0.0 else self.climb_m_s
        z_down = vz if td > p[2] and vz > 0.0 else self.descent_m_s
        self.input_pos_z(td, dt_s, climb_m_s=z_up, descent_m_s=z_down)
        return self.pos, self.vel, self.accel

    def _shape_accel_xy(self, ax: float, ay: float, jerk: float, dt_s: float) -> None:
        a = self._a
        dx, dy = ax - a[0], ay - a[1]
        d = math.hypot(dx, dy)
        step = jerk * dt_s
        if d > step:
            dx, dy = dx * step / d, dy * step / d
        a[0] += dx
        a[1] += dy
        self._j[0], self._j[1] = dx / dt_s, dy / dt_s
