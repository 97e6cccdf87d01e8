"""Cascaded multirotor control: position -> velocity -> attitude -> rate -> mixer -> motors.

Pure in the sense the design asks for: a controller step is a function of the estimate, the
setpoint and the controller's own integrator memory; it touches no vehicle, socket or clock.
The FC firmware calls :meth:`CascadeController.step` at its declared loop rate (400 Hz) and
hands the resulting throttles to the vehicle.

Conventions: world NED, body FRD; thrust acts along body -z. A rotor at body position
(x, y, z) with thrust T produces roll torque -y T and pitch torque x T; its reaction yaw torque
is ``spin * yaw_torque_per_thrust_m * T`` about +z (spin +1 = counter-clockwise seen from above,
whose reaction turns the body clockwise seen from above = positive yaw in FRD). Throttle is
taken as linear in thrust: throttle = thrust / max_thrust_n.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mav_sim_stub.fc.sensors import Estimate, quat_multiply, quat_to_euler, quat_to_rotmat

GRAVITY_M_S2 = 9.80665


def _cross(a, b) -> np.ndarray:
    """3-vector cross product (np.cross is ~40 us a call: too slow at 1200 Hz)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


@dataclass(frozen=True)
class Airframe:
    """What the controllers assume about the vehicle (from params/robot.toml)."""

    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]       # principal, body FRD
    rotor_positions_m: tuple[tuple[float, float, float], ...]
    rotor_spin: tuple[int, ...]
    max_thrust_n: float
    yaw_torque_per_thrust_m: float

    @property
    def rotor_count(self) -> int:
        return len(self.rotor_positions_m)

    @property
    def hover_throttle(self) -> float:
        return self.mass_kg * GRAVITY_M_S2 / (self.rotor_count * self.max_thrust_n)

    @classmethod
    def from_robot(cls, robot) -> Airframe:
        """Airframe of a :class:`foundation.params.RobotParams`; inertia from a lumped-mass model."""
        return cls(mass_kg=robot.body.mass_kg, inertia_kg_m2=estimate_inertia(robot),
                   rotor_positions_m=robot.rotors.positions_m(), rotor_spin=tuple(robot.rotors.spin),
                   max_thrust_n=robot.rotors.max_thrust_n,
                   yaw_torque_per_thrust_m=robot.rotors.yaw_torque_per_thrust_m)


def estimate_inertia(robot) -> tuple[float, float, float]:
    """Principal inertia (kg m^2) of a lumped model: motors+arms at the rotor radius, a central
    disc for the frame and battery, the legs as point masses 0.3 m out and 0.2 m down."""
    n = robot.rotors.count
    r_rot = robot.rotors.opposite_distance_m / 2.0
    m_motor = 0.35
    m_legs = robot.legs_mass_kg
    m_core = max(robot.body.mass_kg - m_legs - n * m_motor, 0.5)
    izz = n * m_motor * r_rot ** 2 + 0.5 * m_core * robot.body.frame_radius_m ** 2 + m_legs * 0.3 ** 2
    ixx = 0.5 * n * m_motor * r_rot ** 2 + 0.25 * m_core * robot.body.frame_radius_m ** 2 \
        + m_legs * (0.5 * 0.3 ** 2 + 0.2 ** 2)
    return (ixx, ixx, izz)


