"""COMMAND_LONG / COMMAND_INT handling (ArduCopter ``GCS_Mavlink.cpp`` handle_command_*).

Every command gets one COMMAND_ACK (to its sender) with ACCEPTED or the refusal's MAV_RESULT;
a refusal also gets a STATUSTEXT saying why (prearm reasons are sent by the arming checks). A
NaN or infinity where a whole number belongs is DENIED. A COMMAND_LONG retry (confirmation > 0,
same sender and parameters, within :data:`RETRY_WINDOW_S`) is answered with the first result
instead of being acted on twice, as MAVSDK resends a command whose ack it did not see.

Commands: COMPONENT_ARM_DISARM (param2 21196 forces), DO_SET_MODE (custom mode), NAV_TAKEOFF
(GUIDED only), NAV_LAND, NAV_RETURN_TO_LAUNCH, DO_REPOSITION (global frames; switches to
GUIDED; param1 ground speed), DO_CHANGE_SPEED, MISSION_START, DO_SET_MISSION_CURRENT,
REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES, SET_MESSAGE_INTERVAL, DO_SET_HOME; any other
is UNSUPPORTED.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from foundation.ardupilot import FORCE_ARM_MAGIC
from mav_sim_stub.fc.errors import CommandError
from mav_sim_stub.fc.mode import Mode
from mav_sim_stub.fc.mode_guided import GuidedTarget

if TYPE_CHECKING:
    from mav_sim_stub.fc.firmware import FlightController

RETRY_WINDOW_S = 3.0
MAX_SPEED_XY_M_S = 20.0         # DO_CHANGE_SPEED / DO_REPOSITION ground speed ceiling
MAX_CLIMB_M_S = 10.0
MAX_DESCENT_M_S = 5.0
GLOBAL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
RELATIVE_FRAMES = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


class CommandHandler:
    """The commands of one firmware, with the retry cache."""

    def __init__(self, fc: FlightController):
        self.fc = fc
        self._retry_cache: dict = {}

    def handle(self, msg, is_int: bool) -> list:
        """One COMMAND_LONG (``is_int`` False) or COMMAND_INT: [ack] + any reply messages."""
        fc = self.fc
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        params = (msg.param1, msg.param2, msg.param3, msg.param4,
                  msg.x if is_int else msg.param5, msg.y if is_int else msg.param6,
                  msg.z if is_int else msg.param7)
        key = (src, msg.command, is_int, getattr(msg, "frame", None), tuple(
            "nan" if isinstance(v, float) and math.isnan(v) else v for v in params))
        now = fc.time_s
        self._retry_cache = {k: v for k, v in self._retry_cache.items() if now - v[1] < RETRY_WINDOW_S}
        if not is_int and msg.confirmation > 0 and key in self._retry_cache:
            result = self._retry_cache[key][0]
            return [fc.mav.command_ack_encode(msg.command, result, 0, 0, src[0], src[1])]
        try:
            extra = self._do_command(msg.command, params, msg, is_int)
            result = mavlink.MAV_RESULT_ACCEPTED
        except CommandError as exc:
            result = exc.result
            if not exc.reason.startswith("PreArm"):     # prearm reasons were sent by arm()
                fc.statustext(mavlink.MAV_SEVERITY_WARNING, exc.reason)
            extra = []
        except (ValueError, OverflowError):              # NaN/inf where a whole number belongs
            result = mavlink.MAV_RESULT_DENIED
            fc.statustext(mavlink.MAV_SEVERITY_WARNING, f"Command {msg.command}: bad parameter")
            extra = []
        self._retry_cache[key] = (result, now)
        ack = fc.mav.command_ack_encode(msg.command, result, 0, 0, src[0], src[1])
        return [ack] + (extra or [])

    def _do_command(self, cmd: int, prm: tuple, msg, is_int: bool) -> list:
        fc = self.fc
        m = mavlink
        p1, p2, p3, p4, x, y, z = prm
        if cmd == m.MAV_CMD_COMPONENT_ARM_DISARM:
            forced = abs(p2 - FORCE_ARM_MAGIC) < 0.5
            if p1 == 1.0:
                fc.arm(forced)
            elif p1 == 0.0:
                fc.disarm("commanded", forced)
            else:
                raise CommandError(m.MAV_RESULT_DENIED, f"Arm: param1 must be 0 or 1, got {p1:g}")
            return []
        if cmd == m.MAV_CMD_DO_SET_MODE:
            if not int(p1) & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                raise CommandError(m.MAV_RESULT_DENIED, "Mode: base mode needs CUSTOM_MODE_ENABLED")
            fc.set_mode(int(p2))
            return []
        if cmd == m.MAV_CMD_NAV_TAKEOFF:
            fc.takeoff(float(z))
            return []
        if cmd == m.MAV_CMD_NAV_LAND:
            fc.set_mode(Mode.LAND)
            return []
        if cmd == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            fc.set_mode(Mode.RTL)
            return []
        if cmd == m.MAV_CMD_DO_REPOSITION:
            self._reposition(prm, msg, is_int)
            return []
        if cmd == m.MAV_CMD_DO_CHANGE_SPEED:
            if not (p2 > 0 and math.isfinite(p2)):
                raise CommandError(m.MAV_RESULT_DENIED, f"Change speed: {p2:g} m/s is not a speed")
            if int(p1) in (0, 1):
                fc.pos_control.speed_xy_m_s = min(p2, MAX_SPEED_XY_M_S)
            elif int(p1) == 2:
                fc.pos_control.climb_m_s = min(p2, MAX_CLIMB_M_S)
            elif int(p1) == 3:
                fc.pos_control.descent_m_s = min(p2, MAX_DESCENT_M_S)
            else:
                raise CommandError(m.MAV_RESULT_DENIED, f"Change speed: unknown speed type {p1:g}")
            return []
        if cmd == m.MAV_CMD_MISSION_START:
            if len(fc.mission.items) < 2:
                raise CommandError(m.MAV_RESULT_FAILED, "Mission start: no mission")
            if fc.mode != Mode.AUTO:
                fc.set_mode(Mode.AUTO)
            first = int(p1)
            if first > 0:
                fc.mission.set_current(first)
            fc.modes[Mode.AUTO].restart(max(fc.mission.current_seq, 1))
            return []
        if cmd == m.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not fc.mission.set_current(int(p1)):
                raise CommandError(m.MAV_RESULT_DENIED, f"Mission: no item {int(p1)}")
            if fc.mode == Mode.AUTO:
                fc.modes[Mode.AUTO].restart(fc.mission.current_seq)
            return [fc.telemetry.mission_current()]
        if cmd == m.MAV_CMD_REQUEST_MESSAGE:
            return fc.telemetry.request_message(int(p1))
        if cmd == m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return [fc.telemetry.autopilot_version()]
        if cmd == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            fc.telemetry.set_interval(int(p1), p2)
            return []
        if cmd == m.MAV_CMD_DO_SET_HOME:
            if p1 == 1.0:
                fc.home_ned = fc.est.position_ned_m.copy()
            else:
                lat, lon = (x / 1e7, y / 1e7) if is_int else (x, y)
                fc.home_ned = np.array(self._to_ned_checked(lat, lon, z))
            fc.queue(fc.telemetry.home_position())
            return []
        raise CommandError(m.MAV_RESULT_UNSUPPORTED, f"Unsupported command {cmd}")

    def _to_ned_checked(self, lat, lon, alt):
        try:
            return self.fc.origin.to_ned(lat, lon, alt)
        except ValueError as exc:
            raise CommandError(mavlink.MAV_RESULT_DENIED, f"Bad location: {exc}") from None

    def _reposition(self, prm, msg, is_int):
        """DO_REPOSITION: fly to a global position in GUIDED (entered if need be); NaN
        altitude keeps the current one, lat/lon 0 (INT) or NaN (LONG) the current position;
        param1 > 0 sets the ground speed, param4 the heading (deg, NaN keeps it)."""
        fc = self.fc
        m = mavlink
        p1, p2, p3, p4, x, y, z = prm
        if not fc.armed or fc.land_complete:
            raise CommandError(m.MAV_RESULT_DENIED, "Reposition: not flying")
        frame = msg.frame if is_int else m.MAV_FRAME_GLOBAL_RELATIVE_ALT
        if frame not in GLOBAL_FRAMES + RELATIVE_FRAMES:
            raise CommandError(m.MAV_RESULT_DENIED, f"Reposition: unsupported frame {frame}")
        if is_int:
            lat, lon = x / 1e7, y / 1e7
        else:
            lat, lon = x, y
        if not math.isfinite(z):
            alt_amsl = fc.origin.alt_amsl_m - fc.est.position_ned_m[2]
        elif frame in GLOBAL_FRAMES:
            alt_amsl = z
        else:
            alt_amsl = fc.origin.alt_amsl_m - fc.home_ned[2] + z
        if (is_int and x == 0 and y == 0) or (not is_int and (math.isnan(lat) or math.isnan(lon))):
            n, e = fc.est.position_ned_m[0], fc.est.position_ned_m[1]
            d = fc.origin.to_ned(0 + fc.origin.lat_deg, fc.origin.lon_deg, alt_amsl)[2]
        else:
            n, e, d = self._to_ned_checked(lat, lon, alt_amsl)
        if fc.mode != Mode.GUIDED:
            fc.set_mode(Mode.GUIDED)
        if p1 > 0 and math.isfinite(p1):
            fc.pos_control.speed_xy_m_s = min(p1, MAX_SPEED_XY_M_S)
        yaw = math.radians(p4) if math.isfinite(p4) else None
        fc.modes[Mode.GUIDED].set_target(GuidedTarget(kind="pos", pos=np.array([n, e, d]), yaw_rad=yaw))
