"""BRAKE (ArduCopter ``mode_brake.cpp``): stop as hard as the limits allow and hold where the
vehicle stopped. The hold target is the stopping point: where a constant deceleration of
BRAKE_DECEL_M_S2 from the velocity at entry brings the vehicle to rest."""

from __future__ import annotations

import numpy as np

from mav_sim_stub.fc.control import Setpoint
from mav_sim_stub.fc.mode import FlightMode, Mode

BRAKE_DECEL_M_S2 = 3.0


class ModeBrake(FlightMode):
    number = Mode.BRAKE
    requires_position = True
    arming_allowed = True

    def enter(self):
        fc = self.fc
        v = fc.est.velocity_ned_m_s.copy()
        v[2] = 0.0
        fc.hold_pos = fc.est.position_ned_m.copy() + v * np.linalg.norm(v) / (2 * BRAKE_DECEL_M_S2)

    def run(self, est, dt_s):
        fc = self.fc
        if fc.land_complete:
            return None
        return Setpoint(position_ned_m=fc.hold_pos, velocity_ned_m_s=np.zeros(3), yaw_rad=fc.hold_yaw)