@dataclass(frozen=True)
class Gains:
    """Controller gains and limits, SI (built from the ATC_/PSC_ params)."""

    pos_xy_p: float = 1.0
    vel_xy_p: float = 1.8
    vel_xy_i: float = 0.4
    pos_z_p: float = 1.2
    vel_z_p: float = 3.0
    vel_z_i: float = 1.5
    ang_p: tuple[float, float, float] = (5.0, 5.0, 2.0)
    rate_p: tuple[float, float, float] = (14.0, 14.0, 4.0)
    rate_i: tuple[float, float, float] = (4.0, 4.0, 0.5)
    rate_d: tuple[float, float, float] = (0.2, 0.2, 0.0)
    rate_max_rad_s: tuple[float, float, float] = (math.pi, math.pi, math.pi / 2)
    angle_max_rad: float = math.radians(30.0)
    max_speed_xy_m_s: float = 5.0
    max_climb_m_s: float = 1.5
    max_descent_m_s: float = 1.0
    spin_min: float = 0.15

    @classmethod
    def from_params(cls, p) -> Gains:
        return cls(
            pos_xy_p=p["PSC_POSXY_P"], vel_xy_p=p["PSC_VELXY_P"], vel_xy_i=p["PSC_VELXY_I"],
            pos_z_p=p["PSC_POSZ_P"], vel_z_p=p["PSC_VELZ_P"], vel_z_i=p["PSC_VELZ_I"],
            ang_p=(p["ATC_ANG_RLL_P"], p["ATC_ANG_PIT_P"], p["ATC_ANG_YAW_P"]),
            rate_p=(p["ATC_RAT_RLL_P"], p["ATC_RAT_PIT_P"], p["ATC_RAT_YAW_P"]),
            rate_i=(p["ATC_RAT_RLL_I"], p["ATC_RAT_PIT_I"], p["ATC_RAT_YAW_I"]),
            rate_d=(p["ATC_RAT_RLL_D"], p["ATC_RAT_PIT_D"], 0.0),
            rate_max_rad_s=(math.radians(p["ATC_RATE_RP_MAX"]),) * 2 + (math.radians(p["ATC_RATE_Y_MAX"]),),
            angle_max_rad=math.radians(p["ANGLE_MAX"] / 100.0),
            max_speed_xy_m_s=p["WPNAV_SPEED"] / 100.0,
            max_climb_m_s=p["WPNAV_SPEED_UP"] / 100.0,
            max_descent_m_s=p["WPNAV_SPEED_DN"] / 100.0,
            spin_min=p["MOT_SPIN_MIN"],
        )


@dataclass(frozen=True)
class Setpoint:
    """One control target. Horizontal: attitude > position (+velocity feed-forward) > velocity.
    Vertical: thrust fraction > climb rate > position z (+velocity ff) > velocity z.

    position_ned_m / velocity_ned_m_s / accel_ned_m_s2: (3,) arrays or None.
    jerk_ned_m_s3: how fast the acceleration feed-forward changes, (3,) or None: turned into the
        body-rate feed-forward that tilts the thrust as fast as the demand turns (the attitude
        loop alone lags a turning demand by 1 / ATC_ANG_*_P).
    attitude_wxyz: body->NED unit quaternion (its yaw is used too).
    thrust_fraction: collective thrust as a fraction of all rotors' max thrust, 0..1.
    climb_rate_m_s: up-positive vertical speed demand.
    yaw_rad: heading target (None: yaw rate only).
    """

    position_ned_m: np.ndarray | None = None
    velocity_ned_m_s: np.ndarray | None = None
    accel_ned_m_s2: np.ndarray | None = None
    jerk_ned_m_s3: np.ndarray | None = None
    attitude_wxyz: np.ndarray | None = None
    thrust_fraction: float | None = None
    climb_rate_m_s: float | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float = 0.0


@dataclass(frozen=True)
class MotorCommand:
    """Mixer output: per-rotor throttle 0..1 and what the cascade wanted."""

    throttle: np.ndarray
    collective_n: float
    saturated: bool
    attitude_target_wxyz: np.ndarray
    rate_target_frd_rad_s: np.ndarray


