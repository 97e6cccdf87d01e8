"""AUTO (ArduCopter ``mode_auto.cpp``): fly the uploaded mission item by item.

Seq 0 is home and is not flown. Items: NAV_TAKEOFF (climb to z above home, or from the air to
no lower than now), NAV_WAYPOINT (reach within max(param2, WPNAV_RADIUS), hold param1 s),
NAV_LAND (at its lat/lon, or where it stops when both are 0, as LAND; disarms on landing), NAV_RETURN_TO_LAUNCH
(switches to RTL), DO_CHANGE_SPEED (param2 m/s horizontal). Each item done is announced with
MISSION_ITEM_REACHED and MISSION_CURRENT; after the last one the vehicle holds (ArduCopter
loiters at the last waypoint). Entering AUTO needs a mission, and armed on the ground it needs
a NAV_TAKEOFF as the current item ("Auto: Missing Takeoff Cmd"); arming in AUTO needs
AUTO_OPTIONS bit 0.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mav_sim_stub.fc.errors import CommandError
from mav_sim_stub.fc.mode import FlightMode, Mode

ALT_REACHED_M = 0.3         # a takeoff item is done this close to its altitude
MAX_SPEED_XY_M_S = 20.0     # DO_CHANGE_SPEED's ceiling


class ModeAuto(FlightMode):
    number = Mode.AUTO
    requires_position = True
    guided_flag = True

    def __init__(self, fc):
        super().__init__(fc)
        self.seq = 0
        self.phase = ""
        self.timer_s = 0.0
        self.target_ned_m: np.ndarray | None = None
        self.takeoff_z_ned_m = 0.0

    def check_enter(self):
        m = self.fc.mission
        if len(m.items) < 2:
            raise CommandError(mavlink.MAV_RESULT_DENIED, "Mode change to AUTO failed: no mission")
        if self.fc.armed and self.fc.land_complete and m.items[m.current_seq].command != mavlink.MAV_CMD_NAV_TAKEOFF:
            raise CommandError(mavlink.MAV_RESULT_DENIED, "Auto: Missing Takeoff Cmd")

    def enter(self):
        self.restart(max(self.fc.mission.current_seq, 1))

    def restart(self, seq: int) -> None:
        """Fly from item ``seq`` (a new mission, MISSION_SET_CURRENT, MISSION_START)."""
        self.seq = seq
        self.phase = ""

    def allows_arming(self) -> bool:
        return bool(self.fc.params.int("AUTO_OPTIONS") & 1)

    @property
    def complete(self) -> bool:
        return self.seq >= len(self.fc.mission.items)

    def is_taking_off(self) -> bool:
        items = self.fc.mission.items
        return self.seq < len(items) and items[self.seq].command == mavlink.MAV_CMD_NAV_TAKEOFF

    def is_landing(self) -> bool:
        return self.phase == "land"

    def on_land_complete(self) -> None:
        fc = self.fc
        if self.phase != "land":
            return
        fc.queue(fc.mav.mission_item_reached_encode(self.seq))
        self.seq += 1
        self.phase = "landed"
        if fc.armed:
            fc.disarm("Land complete")

    def run(self, est, dt_s):
        fc = self.fc
        items = fc.mission.items
        if self.seq >= len(items):
            # mission over: hold (ArduPilot loiters at the last waypoint)
            if fc.land_complete:
                return None
            return self.position_setpoint(fc.hold_pos, dt_s)
        item = items[self.seq]
        cmd = item.command
        if self.phase == "":
            self.phase = "start"
            fc.mission.current_seq = self.seq
            fc.queue(fc.telemetry.mission_current())
            self.timer_s = 0.0
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(item, est, dt_s)
        if cmd == mavlink.MAV_CMD_NAV_WAYPOINT:
            return self._waypoint(item, est, dt_s)
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            if self.phase == "start":
                if item.x != 0 or item.y != 0:
                    n, e, _ = self._item_ned(item)
                    self.target_ned_m = np.array([n, e, est.position_ned_m[2]])
                else:
                    self.target_ned_m = None        # here: brake and land where it stops, as LAND
                self.phase = "land"
            if fc.land_complete:
                return None
            return self.land_run(est, dt_s, self.target_ned_m)
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            fc.set_mode(Mode.RTL)
            return fc.flightmode.run(est, dt_s)
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if item.param2 > 0:
                fc.pos_control.speed_xy_m_s = min(item.param2, MAX_SPEED_XY_M_S)
            return self._next(dt_s)
        return self._next(dt_s)

    def _takeoff(self, item, est, dt_s):
        fc = self.fc
        if self.phase == "start":
            target_z = fc.home_ned[2] - item.z
            if fc.land_complete:
                self.start_takeoff(target_z)
                self.takeoff_z_ned_m = target_z
            else:
                self.takeoff_z_ned_m = min(target_z, est.position_ned_m[2])
            self.phase = "run"
        target = np.array([fc.hold_pos[0], fc.hold_pos[1], self.takeoff_z_ned_m])
        fc.takeoff_z = None
        if abs(est.position_ned_m[2] - target[2]) < ALT_REACHED_M and abs(fc.pos_control.pos[2] - target[2]) < 0.01:
            fc.hold_pos = target
            return self._next(dt_s)
        return self.position_setpoint(target, dt_s)

    def _waypoint(self, item, est, dt_s):
        fc = self.fc
        if self.phase == "start":
            self.target_ned_m = np.array(self._item_ned(item))
            self.phase = "run"
        target = self.target_ned_m
        wp_radius = fc.params["WPNAV_RADIUS"] / 100.0
        radius = max(item.param2, wp_radius) if item.param2 > 0 else wp_radius
        if self.phase == "run" and np.linalg.norm(est.position_ned_m - target) < radius \
                and np.linalg.norm(fc.pos_control.pos - target) < 0.01:
            self.phase = "hold"
            self.timer_s = 0.0
        if self.phase == "hold":
            self.timer_s += dt_s
            if self.timer_s >= item.param1:
                fc.hold_pos = target.copy()
                return self._next(dt_s)
        return self.position_setpoint(target, dt_s)

    def _next(self, dt_s):
        fc = self.fc
        fc.queue(fc.mav.mission_item_reached_encode(self.seq))
        self.seq += 1
        self.phase = ""
        if self.seq < len(fc.mission.items):
            fc.mission.current_seq = self.seq
        return self.position_setpoint(fc.hold_pos, dt_s)

    def _item_ned(self, item) -> tuple[float, float, float]:
        fc = self.fc
        lat, lon = item.x / 1e7, item.y / 1e7
        if item.frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            alt_amsl = item.z
        else:
            home_alt = fc.origin.alt_amsl_m - fc.home_ned[2]
            alt_amsl = home_alt + item.z
        return fc.origin.to_ned(lat, lon, alt_amsl)
