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

from foundation.units import GRAVITY_M_S2
from mav_sim_stub.fc.sensors import Estimate


@dataclass(frozen=True)
class Airframe:
    """What the controllers assume about the vehicle (from params_data/robot.toml)."""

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
        # per rotor: (roll, pitch, yaw) thrust per unit torque, as floats (six rotors: a Python
        # loop is cheaper than numpy's per-call cost)
        self._rows = [tuple(float(c) for c in row[1:4]) for row in self._pinv]

    def mix(self, collective_n: float, torque_frd_nm, min_thrust_n: float) -> tuple[np.ndarray, bool]:
        """Per-rotor thrust (N) in [min_thrust_n, max_thrust_n] and whether it had to give way."""
        thrust, sat = self.mix_floats(float(collective_n), float(torque_frd_nm[0]), float(torque_frd_nm[1]),
                                      float(torque_frd_nm[2]), float(min_thrust_n))
        return np.array(thrust), sat

    def mix_floats(self, collective_n: float, roll_nm: float, pitch_nm: float, yaw_nm: float,
                   min_thrust_n: float) -> tuple[list[float], bool]:
        """:meth:`mix` on floats: per-rotor thrust (N) as a list."""
        tmax = self.airframe.max_thrust_n
        rows = self._rows
        base = collective_n / len(rows)
        rp = []
        yaw = []
        rp_lo = rp_hi = None
        for a, b, c in rows:
            x = a * roll_nm + b * pitch_nm
            rp.append(x)
            yaw.append(c * yaw_nm)
            if rp_lo is None or x < rp_lo:
                rp_lo = x
            if rp_hi is None or x > rp_hi:
                rp_hi = x
        sat = False
        room = tmax - min_thrust_n
        # 1. roll/pitch must fit within the range around some collective
        span = rp_hi - rp_lo
        k = 1.0
        if span > room:
            k = room / span
            sat = True
        # 2. the collective moves only as far as roll/pitch need to fit
        shift = 0.0
        lo, hi = base + rp_lo * k, base + rp_hi * k
        if lo < min_thrust_n:
            shift = min_thrust_n - lo
            sat = True
        elif hi > tmax:
            shift = -(hi - tmax)
            sat = True
        t = [base + x * k + shift for x in rp] if k != 1.0 or shift else [base + x for x in rp]
        # 3. yaw gets the room left around that collective, never more: a yaw demand does not
        # raise or lower the collective (ArduCopter's mixer limits yaw to its headroom)
        scale = 1.0
        for ti, yi in zip(t, yaw, strict=True):
            if yi > 0.0:
                r = (tmax - ti) / yi
                if r < scale:
                    scale = r
            elif yi < 0.0:
                r = (min_thrust_n - ti) / yi
                if r < scale:
                    scale = r
        if scale < 0.0:
            scale = 0.0
        if scale < 1.0:
            sat = True
        out = []
        for ti, yi in zip(t, yaw, strict=True):
            x = ti + scale * yi
            out.append(min_thrust_n if x < min_thrust_n else tmax if x > tmax else x)
        return out, sat


def _limit2(x: float, y: float, limit: float) -> tuple[float, float]:
    """(x, y) scaled down to length ``limit`` if longer."""
    n = math.sqrt(x * x + y * y)
    if n > limit:
        k = limit / n
        return x * k, y * k
    return x, y


@dataclass
class _Memory:
    vel_xy_i: list = field(default_factory=lambda: [0.0, 0.0])
    vel_z_i: float = 0.0
    rate_i: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    rate_prev: list | None = None
    rate_d_filt: list = field(default_factory=lambda: [0.0, 0.0, 0.0])