class Mixer:
    """Thrust + body torques -> per-rotor thrust: roll/pitch first (the collective shifts if they
    need it), then yaw within the room left (the collective never moves for yaw)."""

    def __init__(self, airframe: Airframe):
        self.airframe = airframe
        pos = np.array(airframe.rotor_positions_m, dtype=float)
        spin = np.array(airframe.rotor_spin, dtype=float)
        self.allocation = np.vstack([np.ones(len(pos)), -pos[:, 1], pos[:, 0],
                                     spin * airframe.yaw_torque_per_thrust_m])
        self._pinv = np.linalg.pinv(self.allocation)

    def mix(self, collective_n: float, torque_frd_nm: np.ndarray, min_thrust_n: float) -> tuple[np.ndarray, bool]:
        """Per-rotor thrust (N) in [min_thrust_n, max_thrust_n] and whether it had to give way."""
        tmax = self.airframe.max_thrust_n
        n = self.airframe.rotor_count
        base = np.full(n, collective_n / n)
        rp = self._pinv[:, 1:3] @ np.asarray(torque_frd_nm[:2], dtype=float)
        yaw = self._pinv[:, 3] * float(torque_frd_nm[2])
        sat = False
        # 1. roll/pitch must fit within the range around some collective
        span = rp.max() - rp.min()
        if span > tmax - min_thrust_n:
            rp *= (tmax - min_thrust_n) / span
            sat = True
        # 2. the collective moves only as far as roll/pitch need to fit
        t = base + rp
        lo, hi = t.min(), t.max()
        if lo < min_thrust_n:
            t += min_thrust_n - lo
            sat = True
        elif hi > tmax:
            t -= hi - tmax
            sat = True
        # 3. yaw gets the room left around that collective, never more: a yaw demand does not
        # raise or lower the collective (ArduCopter's mixer limits yaw to its headroom)
        scale = 1.0
        for ti, yi in zip(t, yaw, strict=True):
            if yi > 0.0:
                scale = min(scale, (tmax - ti) / yi)
            elif yi < 0.0:
                scale = min(scale, (min_thrust_n - ti) / yi)
        scale = max(scale, 0.0)
        if scale < 1.0:
            sat = True
        t = t + scale * yaw
        return np.clip(t, min_thrust_n, tmax), sat


def _limit_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v


@dataclass
class _Memory:
    vel_xy_i: np.ndarray = field(default_factory=lambda: np.zeros(2))
    vel_z_i: float = 0.0
    rate_i: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rate_prev: np.ndarray | None = None
    rate_d_filt: np.ndarray = field(default_factory=lambda: np.zeros(3))


