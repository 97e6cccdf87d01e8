"""LOITER (ArduCopter ``mode_loiter.cpp``): hold position and heading; the sticks fly a
horizontal velocity (full deflection WPNAV_SPEED) and the throttle stick a climb rate; the hold
moves with the vehicle while they do, to its stopping point (ArduCopter's loiter target starts at
the stopping point too)."""

from __future__ import annotations

import numpy as np

from mav_sim_stub.fc.control import Setpoint
from mav_sim_stub.fc.mode import Mode
from mav_sim_stub.fc.mode_althold import ModeAltHold, pilot_climb_m_s

STICK_DEADZONE = 0.05           # m/s of the stick's horizontal speed demand


class ModeLoiter(ModeAltHold):
    number = Mode.LOITER
    requires_position = True
    arming_allowed = True

    def run(self, est, dt_s):
        fc = self.fc
        pilot = fc.pilot_input()
        climb = pilot_climb_m_s(fc, pilot)
        if not self.leave_ground(est, climb):
            return None
        if pilot is not None:
            vxy = np.array([pilot[0], pilot[1]]) * fc.params["WPNAV_SPEED"] / 100.0
            if np.linalg.norm(vxy) > STICK_DEADZONE or climb != 0.0:
                # released, the sticks leave the vehicle braking to its stopping point
                fc.hold_pos = fc.pos_control.stopping_point(est.position_ned_m, est.velocity_ned_m_s)
                fc.pos_control.reset(est.position_ned_m, est.velocity_ned_m_s)
                return Setpoint(velocity_ned_m_s=np.array([vxy[0], vxy[1], -climb]), yaw_rad=fc.hold_yaw)
        return self.position_setpoint(fc.hold_pos, dt_s)
