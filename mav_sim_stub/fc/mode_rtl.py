"""RTL (ArduCopter ``mode_rtl.cpp``): climb to RTL_ALT above home (never descend to do so),
fly home at that altitude, loiter RTL_LOIT_TIME, land and disarm.

Phases: ``climb`` -> ``return`` -> ``loiter`` -> ``land`` (entered on the ground it is ``land``
at once, and stays landed).
"""

from __future__ import annotations

import numpy as np

from mav_sim_stub.fc.mode import FlightMode, Mode

CLIMB_DONE_M = 0.3          # the climb is done this close to the return altitude


class ModeRTL(FlightMode):
    number = Mode.RTL
    requires_position = True
    guided_flag = True

    def __init__(self, fc):
        super().__init__(fc)
        self.phase = ""
        self.timer_s = 0.0
        self.climb_z_ned_m: float | None = None

    def enter(self):
        self.phase = "land" if self.fc.land_complete else "climb"
        self.timer_s = 0.0

    def is_landing(self) -> bool:
        return self.phase == "land"

    def on_land_complete(self) -> None:
        if self.phase == "land" and self.fc.armed:
            self.fc.disarm("Land complete")

    def run(self, est, dt_s):
        fc = self.fc
        p = fc.params
        rtl_z = fc.home_ned[2] - p["RTL_ALT"] / 100.0
        if self.phase == "climb":
            target = fc.hold_pos.copy()
            target[2] = min(rtl_z, est.position_ned_m[2])   # never descend to climb
            self.climb_z_ned_m = target[2]
            if abs(est.position_ned_m[2] - target[2]) < CLIMB_DONE_M:
                self.phase = "return"
            return self.position_setpoint(target, dt_s)
        if self.phase == "return":
            z = rtl_z if self.climb_z_ned_m is None else self.climb_z_ned_m
            target = np.array([fc.home_ned[0], fc.home_ned[1], z])
            if np.linalg.norm(est.position_ned_m[:2] - target[:2]) < p["WPNAV_RADIUS"] / 100.0 \
                    and np.linalg.norm(fc.pos_control.pos[:2] - target[:2]) < 0.01:
                self.phase = "loiter"
                self.timer_s = 0.0
            return self.position_setpoint(target, dt_s)
        if self.phase == "loiter":
            self.timer_s += dt_s
            if self.timer_s * 1000.0 >= p["RTL_LOIT_TIME"]:
                self.phase = "land"
            return self.position_setpoint(fc.pos_control.pos, dt_s)
        return self.land_run(est, dt_s, fc.home_ned)
