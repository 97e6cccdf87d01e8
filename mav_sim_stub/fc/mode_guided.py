"""GUIDED and GUIDED_NOGPS (ArduCopter ``mode_guided.cpp``, ``mode_guided_nogps.cpp``): fly
the targets an off-board sender streams, and the guided takeoff.

A target (:class:`GuidedTarget`) comes from SET_POSITION_TARGET_* (position, velocity,
position + velocity, acceleration), SET_ATTITUDE_TARGET (attitude with a climb rate or, with
GUID_OPTIONS bit 3, a direct thrust), DO_REPOSITION (position) or a stop (a NaN target).
Position and velocity targets fly through the position controller (:mod:`.pos_control`: a
position as ArduCopter's input_pos_xyz, a velocity as its guided velocity control, shaped within
the acceleration and jerk limits); a stop (a NaN in a target) brakes the same way. Velocity,
acceleration and attitude targets lapse after GUID_TIMEOUT: the vehicle then stops (braking to
zero velocity, or level holding altitude). Without a target GUIDED holds where it entered
and GUIDED_NOGPS holds level at its altitude. On the ground only an attitude target that asks
for thrust (rotor-assisted walking) or a climb spins the rotors up; the landed state stays the
land detector's.

The takeoff (NAV_TAKEOFF: armed, landed, in GUIDED, the target above the vehicle) climbs
straight up; a retry of the takeoff in progress is accepted as a no-op.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from foundation.quat import euler_frd, euler_to_quat
from mav_sim_stub.fc.control import Setpoint
from mav_sim_stub.fc.errors import CommandError
from mav_sim_stub.fc.mode import FlightMode, Mode

TAKEOFF_DONE_M = 0.3        # the takeoff hands over to the hold this close to its altitude
TAKEOFF_MIN_CLIMB_M = 0.1   # a takeoff target must be at least this far above the vehicle
ZERO_VELOCITY = (0.0, 0.0, 0.0)


@dataclass
class GuidedTarget:
    """One guided target. ``kind``: "pos", "vel", "posvel", "accel", "att" or "stop"; NED
    metres, m/s, m/s^2, radians; ``q`` a body->NED wxyz quaternion, ``thrust`` 0..1 (direct
    thrust) or ``climb_rate_m_s`` (up-positive); ``time_s`` when it arrived (FC time)."""

    kind: str
    pos: np.ndarray | None = None
    vel: np.ndarray | None = None
    accel: np.ndarray | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float = 0.0
    q: np.ndarray | None = None
    thrust: float | None = None
    climb_rate_m_s: float | None = None
    body_rates: np.ndarray | None = None
    time_s: float = 0.0


class ModeGuided(FlightMode):
    number = Mode.GUIDED
    requires_position = True
    arming_allowed = True
    guided_flag = True

    def __init__(self, fc):
        super().__init__(fc)
        self.target: GuidedTarget | None = None
        self._pc_live = True      # the position controller's target followed the last loop

    def enter(self):
        self.target = None
        self._pc_live = True      # set_mode has just started it where the vehicle is

    # -- targets
    def set_target(self, target: GuidedTarget) -> None:
        """Take a new target (stamped now); a position target also becomes the hold."""
        fc = self.fc
        target.time_s = fc.time_s
        if target.kind == "pos":
            fc.hold_pos = target.pos.copy()
            if target.yaw_rad is not None:
                fc.hold_yaw = target.yaw_rad
        elif target.kind in ("vel", "accel", "stop", "posvel"):
            fc.hold_pos = fc.est.position_ned_m.copy()
            if target.yaw_rad is not None:
                fc.hold_yaw = target.yaw_rad
        self.target = target

    def clear_target(self) -> None:
        """Forget the target (a zero-climb attitude target on the ground)."""
        self.target = None

    # -- takeoff
    def user_takeoff(self, alt_m: float) -> None:
        """NAV_TAKEOFF to ``alt_m`` above home. Raises CommandError(FAILED) with the reason."""
        fc = self.fc
        if not fc.armed:
            raise CommandError(mavlink.MAV_RESULT_FAILED, "Takeoff: not armed")
        target_z = fc.home_ned[2] - alt_m
        if fc.takeoff_z is not None and abs(fc.takeoff_z - target_z) < 1e-3:
            return   # a retry of the takeoff in progress
        if not fc.land_complete:
            raise CommandError(mavlink.MAV_RESULT_FAILED, "Takeoff: already flying")
        if target_z >= fc.est.position_ned_m[2] - TAKEOFF_MIN_CLIMB_M:
            raise CommandError(mavlink.MAV_RESULT_FAILED, "Takeoff: target altitude below vehicle")
        self.start_takeoff(target_z)

    def start_takeoff(self, target_z_ned_m: float) -> None:
        self.target = None
        super().start_takeoff(target_z_ned_m)

    # -- run
    def _no_target(self, dt_s: float) -> Setpoint:
        return self._pos(self.fc.hold_pos, dt_s)

    def _pc(self):
        """The position controller, started where the vehicle is if the last loop flew
        without it (attitude, acceleration or position+velocity targets)."""
        fc = self.fc
        if not self._pc_live:
            fc.pos_control.reset(fc.est.position_ned_m, fc.est.velocity_ned_m_s)
            self._pc_live = True
        return fc.pos_control

    def _pos(self, target_ned_m, dt_s: float, yaw_rad: float | None = None) -> Setpoint:
        self._pc()
        return self.position_setpoint(target_ned_m, dt_s, yaw_rad)

    def _vel(self, velocity_ned_m_s, dt_s: float, yaw_rad: float | None, yaw_rate_rad_s: float = 0.0) -> Setpoint:
        """Fly a velocity through the position controller (ArduCopter's guided velocity control:
        the target's velocity shaped to it, jerk- and acceleration-limited; zero brakes)."""
        pc = self._pc()
        pos, vel, accel = pc.input_vel(velocity_ned_m_s, dt_s)
        return Setpoint(position_ned_m=pos, velocity_ned_m_s=vel, accel_ned_m_s2=accel, jerk_ned_m_s3=pc.jerk,
                        yaw_rad=yaw_rad, yaw_rate_rad_s=yaw_rate_rad_s)

    def run(self, est, dt_s):
        fc = self.fc
        g = self.target
        if fc.takeoff_z is not None:
            target = np.array([fc.hold_pos[0], fc.hold_pos[1], fc.takeoff_z])
            if abs(est.position_ned_m[2] - fc.takeoff_z) < TAKEOFF_DONE_M and abs(fc.pos_control.pos[2] - fc.takeoff_z) < 0.01:
                fc.takeoff_z = None
                fc.hold_pos = target
            return self._pos(target, dt_s)
        timeout = fc.params["GUID_TIMEOUT"]
        if fc.land_complete:
            # on the ground only an attitude target with thrust (rotor-assisted walking, GUID_OPTIONS
            # bit 3) or a climb demand spins the rotors up; the landed state stays the detector's
            live = g is not None and g.kind == "att" and fc.time_s - g.time_s <= timeout
            if not (live and ((g.thrust or 0.0) > 0.0 or (g.climb_rate_m_s or 0.0) > 0.0)):
                return None
        if g is None:
            return self._no_target(dt_s)
        if g.kind in ("vel", "accel", "att") and fc.time_s - g.time_s > timeout:
            # lapsed: stop (velocity 0 / level attitude holding altitude)
            if g.kind == "att":
                self._pc_live = False
                return Setpoint(attitude_wxyz=euler_to_quat(0.0, 0.0, euler_frd(g.q)[2]), climb_rate_m_s=0.0)
            return self._vel(ZERO_VELOCITY, dt_s, fc.hold_yaw)
        if g.kind == "stop":
            return self._vel(ZERO_VELOCITY, dt_s, fc.hold_yaw)
        if g.kind == "pos":
            return self._pos(g.pos, dt_s, g.yaw_rad)
        if g.kind == "vel":
            return self._vel(g.vel, dt_s, g.yaw_rad, g.yaw_rate_rad_s)
        self._pc_live = False
        if g.kind == "posvel":
            return Setpoint(position_ned_m=g.pos, velocity_ned_m_s=g.vel, yaw_rad=g.yaw_rad,
                            yaw_rate_rad_s=g.yaw_rate_rad_s)
        if g.kind == "accel":
            return Setpoint(velocity_ned_m_s=est.velocity_ned_m_s.copy(), accel_ned_m_s2=g.accel,
                            yaw_rad=g.yaw_rad, yaw_rate_rad_s=g.yaw_rate_rad_s)
        if g.kind == "att":
            if fc.land_complete and g.thrust is None:
                fc.set_land_complete(False)          # a climb demand from the ground: take off
            return Setpoint(attitude_wxyz=g.q, thrust_fraction=g.thrust, climb_rate_m_s=g.climb_rate_m_s,
                            yaw_rate_rad_s=0.0)
        return None


class ModeGuidedNoGPS(ModeGuided):
    """GUIDED_NOGPS: the attitude targets of GUIDED without a position estimate; without a
    target it holds level at its altitude."""

    number = Mode.GUIDED_NOGPS
    requires_position = False

    def _no_target(self, dt_s: float) -> Setpoint:
        return Setpoint(attitude_wxyz=euler_to_quat(0.0, 0.0, self.fc.hold_yaw), climb_rate_m_s=0.0)
