"""ALT_HOLD (ArduCopter ``mode_althold.cpp``): the sticks lean the vehicle, the throttle stick
is a climb rate (centre holds the altitude, full deflection PILOT_SPEED_UP), the heading is held.

:func:`pilot_climb_m_s` and :meth:`ModeAltHold.leave_ground` are shared with LOITER, whose
throttle stick works the same way.
"""

from __future__ import annotations

import numpy as np

from foundation.quat import euler_to_quat
from mav_sim_stub.fc.control import Setpoint
from mav_sim_stub.fc.mode import FlightMode, Mode
from mav_sim_stub.fc.mode_stabilize import pilot_lean_rad

THROTTLE_DEADZONE = 0.05        # of the stick's 0..1 travel around the centre


def pilot_climb_m_s(fc, pilot) -> float:
    """Up-positive climb demand from the throttle stick (0 in the dead zone or without input)."""
    if pilot is None or abs(pilot[2] - 0.5) < THROTTLE_DEADZONE:
        return 0.0
    return (pilot[2] - 0.5) * 2.0 * fc.params["PILOT_SPEED_UP"] / 100.0


class ModeAltHold(FlightMode):
    number = Mode.ALT_HOLD
    arming_allowed = True

    def leave_ground(self, est, climb_m_s: float) -> bool:
        """On the ground: False while the stick asks for no climb (stay idle); a climb demand
        clears the landed state and holds here. In the air: True."""
        fc = self.fc
        if not fc.land_complete:
            return True
        if climb_m_s <= 0.0:
            return False
        fc.set_land_complete(False)
        fc.pos_control.reset(est.position_ned_m)
        fc.hold_pos = est.position_ned_m.copy()
        return True

    def run(self, est, dt_s):
        fc = self.fc
        pilot = fc.pilot_input()
        climb = pilot_climb_m_s(fc, pilot)
        if not self.leave_ground(est, climb):
            return None
        roll, pitch = pilot_lean_rad(fc, pilot)
        att = euler_to_quat(roll, pitch, fc.hold_yaw)
        if climb == 0.0:
            return Setpoint(attitude_wxyz=att, position_ned_m=np.array([0.0, 0.0, fc.hold_pos[2]]))
        fc.hold_pos[2] = est.position_ned_m[2]
        return Setpoint(attitude_wxyz=att, climb_rate_m_s=climb)
