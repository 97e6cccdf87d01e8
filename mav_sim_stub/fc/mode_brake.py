"""BRAKE (ArduCopter ``mode_brake.cpp``): stop as hard as the limits allow and hold where the
vehicle stopped. As ArduCopter's, the position controller's target starts at the vehicle's
position and velocity and its velocity is shaped to zero (input_vel_accel_xy) at
:data:`BRAKE_DECEL_M_S2` (ArduCopter asks BRAKE_MODE_DECEL_RATE, 7.5 m/s^2, of the position
controller; the stub's cascade leans no more than ANGLE_MAX, 30 deg = 5.7 m/s^2, so it asks what
it can follow) within the jerk limit; it then holds where the target came to rest.
"""

from __future__ import annotations

from mav_sim_stub.fc.control import Setpoint
from mav_sim_stub.fc.mode import FlightMode, Mode

BRAKE_DECEL_M_S2 = 3.0
ZERO_VELOCITY = (0.0, 0.0, 0.0)


class ModeBrake(FlightMode):
    number = Mode.BRAKE
    requires_position = True
    arming_allowed = True

    def run(self, est, dt_s):
        fc = self.fc
        if fc.land_complete:
            return None
        pc = fc.pos_control
        pos, vel, accel = pc.input_vel(ZERO_VELOCITY, dt_s, accel_xy_m_s2=BRAKE_DECEL_M_S2)
        fc.hold_pos = pos
        return Setpoint(position_ned_m=pos, velocity_ned_m_s=vel, accel_ned_m_s2=accel, jerk_ned_m_s3=pc.jerk,
                        yaw_rad=fc.hold_yaw)
