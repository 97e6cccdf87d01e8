"""Arming and disarming (ArduCopter's ``AP_Arming_Copter``, ``motors.cpp``).

Prearm checks (ARMING_CHECK 0 skips them all), each failure a "PreArm: ..." STATUSTEXT: a
position source (a 3D GPS fix, or fresh ExternalNav when EK3_SRC1_POSXY is 6), the battery
above BATT_ARM_VOLT and not in failsafe, the vehicle within ANGLE_MAX of level. Then the mode
must allow arming (AUTO only with AUTO_OPTIONS bit 0) and a position mode needs a position
estimate. ``forced`` (param2 21196) skips all of these. Arming sets home to where the vehicle
stands (as ArduPilot does) and holds there. Disarming in the air is refused unless forced;
DISARM_DELAY s idle on the ground disarms by itself.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from foundation.quat import euler_frd
from mav_sim_stub.fc.errors import CommandError

if TYPE_CHECKING:
    from mav_sim_stub.fc.firmware import FlightController


class Arming:
    """Arming state changes of one firmware (the firmware keeps ``armed``)."""

    def __init__(self, fc: FlightController):
        self.fc = fc
        self.idle_s = 0.0           # landed and idle while armed (DISARM_DELAY)

    def prearm_failures(self) -> list[str]:
        """Reasons arming would be refused now ("PreArm: ..."), empty if none."""
        fc = self.fc
        p = fc.params
        if p.int("ARMING_CHECK") == 0:
            return []
        out = []
        if fc.uses_extnav:
            if not fc.extnav_fresh():
                out.append("PreArm: ExtNav position not received")
        elif fc.sensors.gps_fix_type < 3:
            out.append("PreArm: GPS 1: Bad fix")
        r = fc.battery.reading()
        if p["BATT_ARM_VOLT"] > 0 and r.voltage_v < p["BATT_ARM_VOLT"]:
            out.append("PreArm: Battery 1 below minimum arming voltage")
        if fc.failsafe_batt:
            out.append("PreArm: Battery failsafe")
        roll, pitch, _ = euler_frd(fc.est.quaternion_wxyz)
        if max(abs(roll), abs(pitch)) > math.radians(p["ANGLE_MAX"] / 100.0):
            out.append("PreArm: Leaning")
        return out

    def arm(self, forced: bool = False) -> None:
        """Raises CommandError(DENIED) with the failed check as its reason."""
        fc = self.fc
        if fc.armed:
            return
        if not forced:
            fails = self.prearm_failures()
            if fails:
                for f in fails:
                    fc.statustext(mavlink.MAV_SEVERITY_CRITICAL, f)
                raise CommandError(mavlink.MAV_RESULT_DENIED, fails[0])
            if not fc.flightmode.allows_arming():
                raise CommandError(mavlink.MAV_RESULT_DENIED, "Arm: Mode not armable")
            if fc.flightmode.requires_position and not fc.position_ok():
                raise CommandError(mavlink.MAV_RESULT_DENIED, "Arm: Need position estimate")
        fc.armed = True
        fc.controller.reset()
        self.idle_s = 0.0
        # ArduPilot sets home at arming
        fc.home_ned = fc.est.position_ned_m.copy()
        fc.hold_pos = fc.est.position_ned_m.copy()
        fc.hold_yaw = fc.yaw_rad
        fc.statustext(mavlink.MAV_SEVERITY_INFO, "Arming motors")

    def disarm(self, why: str = "", forced: bool = False) -> None:
        """Raises CommandError(DENIED) when flying and not forced."""
        fc = self.fc
        if not fc.armed:
            return
        if not fc.land_complete and not forced:
            raise CommandError(mavlink.MAV_RESULT_DENIED, "Disarm: vehicle is flying")
        fc.armed = False
        fc.takeoff_z = None
        fc.statustext(mavlink.MAV_SEVERITY_INFO, f"Disarming motors{': ' + why if why else ''}")

    def idle_on_ground(self, dt_s: float) -> None:
        """Armed, landed and idle for another ``dt_s``: disarm after DISARM_DELAY s (0: never)."""
        self.idle_s += dt_s
        delay = self.fc.params.int("DISARM_DELAY")
        if delay and self.idle_s >= delay:
            self.fc.disarm("auto disarm (landed)")
