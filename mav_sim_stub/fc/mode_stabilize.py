"""STABILIZE (ArduCopter ``mode_stabilize.cpp``): the pilot's sticks are lean angles and the
throttle is the collective thrust; the heading is held.

Pilot input is MANUAL_CONTROL (x pitch, y roll, z throttle 0..1); sticks centred (no input for
a second) is level at zero throttle. On the ground the rotors spin up only once the throttle
is above 5 %, which also clears the landed state, as ArduCopter's throttle-up takeoff does.
"""

from __future__ import annotations

import math

from foundation.quat import euler_to_quat
from mav_sim_stub.fc.control import Setpoint
from mav_sim_stub.fc.mode import FlightMode, Mode


def pilot_lean_rad(fc, pilot) -> tuple[float, float]:
    """(roll_rad, pitch_rad) from the sticks, scaled to ANGLE_MAX; level without input."""
    if pilot is None:
        return 0.0, 0.0
    angle_max = math.radians(fc.params["ANGLE_MAX"] / 100.0)
    return pilot[1] * angle_max, -pilot[0] * angle_max


class ModeStabilize(FlightMode):
    number = Mode.STABILIZE
    arming_allowed = True

    def run(self, est, dt_s):
        fc = self.fc
        pilot = fc.pilot_input()
        thr = 0.0 if pilot is None else pilot[2]
        if fc.land_complete and thr < 0.05:
            return None
        if fc.land_complete:
            fc.set_land_complete(False)
        roll, pitch = pilot_lean_rad(fc, pilot)
        return Setpoint(attitude_wxyz=euler_to_quat(roll, pitch, fc.hold_yaw), thrust_fraction=thr)
