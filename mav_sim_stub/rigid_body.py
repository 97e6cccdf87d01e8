"""A plain rigid-body hexacopter standing on four spring-damper feet: a Vehicle for FC work.

Implements :class:`mav_sim_stub.fc.vehicle.Vehicle` without MuJoCo so the flight controller's
loops can be built and tested against the same seam the MuJoCo world implements. Six rotors
(params_data/robot.toml geometry, first-order motor lag, linear thrust in throttle, reaction yaw
torque), gravity, linear drag, and a ground plane at NED z = 0 touched by four feet
``foot_depth_m`` below the body origin (normal spring-damper, viscous friction capped by a
friction coefficient). Legs are rigid: joint targets are stored and read back as positions.
Integration: semi-implicit Euler at the step size the runner uses.
"""

from __future__ import annotations

import math

import numpy as np

from foundation.quat import quat_multiply, quat_to_rotmat
from foundation.units import GRAVITY_M_S2
from mav_sim_stub.fc.vehicle import VehicleState


def _cross(a, b) -> np.ndarray:
    """3-vector cross product (np.cross is ~40 us a call: too slow at 1200 Hz)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


class RigidBodyVehicle:
    """Rigid hexacopter on spring feet. See module docstring.

    Args:
        robot: :class:`foundation.params.RobotParams`.
        inertia_kg_m2: principal inertia (default: the FC's lumped-mass estimate).
        foot_depth_m: feet below the body origin (body z).
        foot_radius_m: feet distance from the body's vertical axis.
        yaw_rad: initial heading.
        contact_stiffness_n_m, contact_damping_n_s_m: per foot.
        friction: Coulomb cap on the viscous ground friction.

    Raises:
        ValueError: non-positive mass, inertia or stiffness.
    """

    def __init__(self, robot, inertia_kg_m2: tuple[float, float, float] | None = None,
                 foot_depth_m: float = 0.37, foot_radius_m: float = 0.33, yaw_rad: float = 0.0,
                 contact_stiffness_n_m: float = 6000.0, contact_damping_n_s_m: float = 250.0,
                 friction: float = 0.8, drag_n_s_m: float = 0.6):
        from mav_sim_stub.fc.control import estimate_inertia

        self.mass_kg = float(robot.body.mass_kg)
        self.inertia = np.array(inertia_kg_m2 if inertia_kg_m2 is not None else estimate_inertia(robot), dtype=float)
        if self.mass_kg <= 0 or np.any(self.inertia <= 0) or contact_stiffness_n_m <= 0:
            raise ValueError("mass, inertia and contact stiffness must be positive")
        rot = robot.rotors
        self.rotor_count = rot.count
        self._rotor_pos = np.array(rot.positions_m(), dtype=float)
        self._spin = np.array(rot.spin, dtype=float)
        self._max_thrust = float(rot.max_thrust_n)
        self._tau_motor = float(rot.motor_time_constant_s)
        self._k_yaw = float(rot.yaw_torque_per_thrust_m)
        self._feet = np.array([[foot_radius_m * math.cos(leg.mount_angle_rad),
                                foot_radius_m * math.sin(leg.mount_angle_rad), foot_depth_m]
                               for leg in robot.legs])
        self._k = contact_stiffness_n_m
        self._c = contact_damping_n_s_m
        self._mu = friction
        self._drag = drag_n_s_m
        # start at rest on the feet
        sag = self.mass_kg * GRAVITY_M_S2 / (len(self._feet) * self._k)
        self.pos = np.array([0.0, 0.0, -(foot_depth_m - sag)])
        self.vel = np.zeros(3)
        self.q = np.array([math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)])
        self.omega = np.zeros(3)
        self._throttle_cmd = np.zeros(self.rotor_count)
        self._thrust = np.zeros(self.rotor_count)
        self._legs = np.zeros((4, 3))
        self._grippers = np.zeros(4)
        self._time = 0.0
        self._contacts = (True,) * len(self._feet)
        self._specific_force = np.array([0.0, 0.0, -GRAVITY_M_S2])

    # ---- Vehicle protocol
    def set_motor_throttle(self, throttle: np.ndarray) -> None:
        """Raises ValueError for the wrong length or values outside 0..1 (nothing is clipped)."""
        t = np.asarray(throttle, dtype=float)
        if t.shape != (self.rotor_count,):
            raise ValueError(f"expected {self.rotor_count} throttles, got shape {t.shape}")
        if not np.all(np.isfinite(t)) or t.min() < 0.0 or t.max() > 1.0:
            raise ValueError(f"throttle outside 0..1: {t}")
        self._throttle_cmd = t.copy()

    def rotor_thrust_n(self) -> np.ndarray:
        return self._thrust.copy()

    def set_joint_targets(self, legs_rad: np.ndarray, grippers_rad: np.ndarray) -> None:
        self._legs = np.array(legs_rad, dtype=float).reshape(4, 3)
        self._grippers = np.array(grippers_rad, dtype=float).reshape(4)

    def joint_positions(self) -> tuple[np.ndarray, np.ndarray]:
        return self._legs.copy(), self._grippers.copy()

    def step(self, dt_s: float) -> None:
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        a = min(1.0, dt_s / self._tau_motor)
        self._thrust += (self._throttle_cmd * self._max_thrust - self._thrust) * a
        R = quat_to_rotmat(self.q)
        # rotor forces/torques in body frame
        f_body = np.array([0.0, 0.0, -float(self._thrust.sum())])
        tau = np.array([float(np.sum(-self._rotor_pos[:, 1] * self._thrust)),
                        float(np.sum(self._rotor_pos[:, 0] * self._thrust)),
                        float(np.sum(self._spin * self._k_yaw * self._thrust))])
        f_world = R @ f_body - self._drag * self.vel
        # feet
        contacts = []
        depth = self.pos[2] + self._feet @ R[2, :]          # world z of every foot (down +)
        for foot, pen in zip(self._feet, depth, strict=True):
            if pen > 0.0:
                v = self.vel + R @ _cross(self.omega, foot)
                fn = max(self._k * pen + self._c * v[2], 0.0)
                ft = -self._c * 2.0 * v[:2]
                nt = float(np.linalg.norm(ft))
                if nt > self._mu * fn:
                    ft *= self._mu * fn / max(nt, 1e-9)
                fw = np.array([ft[0], ft[1], -fn])
                f_world += fw
                tau += _cross(foot, R.T @ fw)
                contacts.append(True)
            else:
                contacts.append(False)
        self._contacts = tuple(contacts)
        acc = f_world / self.mass_kg + np.array([0.0, 0.0, GRAVITY_M_S2])
        self._specific_force = R.T @ (acc - np.array([0.0, 0.0, GRAVITY_M_S2]))
        J = self.inertia
        domega = (tau - _cross(self.omega, J * self.omega)) / J
        self.vel = self.vel + acc * dt_s
        self.pos = self.pos + self.vel * dt_s
        self.omega = self.omega + domega * dt_s
        dq = 0.5 * quat_multiply(self.q, np.array([0.0, *self.omega]))
        self.q = self.q + dq * dt_s
        self.q /= np.linalg.norm(self.q)
        self._time += dt_s

    def state(self) -> VehicleState:
        return VehicleState(time_s=self._time, position_ned_m=self.pos.copy(), velocity_ned_m_s=self.vel.copy(),
                            quaternion_wxyz=self.q.copy(), angular_velocity_frd_rad_s=self.omega.copy(),
                            specific_force_frd_m_s2=self._specific_force.copy(),
                            feet_in_contact=self._contacts, body_in_contact=False)