class CascadeController:
    """The cascade. ``step`` is deterministic given the estimate, setpoint and integrators."""

    def __init__(self, airframe: Airframe, gains: Gains):
        self.airframe = airframe
        self.gains = gains
        self.mixer = Mixer(airframe)
        self._m = _Memory()

    def reset(self) -> None:
        """Zero the integrators (on the ground, on arming, on a mode change that needs it)."""
        self._m = _Memory()

    def step(self, est: Estimate, sp: Setpoint, dt_s: float) -> MotorCommand:
        g = self.gains
        af = self.airframe
        m = self._m
        mass = af.mass_kg
        R = quat_to_rotmat(est.quaternion_wxyz)
        _, _, yaw_now = quat_to_euler(est.quaternion_wxyz)
        v = est.velocity_ned_m_s
        p = est.position_ned_m

        # ---- vertical: acceleration demand (NED z, down positive) or direct thrust
        thrust_direct = sp.thrust_fraction
        az = 0.0
        if thrust_direct is None:
            if sp.climb_rate_m_s is not None:
                vz_t = -sp.climb_rate_m_s
            elif sp.position_ned_m is not None:
                ff = 0.0 if sp.velocity_ned_m_s is None else float(sp.velocity_ned_m_s[2])
                vz_t = g.pos_z_p * (float(sp.position_ned_m[2]) - p[2]) + ff
            elif sp.velocity_ned_m_s is not None:
                vz_t = float(sp.velocity_ned_m_s[2])
            else:
                vz_t = 0.0
            vz_t = min(max(vz_t, -g.max_climb_m_s * 1.2), g.max_descent_m_s * 1.2)
            ez = vz_t - v[2]
            m.vel_z_i = min(max(m.vel_z_i + g.vel_z_i * ez * dt_s, -4.0), 4.0)
            az = g.vel_z_p * ez + m.vel_z_i
            if sp.accel_ned_m_s2 is not None:
                az += float(sp.accel_ned_m_s2[2])
            az = min(max(az, -0.8 * GRAVITY_M_S2), 0.8 * GRAVITY_M_S2)

        # ---- horizontal: attitude target
        rate_ff = None
        if sp.attitude_wxyz is not None:
            q_t = np.asarray(sp.attitude_wxyz, dtype=float)
            q_t = q_t / np.linalg.norm(q_t)
        else:
            if sp.position_ned_m is not None:
                ff = np.zeros(2) if sp.velocity_ned_m_s is None else np.asarray(sp.velocity_ned_m_s[:2], dtype=float)
                vxy_t = g.pos_xy_p * (np.asarray(sp.position_ned_m[:2], dtype=float) - p[:2]) + ff
            elif sp.velocity_ned_m_s is not None:
                vxy_t = np.asarray(sp.velocity_ned_m_s[:2], dtype=float)
            else:
                vxy_t = np.zeros(2)
            vxy_t = _limit_norm(vxy_t, g.max_speed_xy_m_s * 1.2)
            exy = vxy_t - v[:2]
            m.vel_xy_i = _limit_norm(m.vel_xy_i + g.vel_xy_i * exy * dt_s, 2.0)
            axy = g.vel_xy_p * exy + m.vel_xy_i
            if sp.accel_ned_m_s2 is not None:
                axy = axy + np.asarray(sp.accel_ned_m_s2[:2], dtype=float)
            up = GRAVITY_M_S2 - az
            axy = _limit_norm(axy, up * math.tan(g.angle_max_rad))
            z_b = -np.array([axy[0], axy[1], az - GRAVITY_M_S2])
            z_b /= np.linalg.norm(z_b)   # body z (down) in world: opposite the thrust demand
            yaw_t = yaw_now if sp.yaw_rad is None else sp.yaw_rad
            x_c = np.array([math.cos(yaw_t), math.sin(yaw_t), 0.0])
            y_b = _cross(z_b, x_c)
            y_b /= np.linalg.norm(y_b)
            x_b = _cross(y_b, z_b)
            q_t = _rotmat_to_quat(np.column_stack([x_b, y_b, z_b]))
            if sp.jerk_ned_m_s3 is not None:
                # the thrust direction turns as the demand changes: d(z_b)/dt from the jerk, and
                # the angular velocity that turns it, in the body frame (rate feed-forward)
                t_norm = math.sqrt(axy[0] ** 2 + axy[1] ** 2 + (az - GRAVITY_M_S2) ** 2)
                jx, jy, jz = (float(c) for c in sp.jerk_ned_m_s3)
                dot = z_b[0] * jx + z_b[1] * jy + z_b[2] * jz
                dz = -np.array([jx - z_b[0] * dot, jy - z_b[1] * dot, jz - z_b[2] * dot]) / t_norm
                rate_ff = R.T @ _cross(z_b, dz)

        # ---- collective
        if thrust_direct is not None:
            collective = float(thrust_direct) * af.rotor_count * af.max_thrust_n
        else:
            cos_tilt = max(float(R[2, 2]), 0.5)
            collective = mass * (GRAVITY_M_S2 - az) / cos_tilt

        # ---- attitude -> rate targets
        q_err = quat_multiply(np.array([est.quaternion_wxyz[0], *(-np.asarray(est.quaternion_wxyz[1:]))]), q_t)
        if q_err[0] < 0:
            q_err = -q_err
        ang_err = 2.0 * q_err[1:]
        rate_t = np.array(g.ang_p) * ang_err
        if sp.attitude_wxyz is None and sp.yaw_rad is None:
            rate_t[2] = 0.0
        rate_t[2] += sp.yaw_rate_rad_s
        if rate_ff is not None:
            rate_t[0] += rate_ff[0]
            rate_t[1] += rate_ff[1]
        rate_t = np.clip(rate_t, -np.array(g.rate_max_rad_s), np.array(g.rate_max_rad_s))

        # ---- rate -> angular acceleration -> torque
        w = est.rates_frd_rad_s
        er = rate_t - w
        m.rate_i = np.clip(m.rate_i + np.array(g.rate_i) * er * dt_s, -3.0, 3.0)
        if m.rate_prev is None:
            m.rate_prev = w.copy()
        dw = (w - m.rate_prev) / dt_s
        m.rate_prev = w.copy()
        m.rate_d_filt += (dw - m.rate_d_filt) * min(1.0, dt_s * 2 * math.pi * 20.0)
        alpha = np.array(g.rate_p) * er + m.rate_i - np.array(g.rate_d) * m.rate_d_filt
        J = np.array(af.inertia_kg_m2)
        torque = J * alpha + _cross(w, J * w)

        min_t = g.spin_min * af.max_thrust_n
        thrust, sat = self.mixer.mix(collective, torque, min_t)
        return MotorCommand(throttle=thrust / af.max_thrust_n, collective_n=collective, saturated=sat,
                            attitude_target_wxyz=q_t, rate_target_frd_rad_s=rate_t)


def _rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    return q / np.linalg.norm(q)
