"""Telemetry streams (ArduPilot's GCS_MAVLINK stream scheduling and ``send_*`` builders).

The FC streams :data:`DEFAULT_TELEMETRY_HZ` unprompted (what MAVSDK reads: it never sends
REQUEST_DATA_STREAM), each rate a whole number of FC loops (checked). MAV_CMD_SET_MESSAGE_
INTERVAL overrides one stream (interval in us; -1 stops it, 0 restores the default; faster
than the loop is refused), MAV_CMD_REQUEST_MESSAGE sends one message once (any streamed one,
plus AUTOPILOT_VERSION and HOME_POSITION). Content as ArduCopter sends it: HEARTBEAT as a
Copter hexarotor with custom_mode = mode number and base_mode flags; SYS_STATUS with the
sensors present/healthy and the PREARM_CHECK bit (healthy = armable); positions from the EKF
estimate; GPS_RAW_INT from the GPS-like sensor; EXTENDED_SYS_STATE's landed state;
AUTOPILOT_VERSION advertising MISSION_INT (MAVSDK's mission upload needs it).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from foundation.quat import euler_frd
from mav_sim_stub.fc.errors import CommandError
from mav_sim_stub.fc.mode import Mode

if TYPE_CHECKING:
    from mav_sim_stub.fc.firmware import FlightController

FIRMWARE_VERSION = (4, 5, 7)
SCHEDULE_TABLE_MAX = 100_000    # loops in a tabulated stream schedule (default streams: 800)

# Telemetry streamed unprompted, Hz. Each must divide the FC loop rate (checked).
DEFAULT_TELEMETRY_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 2.0,
    "GLOBAL_POSITION_INT": 10.0,
    "LOCAL_POSITION_NED": 10.0,
    "ATTITUDE": 20.0,
    "GPS_RAW_INT": 5.0,
    "EXTENDED_SYS_STATE": 2.0,
    "BATTERY_STATUS": 2.0,
    "VFR_HUD": 5.0,
    "HOME_POSITION": 0.5,
    "MISSION_CURRENT": 1.0,
    "SYSTEM_TIME": 1.0,
}

SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_PREARM_CHECK)


def ticks_per_period(loop_hz: float, stream_hz: float, name: str) -> int:
    """FC loop ticks per period of a stream. Raises ValueError if the rate does not divide."""
    if not (stream_hz > 0 and math.isfinite(stream_hz)):
        raise ValueError(f"{name}: rate must be positive, got {stream_hz!r}")
    n = loop_hz / stream_hz
    k = round(n)
    if k < 1 or abs(n - k) > 1e-9 * n:
        raise ValueError(f"{name} at {stream_hz:g} Hz does not divide the FC loop rate {loop_hz:g} Hz")
    return k


class Telemetry:
    """The streams of one firmware and the messages they carry.

    Raises:
        ValueError: a rate that does not divide the loop rate, or a stream it cannot build.
    """

    def __init__(self, fc: FlightController, rates_hz: dict[str, float] | None):
        self.fc = fc
        self.mav = fc.mav
        rates = dict(DEFAULT_TELEMETRY_HZ if rates_hz is None else rates_hz)
        self._streams: dict[str, int] = {name: ticks_per_period(fc.loop_hz, hz, name) for name, hz in rates.items()}
        self._interval_s: dict[str, float] = {}        # SET_MESSAGE_INTERVAL overrides
        self._next_due: dict[str, float] = {}
        self.builders = {
            "HEARTBEAT": self.heartbeat, "SYS_STATUS": self.sys_status,
            "GLOBAL_POSITION_INT": self.global_position_int, "LOCAL_POSITION_NED": self.local_position_ned,
            "ATTITUDE": self.attitude, "GPS_RAW_INT": self.gps_raw_int,
            "EXTENDED_SYS_STATE": self.extended_sys_state, "BATTERY_STATUS": self.battery_status,
            "VFR_HUD": self.vfr_hud, "HOME_POSITION": self.home_position,
            "MISSION_CURRENT": self.mission_current, "SYSTEM_TIME": self.system_time,
            "AUTOPILOT_VERSION": self.autopilot_version,
        }
        for name in self._streams:
            if name not in self.builders:
                raise ValueError(f"no builder for telemetry stream {name}")
        self._ids = {getattr(mavlink, f"MAVLINK_MSG_ID_{name}"): name for name in self.builders}
        self._plan_schedule()

    def _plan_schedule(self) -> None:
        """Which streams are due at each loop of one whole period of all of them (the streams
        SET_MESSAGE_INTERVAL did not take over), so a loop looks up its messages instead of
        testing every stream; a period too long to tabulate keeps the per-stream test."""
        streams = {name: every for name, every in self._streams.items() if name not in self._interval_s}
        cycle = math.lcm(*streams.values()) if streams else 1
        self._cycle = cycle if cycle <= SCHEDULE_TABLE_MAX else 0
        self._due: dict[int, tuple[str, ...]] = {}
        if self._cycle:
            for tick in range(cycle):
                names = tuple(name for name, every in streams.items() if tick % every == 0)
                if names:
                    self._due[tick] = names
        self._plain = streams

    def build(self, name: str):
        """One message of that name, as it would stream now."""
        return self.builders[name]()

    def step(self, ticks: int, time_s: float) -> None:
        """Queue the messages due at this FC loop."""
        fc = self.fc
        if self._cycle:
            names = self._due.get(ticks % self._cycle)
            if names:
                for name in names:
                    fc.queue(self.builders[name]())
        else:
            for name, every in self._plain.items():
                if ticks % every == 0:
                    fc.queue(self.builders[name]())
        for name, interval in self._interval_s.items():
            if math.isinf(interval):
                continue
            due = self._next_due.get(name, time_s)
            if time_s + 1e-9 >= due:
                fc.queue(self.builders[name]())
                self._next_due[name] = max(due + interval, time_s)

    # -- commands
    def request_message(self, msg_id: int) -> list:
        """MAV_CMD_REQUEST_MESSAGE. Raises CommandError(UNSUPPORTED) for a message it cannot build."""
        name = self._ids.get(msg_id)
        if name is None:
            raise CommandError(mavlink.MAV_RESULT_UNSUPPORTED, f"Request message: {msg_id} not supported")
        return [self.builders[name]()]

    def set_interval(self, msg_id: int, interval_us: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL. Raises CommandError(UNSUPPORTED / DENIED)."""
        name = self._ids.get(msg_id)
        if name is None or name == "AUTOPILOT_VERSION":
            raise CommandError(mavlink.MAV_RESULT_UNSUPPORTED, f"Message interval: {msg_id} not supported")
        if not math.isfinite(interval_us):
            raise CommandError(mavlink.MAV_RESULT_DENIED, "Message interval: not a number")
        if interval_us == -1:
            self._interval_s[name] = math.inf
        elif interval_us == 0:
            self._interval_s.pop(name, None)
        elif interval_us < 0:
            raise CommandError(mavlink.MAV_RESULT_DENIED, f"Message interval: {interval_us:g} us is negative")
        elif interval_us * 1e-6 < self.fc.dt_s - 1e-12:
            raise CommandError(mavlink.MAV_RESULT_DENIED,
                               f"Message interval: {interval_us:g} us faster than the {self.fc.loop_hz:g} Hz loop")
        else:
            self._interval_s[name] = interval_us * 1e-6
            self._next_due[name] = self.fc.time_s
        self._plan_schedule()

    # -- builders
    def base_mode(self) -> int:
        fc = self.fc
        m = mavlink
        b = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m.MAV_MODE_FLAG_STABILIZE_ENABLED | m.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if fc.flightmode.guided_flag:
            b |= m.MAV_MODE_FLAG_GUIDED_ENABLED
        if fc.armed:
            b |= m.MAV_MODE_FLAG_SAFETY_ARMED
        return b

    def heartbeat(self):
        fc = self.fc
        status = mavlink.MAV_STATE_ACTIVE if fc.armed else mavlink.MAV_STATE_STANDBY
        if fc.failsafe_gcs or fc.failsafe_batt:
            status = mavlink.MAV_STATE_CRITICAL
        return self.mav.heartbeat_encode(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                         self.base_mode(), int(fc.mode), status, 3)

    def _remaining_pct(self, consumed_mah: float) -> int:
        cap = max(self.fc.params["BATT_CAPACITY"], 1.0)
        return int(max(0.0, min(100.0, 100.0 * (1 - consumed_mah / cap))))

    def sys_status(self):
        fc = self.fc
        m = mavlink
        present = SENSORS
        health = present | m.MAV_SYS_STATUS_GEOFENCE     # no fence, so never breached (as ArduPilot)
        if fc.sensors.gps_fix_type < 3:
            health &= ~m.MAV_SYS_STATUS_SENSOR_GPS
        if fc.failsafe_batt:
            health &= ~m.MAV_SYS_STATUS_SENSOR_BATTERY
        if fc.prearm_failures() and not fc.armed:
            health &= ~m.MAV_SYS_STATUS_PREARM_CHECK
        r = fc.battery.reading()
        errors = sum(fc.dropped.values()) & 0xFFFF
        return self.mav.sys_status_encode(present, present, health, 200, int(r.voltage_v * 1000),
                                          int(r.current_a * 100), self._remaining_pct(r.consumed_mah), 0, errors,
                                          0, 0, 0, 0)

    def global_position_int(self):
        fc = self.fc
        p = fc.est.position_ned_m
        v = fc.est.velocity_ned_m_s
        lat, lon, alt = fc.origin.to_global(*p)
        hdg = int(round(math.degrees(fc.yaw_rad) % 360.0 * 100)) % 36000
        return self.mav.global_position_int_encode(fc.time_boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                   int(round(alt * 1000)), int(round(fc.relative_alt_m() * 1000)),
                                                   int(round(v[0] * 100)), int(round(v[1] * 100)),
                                                   int(round(v[2] * 100)), hdg)

    def local_position_ned(self):
        fc = self.fc
        p, v = fc.est.position_ned_m, fc.est.velocity_ned_m_s
        return self.mav.local_position_ned_encode(fc.time_boot_ms, *map(float, p), *map(float, v))

    def attitude(self):
        fc = self.fc
        r, pch, y = euler_frd(fc.est.quaternion_wxyz)
        w = fc.est.rates_frd_rad_s
        return self.mav.attitude_encode(fc.time_boot_ms, r, pch, y, float(w[0]), float(w[1]), float(w[2]))

    def gps_raw_int(self):
        fc = self.fc
        p = fc.gps_ned
        v = fc.est.velocity_ned_m_s
        lat, lon, alt = fc.origin.to_global(*p)
        fix = fc.sensors.gps_fix_type
        gs = float(np.linalg.norm(v[:2]))
        cog = int(round(math.degrees(math.atan2(v[1], v[0])) % 360 * 100)) % 36000 if gs > 0.2 else 65535
        return self.mav.gps_raw_int_encode(int(fc.time_s * 1e6), fix, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                           int(round(alt * 1000)), 70, 110, int(gs * 100), cog,
                                           fc.sensors.num_sats, int(round(alt * 1000)), 500, 800, 100, 0, 0)

    def extended_sys_state(self):
        return self.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, self.fc.landed_state())

    def battery_status(self):
        fc = self.fc
        r = fc.battery.reading()
        cells = fc.params.int("SIM_BATT_CELLS")
        per = int(r.voltage_v / cells * 1000)
        volts = [per] * min(cells, 10) + [65535] * (10 - min(cells, 10))
        cap = max(fc.params["BATT_CAPACITY"], 1.0)
        t_rem = int(max(cap - r.consumed_mah, 0) / 1000.0 / max(r.current_a, 0.1) * 3600)
        state = (mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL if fc.failsafe_batt == 2 else
                 mavlink.MAV_BATTERY_CHARGE_STATE_LOW if fc.failsafe_batt else mavlink.MAV_BATTERY_CHARGE_STATE_OK)
        return self.mav.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                                              32767, volts, int(r.current_a * 100), int(r.consumed_mah),
                                              int(r.consumed_mah * r.voltage_v * 0.36),
                                              self._remaining_pct(r.consumed_mah), t_rem, state)

    def vfr_hud(self):
        fc = self.fc
        v = fc.est.velocity_ned_m_s
        gs = float(np.linalg.norm(v[:2]))
        _, _, alt = fc.origin.to_global(*fc.est.position_ned_m)
        hdg = int(round(math.degrees(fc.yaw_rad) % 360)) % 360
        thr = int(round(100 * float(np.mean(fc.throttle))))
        return self.mav.vfr_hud_encode(gs, gs, hdg, thr, alt, -float(v[2]))

    def home_position(self):
        fc = self.fc
        lat, lon, alt = fc.origin.to_global(*fc.home_ned)
        return self.mav.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                             *map(float, fc.home_ned), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                             int(fc.time_s * 1e6))

    def mission_current(self):
        fc = self.fc
        m = mavlink
        n = len(fc.mission.items)
        auto = fc.flightmode if fc.mode == Mode.AUTO else None
        if n == 0:
            state = m.MISSION_STATE_NO_MISSION
        elif auto is not None and auto.complete:
            state = m.MISSION_STATE_COMPLETE
        elif auto is not None:
            state = m.MISSION_STATE_ACTIVE
        else:
            state = m.MISSION_STATE_NOT_STARTED
        return self.mav.mission_current_encode(fc.mission.current_seq, n, state, 0)

    def system_time(self):
        return self.mav.system_time_encode(0, self.fc.time_boot_ms)

    def autopilot_version(self):
        m = mavlink
        caps = (m.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | m.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | m.MAV_PROTOCOL_CAPABILITY_MISSION_INT | m.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | m.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | m.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | m.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT | m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | m.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
        a, b, c = FIRMWARE_VERSION
        ver = (a << 24) | (b << 16) | (c << 8) | m.FIRMWARE_VERSION_TYPE_OFFICIAL
        return self.mav.autopilot_version_encode(caps, ver, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x1209, 0x5741,
                                                 0x4D47_0001, [0] * 18)