class CascadeController:
    """The cascade. ``step`` is deterministic given the estimate, setpoint and integrators.

    The arithmetic is on floats, axis by axis (numpy's per-call cost on 2-, 3- and 4-vectors is
    larger than the arithmetic: the FC steps at 400 Hz inside lockstep runs)."""

    def __init__(self, airframe: Airframe, gains: Gains):
        self.airframe = airframe
        self.gains = gains
        self.mixer = Mixer(airframe)
        self._m = _Memory()
        # the mass the vertical loop feeds forward (kg): the airframe's, or what the learnt hover
        # throttle implies (FlightController, MOT_HOVER_LEARN)
        self.mass_kg = airframe.mass_kg

    def reset(self) -> None:
        """Zero the integrators (on the ground, on arming, on a mode change that needs it)."""
        self._m = _Memory()

    def step(self, est: Estimate, sp: Setpoint, dt_s: float) -> MotorCommand:
        g = self.gains
        af = self.airframe
        m = self._m
        mass = self.mass_kg
        G = GRAVITY_M_S2
        qw, qx, qy, qz = est.quaternion_wxyz.tolist()
        vn, ve, vd = est.velocity_ned_m_s.tolist()
        pn, pe, pd = est.position_ned_m.tolist()
        sp_pos, sp_vel, sp_acc = sp.position_ned_m, sp.velocity_ned_m_s, sp.accel_ned_m_s2

        # ---- vertical: acceleration demand (NED z, down positive) or direct thrust
        thrust_direct = sp.thrust_fraction
        az = 0.0
        if thrust_direct is None:
            if sp.climb_rate_m_s is not None:
                vz_t = -sp.climb_rate_m_s
            elif sp_pos is not None:
                ff = 0.0 if sp_vel is None else float(sp_vel[2])
                vz_t = g.pos_z_p * (float(sp_pos[2]) - pd) + ff
            elif sp_vel is not None:
                vz_t = float(sp_vel[2])
            else:
                vz_t = 0.0
            vz_t = min(max(vz_t, -g.max_climb_m_s * 1.2), g.max_descent_m_s * 1.2)
            ez = vz_t - vd
            m.vel_z_i = min(max(m.vel_z_i + g.vel_z_i * ez * dt_s, -4.0), 4.0)
            az = g.vel_z_p * ez + m.vel_z_i
            if sp_acc is not None:
                az += float(sp_acc[2])
            az = min(max(az, -0.8 * G), 0.8 * G)

        # ---- horizontal: attitude target
        ffr = ffp = None
        if sp.attitude_wxyz is not None:
            a0, a1, a2, a3 = np.asarray(sp.attitude_wxyz, dtype=float).tolist()
            n = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2 + a3 * a3)
            tw, tx, ty, tz = a0 / n, a1 / n, a2 / n, a3 / n
        else:
            if sp_pos is not None:
                ffx, ffy = (0.0, 0.0) if sp_vel is None else (float(sp_vel[0]), float(sp_vel[1]))
                vxt = g.pos_xy_p * (float(sp_pos[0]) - pn) + ffx
                vyt = g.pos_xy_p * (float(sp_pos[1]) - pe) + ffy
            elif sp_vel is not None:
                vxt, vyt = float(sp_vel[0]), float(sp_vel[1])
            else:
                vxt = vyt = 0.0
            vxt, vyt = _limit2(vxt, vyt, g.max_speed_xy_m_s * 1.2)
            ex, ey = vxt - vn, vyt - ve
            ix, iy = m.vel_xy_i
            m.vel_xy_i = list(_limit2(ix + g.vel_xy_i * ex * dt_s, iy + g.vel_xy_i * ey * dt_s, 2.0))
            ax = g.vel_xy_p * ex + m.vel_xy_i[0]
            ay = g.vel_xy_p * ey + m.vel_xy_i[1]
            if sp_acc is not None:
                ax += float(sp_acc[0])
                ay += float(sp_acc[1])
            ax, ay = _limit2(ax, ay, (G - az) * math.tan(g.angle_max_rad))
            # body z (down) in the world: opposite the thrust demand
            t_norm = math.sqrt(ax * ax + ay * ay + (az - G) * (az - G))
            zb0, zb1, zb2 = -ax / t_norm, -ay / t_norm, -(az - G) / t_norm
            yaw_t = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz)) if sp.yaw_rad is None \
                else sp.yaw_rad
            xc0, xc1 = math.cos(yaw_t), math.sin(yaw_t)
            yb0, yb1, yb2 = -zb2 * xc1, zb2 * xc0, zb0 * xc1 - zb1 * xc0          # z_b x x_c
            n = math.sqrt(yb0 * yb0 + yb1 * yb1 + yb2 * yb2)
            yb0, yb1, yb2 = yb0 / n, yb1 / n, yb2 / n
            xb0, xb1, xb2 = yb1 * zb2 - yb2 * zb1, yb2 * zb0 - yb0 * zb2, yb0 * zb1 - yb1 * zb0   # y_b x z_b
            tw, tx, ty, tz = _rotmat_to_quat_floats(xb0, yb0, zb0, xb1, yb1, zb1, xb2, yb2, zb2)
            if sp.jerk_ned_m_s3 is not None:
                # the thrust direction turns as the demand changes: d(z_b)/dt from the jerk, and
                # the angular velocity that turns it, in the body frame (rate feed-forward)
                jx, jy, jz = np.asarray(sp.jerk_ned_m_s3, dtype=float).tolist()
                dot = zb0 * jx + zb1 * jy + zb2 * jz
                d0, d1, d2 = -(jx - zb0 * dot) / t_norm, -(jy - zb1 * dot) / t_norm, -(jz - zb2 * dot) / t_norm
                w0, w1, w2 = zb1 * d2 - zb2 * d1, zb2 * d0 - zb0 * d2, zb0 * d1 - zb1 * d0   # z_b x dz_b
                # R^T w, the body frame (R = quat_to_rotmat of the estimate: its first two columns)
                r00, r10, r20 = 1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy + qw * qz), 2 * (qx * qz - qw * qy)
                r01, r11, r21 = 2 * (qx * qy - qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz + qw * qx)
                ffr = r00 * w0 + r10 * w1 + r20 * w2
                ffp = r01 * w0 + r11 * w1 + r21 * w2

        # ---- collective
        if thrust_direct is not None:
            collective = float(thrust_direct) * len(af.rotor_positions_m) * af.max_thrust_n
        else:
            collective = mass * (G - az) / max(1 - 2 * (qx * qx + qy * qy), 0.5)     # R22: the tilt

        # ---- attitude -> rate targets: q_err = conj(q) * q_t
        ew = qw * tw + qx * tx + qy * ty + qz * tz
        ex_ = qw * tx - qx * tw - qy * tz + qz * ty
        ey_ = qw * ty + qx * tz - qy * tw - qz * tx
        ez_ = qw * tz - qx * ty + qy * tx - qz * tw
        if ew < 0:
            ex_, ey_, ez_ = -ex_, -ey_, -ez_
        kp = g.ang_p
        rt = [kp[0] * (2.0 * ex_), kp[1] * (2.0 * ey_), kp[2] * (2.0 * ez_)]
        if sp.attitude_wxyz is None and sp.yaw_rad is None:
            rt[2] = 0.0
        rt[2] += sp.yaw_rate_rad_s
        if ffr is not None:
            rt[0] += ffr
            rt[1] += ffp
        rmax = g.rate_max_rad_s
        rt = [-r if x < -r else r if x > r else x for x, r in zip(rt, rmax, strict=True)]

        # ---- rate -> angular acceleration -> torque
        w = est.rates_frd_rad_s.tolist()
        if m.rate_prev is None:
            m.rate_prev = w
        kd = min(1.0, dt_s * 2 * math.pi * 20.0)
        J = af.inertia_kg_m2
        alpha = [0.0, 0.0, 0.0]
        for i in range(3):
            er = rt[i] - w[i]
            m.rate_i[i] = min(max(m.rate_i[i] + g.rate_i[i] * er * dt_s, -3.0), 3.0)
            dw = (w[i] - m.rate_prev[i]) / dt_s
            m.rate_d_filt[i] += (dw - m.rate_d_filt[i]) * kd
            alpha[i] = g.rate_p[i] * er + m.rate_i[i] - g.rate_d[i] * m.rate_d_filt[i]
        m.rate_prev = w
        jw0, jw1, jw2 = J[0] * w[0], J[1] * w[1], J[2] * w[2]
        tq0 = J[0] * alpha[0] + (w[1] * jw2 - w[2] * jw1)
        tq1 = J[1] * alpha[1] + (w[2] * jw0 - w[0] * jw2)
        tq2 = J[2] * alpha[2] + (w[0] * jw1 - w[1] * jw0)

        thrust, sat = self.mixer.mix_floats(collective, tq0, tq1, tq2, g.spin_min * af.max_thrust_n)
        tmax = af.max_thrust_n
        return MotorCommand(throttle=np.array([t / tmax for t in thrust]), collective_n=collective, saturated=sat,
                            attitude_target_wxyz=np.array([tw, tx, ty, tz]), rate_target_frd_rad_s=np.array(rt))


def _rotmat_to_quat_floats(r00, r01, r02, r10, r11, r12, r20, r21, r22) -> tuple[float, float, float, float]:
    """Unit wxyz quaternion of a rotation matrix given by its elements (row by row)."""
    tr = r00 + r11 + r22
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return q[0] / n, q[1] / n, q[2] / n, q[3] / n
