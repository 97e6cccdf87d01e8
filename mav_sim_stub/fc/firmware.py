"""ArduCopter-like firmware logic: modes, arming, commands, guided targets, mission, failsafes.

:class:`FlightController` is stepped with a fixed ``dt_s`` (1 / SCHED_LOOP_RATE) by whichever
runner owns time; it reads the vehicle's truth through :class:`~.sensors.Sensors`, runs the
mode logic and the :mod:`.control` cascade, and writes throttles to the vehicle. MAVLink comes in
as pymavlink message objects through :meth:`FlightController.handle`, which returns the direct
replies (COMMAND_ACK, PARAM_VALUE, mission protocol); telemetry streams, STATUSTEXTs and other
unprompted messages are drained with :meth:`FlightController.outgoing`.

ArduPilot behaviour kept (see REFERENCE.md sections 3-4): HEARTBEAT as a Copter hexarotor,
custom_mode = mode number; prearm checks with "PreArm: ..." STATUSTEXTs and forced arming with
param2 = 21196; NAV_TAKEOFF only in GUIDED, armed and landed, altitude above home; LAND ends in an
automatic disarm; SET_POSITION_TARGET_* / SET_ATTITUDE_TARGET only in GUIDED (attitude also in
GUIDED_NOGPS), ArduPilot's type-mask rules, NaN stops the vehicle, velocity and attitude targets
lapse after GUID_TIMEOUT; thrust is a climb-rate demand unless GUID_OPTIONS bit 3. Every command
gets a COMMAND_ACK; refusals also get a STATUSTEXT saying why. A COMMAND_LONG retry (confirmation
> 0, same parameters) replays the first answer instead of acting twice.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace
from enum import IntEnum

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mav_sim_stub.fc.battery import BatteryModel
from mav_sim_stub.fc.control import (
    GRAVITY_M_S2,
    Airframe,
    CascadeController,
    Gains,
    Setpoint,
    Shaper,
)
from mav_sim_stub.fc.geo import GeoOrigin
from mav_sim_stub.fc.mission import MissionProtocol
from mav_sim_stub.fc.params_store import PARAM_TYPE_ID, FcParams, ParamRejected
from mav_sim_stub.fc.sensors import Estimate, Sensors, euler_to_quat, quat_to_euler

FORCE_MAGIC = 21196
FIRMWARE_VERSION = (4, 5, 7)
RETRY_WINDOW_S = 3.0
LAND_DETECT_S = 0.5
LAND_PAUSE_S = 4.0       # a failsafe LAND holds this long before descending (ArduCopter LAND_WITH_DELAY_MS)
PILOT_TIMEOUT_S = 1.0
EXTNAV_TIMEOUT_S = 0.5      # ExtNav older than this is stale (ArduPilot asks for >= 4 Hz)
POSXY_GPS, POSXY_EXTNAV = 3, 6
MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD = 1, 20


class Mode(IntEnum):
    """ArduCopter mode numbers (custom_mode)."""

    STABILIZE = 0
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17
    GUIDED_NOGPS = 20


GPS_MODES = {Mode.AUTO, Mode.GUIDED, Mode.LOITER, Mode.RTL, Mode.BRAKE}
ARMABLE_MODES = {Mode.STABILIZE, Mode.ALT_HOLD, Mode.GUIDED, Mode.LOITER, Mode.GUIDED_NOGPS, Mode.BRAKE}
TAKEOFF_MODES = {Mode.GUIDED}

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


def ticks_per_period(loop_hz: float, stream_hz: float, name: str) -> int:
    """FC loop ticks per period of a stream. Raises ValueError if the rate does not divide."""
    if not (stream_hz > 0 and math.isfinite(stream_hz)):
        raise ValueError(f"{name}: rate must be positive, got {stream_hz!r}")
    n = loop_hz / stream_hz
    k = round(n)
    if k < 1 or abs(n - k) > 1e-9 * n:
        raise ValueError(f"{name} at {stream_hz:g} Hz does not divide the FC loop rate {loop_hz:g} Hz")
    return k


@dataclass
class _GuidedTarget:
    kind: str                        # "pos", "vel", "posvel", "accel", "att", "stop"
    pos: np.ndarray | None = None
    vel: np.ndarray | None = None
    accel: np.ndarray | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float = 0.0
    q: np.ndarray | None = None
    thrust: float | None = None
    climb_rate_m_s: float | None = None
    body_rates: np.ndarray | None = None
    time_s: float = 0.0


class CommandError(Exception):
    """A command refused; carries the MAV_RESULT and the STATUSTEXT reason."""

    def __init__(self, result: int, reason: str):
        super().__init__(reason)
        self.result = result
        self.reason = reason


class FlightController:
    """The FC stub firmware. See module docstring.

    Args:
        vehicle: a :class:`mav_sim_stub.fc.vehicle.Vehicle`.
        params: the live parameter table (default: params_data/fc_defaults.parm).
        robot: :class:`foundation.params.RobotParams` (default: params_data/robot.toml).
        telemetry_hz: streamed messages and rates (default DEFAULT_TELEMETRY_HZ).

    Raises:
        ValueError: a telemetry rate that does not divide the loop rate, or a rotor count that
            differs between the robot and the vehicle.
    """

    def __init__(self, vehicle, params: FcParams | None = None, robot=None,
                 telemetry_hz: dict[str, float] | None = None):
        if robot is None:
            from foundation.params import load_robot

            robot = load_robot()
        self.params = params if params is not None else FcParams.load()
        self.vehicle = vehicle
        self.robot = robot
        if vehicle.rotor_count != robot.rotors.count:
            raise ValueError(f"vehicle has {vehicle.rotor_count} rotors, robot.toml {robot.rotors.count}")
        p = self.params
        self.loop_hz = float(p["SCHED_LOOP_RATE"])
        self.dt_s = 1.0 / self.loop_hz
        self.sysid = p.int("SYSID_THISMAV")
        self.compid = 1
        self.airframe = Airframe.from_robot(robot)
        self.controller = CascadeController(self.airframe, Gains.from_params(p))
        self.origin = GeoOrigin(p["SIM_OPOS_LAT"], p["SIM_OPOS_LNG"], p["SIM_OPOS_ALT"])
        self.sensors = Sensors(p["SIM_POS_NOISE"], p["SIM_VEL_NOISE"], p["SIM_ATT_NOISE"],
                               p["SIM_GYR_NOISE"], p.int("SIM_GPS_NUMSATS"), p.int("SIM_SEED"))
        hover_n = self.airframe.mass_kg * GRAVITY_M_S2 / self.airframe.rotor_count
        self.battery = BatteryModel(p["SIM_BATT_CAP_AH"], p["SIM_BATT_VOLTAGE"], p.int("SIM_BATT_CELLS"),
                                    p["SIM_BATT_START"], p["SIM_BATT_RES"], p["SIM_BATT_HOVER_A"],
                                    p["SIM_BATT_IDLE_A"], hover_n, self.airframe.rotor_count)
        # (name, value) -> None, called when a PARAM_SET changed a value; may raise
        # ParamRejected to refuse it (``morphogear sim`` applies SIM_SRV_* to its servo bus here)
        self.param_hooks: list = []
        self.mission = MissionProtocol()
        self._enc = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        # time and state
        self.time_s = 0.0
        self.ticks = 0
        self.mode = Mode.STABILIZE
        self.armed = False
        self.land_complete = True
        self._land_timer = 0.0
        self._air_timer = 0.0
        self._idle_timer = 0.0
        self.est: Estimate = self.sensors.estimate(vehicle.state())
        self.gps_ned = self.est.position_ned_m.copy()     # the GPS sensor, whatever the EKF uses
        # ExternalNav (EK3_SRC1_POSXY 6): the horizontal position is the latest VISION_POSITION_
        # ESTIMATE / ODOMETRY / ATT_POS_MOCAP, dead-reckoned with the velocity estimate between
        # them; before the first one it is where the EKF started (its origin)
        self._nav_ne = self.est.position_ned_m[:2].copy()
        self._extnav_pending: tuple[float, float, int] | None = None
        self.extnav_time_s: float | None = None
        self.extnav_received = 0
        self.extnav_resets = 0
        self.extnav_ignored = 0         # ExtNav messages while VISO_TYPE is 0
        self._extnav_reset_counter: int | None = None
        self.est = self._position_source(self.est, 0.0)
        self.home_ned = self.est.position_ned_m.copy()
        self.home_set = True
        self.throttle = np.zeros(self.airframe.rotor_count)
        self.last_command = None
        self._shaper = self._new_shaper(self.est.position_ned_m)
        self._hold_pos = self.est.position_ned_m.copy()
        self._hold_yaw = quat_to_euler(self.est.quaternion_wxyz)[2]
        self._takeoff_z: float | None = None
        self._guided: _GuidedTarget | None = None
        self._rtl_phase = ""
        self._rtl_timer = 0.0
        self._auto_seq = 0
        self._auto_phase = ""
        self._auto_timer = 0.0
        self._speed_xy_override: float | None = None
        self._pilot: tuple[float, float, float, float, float] | None = None   # x,y,z,r,time
        self._outbox: deque = deque()
        self._retry_cache: dict = {}
        self._gcs_last_hb: float | None = None
        self._land_pause_until_s = -math.inf
        self.failsafe_gcs = False
        self.failsafe_batt = 0          # 0 none, 1 low, 2 critical
        self._batt_low_timer = 0.0
        self._batt_crt_timer = 0.0
        self._ignored_counts: dict[str, int] = {}
        self._ignored_last_text = -1e9
        self.dropped: dict[str, int] = {}
        self.touchdown_speed_m_s: float | None = None
        self._was_airborne = False
        self._prev_contacts = self.est.feet_in_contact
        # telemetry schedule
        rates = dict(DEFAULT_TELEMETRY_HZ if telemetry_hz is None else telemetry_hz)
        self._streams: dict[str, int] = {}
        for name, hz in rates.items():
            self._streams[name] = ticks_per_period(self.loop_hz, hz, name)
        self._interval_s: dict[str, float] = {}        # SET_MESSAGE_INTERVAL overrides
        self._next_due: dict[str, float] = {}
        self._builders = {
            "HEARTBEAT": self._heartbeat, "SYS_STATUS": self._sys_status,
            "GLOBAL_POSITION_INT": self._global_position_int, "LOCAL_POSITION_NED": self._local_position_ned,
            "ATTITUDE": self._attitude, "GPS_RAW_INT": self._gps_raw_int,
            "EXTENDED_SYS_STATE": self._extended_sys_state, "BATTERY_STATUS": self._battery_status,
            "VFR_HUD": self._vfr_hud, "HOME_POSITION": self._home_position,
            "MISSION_CURRENT": self._mission_current, "SYSTEM_TIME": self._system_time,
            "AUTOPILOT_VERSION": self._autopilot_version,
        }
        for name in self._streams:
            if name not in self._builders:
                raise ValueError(f"no builder for telemetry stream {name}")
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"ArduCopter V{'.'.join(map(str, FIRMWARE_VERSION))} (MorphoGear stub)")

    # ------------------------------------------------------------------ helpers
    def _new_shaper(self, pos) -> Shaper:
        p = self.params
        return Shaper(pos, p["WPNAV_SPEED"] / 100.0, p["WPNAV_SPEED_UP"] / 100.0, p["WPNAV_SPEED_DN"] / 100.0,
                      p["WPNAV_ACCEL"] / 100.0, p["PILOT_ACCEL_Z"] / 100.0)

    def statustext(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (truncated to MAVLink's 50 characters, which is the field size)."""
        self._outbox.append((self._enc.statustext_encode(severity, text.encode()[:50]), None))

    def _queue(self, msg, dest=None) -> None:
        self._outbox.append((msg, dest))

    def outgoing(self) -> list:
        """Drain queued messages: list of (message, destination or None for every link)."""
        out = list(self._outbox)
        self._outbox.clear()
        return out

    @property
    def time_boot_ms(self) -> int:
        return int(self.time_s * 1000) & 0xFFFFFFFF

    @property
    def yaw_rad(self) -> float:
        return quat_to_euler(self.est.quaternion_wxyz)[2]

    def relative_alt_m(self) -> float:
        return float(self.home_ned[2] - self.est.position_ned_m[2])

    # ------------------------------------------------------------------ main step
    def step(self, dt_s: float) -> None:
        """One FC loop: sensors, battery, landed detection, failsafes, mode, control, telemetry.

        Raises:
            ValueError: dt_s is not the declared loop period (1 / SCHED_LOOP_RATE).
        """
        if abs(dt_s - self.dt_s) > 1e-9:
            raise ValueError(f"FC steps at {self.loop_hz:g} Hz (dt {self.dt_s} s), got dt {dt_s}")
        self.time_s += dt_s
        self.ticks += 1
        est = self.sensors.estimate(self.vehicle.state())
        self.gps_ned = est.position_ned_m.copy()
        est = self._position_source(est, dt_s)
        self.est = est
        self.battery.step(dt_s, self.vehicle.rotor_thrust_n())
        self._update_landed(est, dt_s)
        self._failsafes(dt_s)
        throttle = self._run_mode(est, dt_s)
        self.throttle = throttle
        self.vehicle.set_motor_throttle(throttle)
        for m in self.mission.step(self.time_s):
            self._queue(m)
        self._telemetry()

    # ------------------------------------------------------------------ position source
    @property
    def uses_extnav(self) -> bool:
        return self.params.int("EK3_SRC1_POSXY") == POSXY_EXTNAV

    def extnav_fresh(self) -> bool:
        return self.extnav_time_s is not None and self.time_s - self.extnav_time_s <= EXTNAV_TIMEOUT_S

    def position_ok(self) -> bool:
        """A horizontal position estimate the position modes can use: a 3D GPS fix with the GPS
        as source, or fresh ExternalNav with ExternalNav as source."""
        return self.extnav_fresh() if self.uses_extnav else self.sensors.gps_fix_type >= 3

    def _position_source(self, est: Estimate, dt_s: float) -> Estimate:
        """The EKF's horizontal position from EK3_SRC1_POSXY: the GPS-like sensor (3), or
        ExternalNav (6): the latest external position, taken as it comes (as the stub takes the
        GPS: an idealised EKF), dead-reckoned with the velocity estimate between messages.
        Height, velocity and attitude stay the stub's own (EK3_SRC1_POSZ baro, VELXY from the
        IMU, yaw from the compass)."""
        if not self.uses_extnav:
            self._nav_ne = est.position_ned_m[:2].copy()
            return est
        self._nav_ne = self._nav_ne + est.velocity_ned_m_s[:2] * dt_s
        if self._extnav_pending is not None:
            n, e, _ = self._extnav_pending
            self._nav_ne = np.array([n, e])
            self._extnav_pending = None
        pos = est.position_ned_m.copy()
        pos[:2] = self._nav_ne
        return replace(est, position_ned_m=pos)

    def _extnav(self, kind: str, north_m: float, east_m: float, reset_counter: int | None) -> None:
        if self.params.int("VISO_TYPE") == 0:
            # not consumed, as ArduPilot without visual odometry; counted apart from `dropped`
            # (which feeds SYS_STATUS errors): the companion forwards its estimate regardless
            self.extnav_ignored += 1
            return
        if not (math.isfinite(north_m) and math.isfinite(east_m)):
            self._count_drop(f"extnav_invalid:{kind}")
            return
        if reset_counter is not None:
            if self._extnav_reset_counter is not None and reset_counter != self._extnav_reset_counter:
                self.extnav_resets += 1
            self._extnav_reset_counter = reset_counter
        self._extnav_pending = (float(north_m), float(east_m), 0 if reset_counter is None else reset_counter)
        self.extnav_time_s = self.time_s
        self.extnav_received += 1

    def _on_vision_position_estimate(self, msg):
        self._extnav("VISION_POSITION_ESTIMATE", msg.x, msg.y, int(msg.reset_counter))

    def _on_odometry(self, msg):
        if msg.frame_id not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD):
            self._count_drop(f"extnav_frame:{msg.frame_id}")
            return
        self._extnav("ODOMETRY", msg.x, msg.y, int(msg.reset_counter))

    def _on_att_pos_mocap(self, msg):
        self._extnav("ATT_POS_MOCAP", msg.x, msg.y, None)

    def _update_landed(self, est: Estimate, dt_s: float) -> None:
        speed = float(np.linalg.norm(est.velocity_ned_m_s))
        weight = self.airframe.mass_kg * GRAVITY_M_S2
        # ArduCopter's get_non_takeoff_throttle(): half the hover throttle (MOT_THST_HOVER, in
        # thrust-linear units); above it, land_complete is cleared whatever the feet say
        non_takeoff_n = (0.5 * self.params["MOT_THST_HOVER"] * self.airframe.rotor_count
                         * self.airframe.max_thrust_n)
        # modelled for direct-thrust attitude targets (rotor-assisted walking, STABILIZE), where it
        # matters; the stub's own landings keep its contact-based detector (its controllers do
        # not wind the throttle down to the lower limit on touchdown as ArduCopter's do)
        direct = self._thrust_direct
        thrust_low = (not self.armed) or self._collective_n < (non_takeoff_n if direct else 0.95 * weight)
        if est.feet_in_contact >= 1 and self._prev_contacts == 0 and self.armed \
                and self.touchdown_speed_m_s is None:   # the first touch, not a later bounce
            self.touchdown_speed_m_s = float(est.velocity_ned_m_s[2])   # down-positive
        self._prev_contacts = est.feet_in_contact
        if not self.land_complete:
            if est.feet_in_contact >= 2 and speed < 0.25 and thrust_low and self._takeoff_z is None:
                self._land_timer += dt_s
                if self._land_timer >= LAND_DETECT_S:
                    self._set_landed(True)
            else:
                self._land_timer = 0.0
        else:
            if self.armed and direct and self._collective_n > non_takeoff_n:
                # ArduCopter's land detector: "if throttle output is high then clear landing
                # flag" (rotor-assisted walking above ~half the weight reads as flying)
                self._set_landed(False)
            elif est.feet_in_contact == 0:
                self._air_timer += dt_s
                if self._air_timer > 0.2:
                    self._set_landed(False)
            else:
                self._air_timer = 0.0

    def _set_landed(self, landed: bool) -> None:
        self.land_complete = landed
        self._land_timer = 0.0
        self._air_timer = 0.0
        if landed:
            self._was_airborne = False
            self._idle_timer = 0.0
            if self.mode == Mode.AUTO and self._auto_phase == "land":
                self._queue(self._enc.mission_item_reached_encode(self._auto_seq))
                self._auto_seq += 1
                self._auto_phase = "landed"
                if self.armed:
                    self.disarm("Land complete")
            elif self.armed and (self.mode == Mode.LAND or (self.mode == Mode.RTL and self._rtl_phase == "land")):
                self.disarm("Land complete")
        else:
            self._was_airborne = True
            self.touchdown_speed_m_s = None

    _collective_n = 0.0
    _thrust_direct = False      # the running setpoint sets the thrust itself (an attitude target with thrust)

    # ------------------------------------------------------------------ failsafes
    def _failsafes(self, dt_s: float) -> None:
        p = self.params
        # GCS heartbeat loss, as ArduCopter's failsafe_gcs_check / failsafe_gcs_on_event: off
        # until SYSID_MYGCS was heard once; checked armed or not (disarmed it is only
        # announced); landed and armed it disarms; else FS_GCS_ENABLE picks the action
        fs = p.int("FS_GCS_ENABLE")
        if fs and self._gcs_last_hb is not None:
            lost = self.time_s - self._gcs_last_hb > p["FS_GCS_TIMEOUT"]
            if lost and not self.failsafe_gcs:
                self.failsafe_gcs = True
                if not self.armed:
                    self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "GCS Failsafe")
                elif self.land_complete:
                    self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "GCS Failsafe - Disarming")
                    self.disarm("GCS failsafe")
                elif fs == 2 and self.mode == Mode.AUTO:
                    # ArduPilot 4.x turns the old "continue mission" value 2 into RTL plus the
                    # FS_OPTIONS bit "continue if in AUTO": the same behaviour
                    self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "GCS Failsafe - Continuing Auto Mode")
                else:
                    self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "GCS Failsafe")
                    # 4 SmartRTL-or-land and 5 land: LAND (the stub has no SmartRTL);
                    # 7 brake-or-land: BRAKE; 1, 2, 3 (SmartRTL-or-RTL), 6: RTL, else LAND
                    self._failsafe_mode({4: Mode.LAND, 5: Mode.LAND, 7: Mode.BRAKE}.get(fs, Mode.RTL))
            elif not lost and self.failsafe_gcs:
                self.failsafe_gcs = False
                self.statustext(mavlink.MAV_SEVERITY_WARNING, "GCS Failsafe Cleared")
        # battery
        r = self.battery.reading()
        remaining_mah = p["BATT_CAPACITY"] - r.consumed_mah
        delay = p["BATT_LOW_TIMER"]
        crt_v = p["BATT_CRT_VOLT"] > 0 and r.voltage_v < p["BATT_CRT_VOLT"]
        low_v = p["BATT_LOW_VOLT"] > 0 and r.voltage_v < p["BATT_LOW_VOLT"]
        self._batt_crt_timer = self._batt_crt_timer + dt_s if crt_v else 0.0
        self._batt_low_timer = self._batt_low_timer + dt_s if low_v else 0.0
        crit = self._batt_crt_timer >= delay and crt_v or (p["BATT_CRT_MAH"] > 0 and remaining_mah < p["BATT_CRT_MAH"])
        low = self._batt_low_timer >= delay and low_v or (p["BATT_LOW_MAH"] > 0 and remaining_mah < p["BATT_LOW_MAH"])
        level = 2 if crit else 1 if low else 0
        if level > self.failsafe_batt:
            self.failsafe_batt = level
            name = "critical" if level == 2 else "low"
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL,
                            f"Battery 1 is {name} {r.voltage_v:.2f}V used {r.consumed_mah:.0f} mAh")
            act = p.int("BATT_FS_CRT_ACT" if level == 2 else "BATT_FS_LOW_ACT")
            if self.armed and not self.land_complete and act:
                self._failsafe_mode(Mode.LAND if act in (1, 4) else Mode.RTL)
            elif self.armed and self.land_complete and act:
                self.disarm("Battery failsafe")

    def _failsafe_mode(self, mode: Mode) -> None:
        """Enter a failsafe's mode, or LAND if that mode is refused (ArduCopter's
        set_mode_RTL_or_land_with_pause). A failsafe LAND holds for LAND_PAUSE_S first, as
        ArduCopter's land-with-pause does (its 4 s LAND_WITH_DELAY_MS)."""
        try:
            self.set_mode(mode)
        except CommandError:
            mode = Mode.LAND
            self.set_mode(mode)
        if mode == Mode.LAND:
            self._land_pause_until_s = self.time_s + LAND_PAUSE_S

    # ------------------------------------------------------------------ arming
    def prearm_failures(self) -> list[str]:
        """Reasons arming would be refused now ("PreArm: ..."), empty if none."""
        p = self.params
        if p.int("ARMING_CHECK") == 0:
            return []
        out = []
        if self.uses_extnav:
            if not self.extnav_fresh():
                out.append("PreArm: ExtNav position not received")
        elif self.sensors.gps_fix_type < 3:
            out.append("PreArm: GPS 1: Bad fix")
        r = self.battery.reading()
        if p["BATT_ARM_VOLT"] > 0 and r.voltage_v < p["BATT_ARM_VOLT"]:
            out.append("PreArm: Battery 1 below minimum arming voltage")
        if self.failsafe_batt:
            out.append("PreArm: Battery failsafe")
        roll, pitch, _ = quat_to_euler(self.est.quaternion_wxyz)
        if max(abs(roll), abs(pitch)) > math.radians(p["ANGLE_MAX"] / 100.0):
            out.append("PreArm: Leaning")
        return out

    def arm(self, forced: bool = False) -> None:
        """Raises CommandError(DENIED) with the failed check as its reason."""
        if self.armed:
            return
        if not forced:
            fails = self.prearm_failures()
            if fails:
                for f in fails:
                    self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f)
                raise CommandError(mavlink.MAV_RESULT_DENIED, fails[0])
            if self.mode not in ARMABLE_MODES and not (self.mode == Mode.AUTO and self.params.int("AUTO_OPTIONS") & 1):
                raise CommandError(mavlink.MAV_RESULT_DENIED, "Arm: Mode not armable")
            if self.mode in GPS_MODES and not self.position_ok():
                raise CommandError(mavlink.MAV_RESULT_DENIED, "Arm: Need position estimate")
        self.armed = True
        self.controller.reset()
        self._idle_timer = 0.0
        # ArduPilot sets home at arming
        self.home_ned = self.est.position_ned_m.copy()
        self._hold_pos = self.est.position_ned_m.copy()
        self._hold_yaw = self.yaw_rad
        self.statustext(mavlink.MAV_SEVERITY_INFO, "Arming motors")

    def disarm(self, why: str = "", forced: bool = False) -> None:
        """Raises CommandError(DENIED) when flying and not forced."""
        if not self.armed:
            return
        if not self.land_complete and not forced:
            raise CommandError(mavlink.MAV_RESULT_DENIED, "Disarm: vehicle is flying")
        self.armed = False
        self._takeoff_z = None
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"Disarming motors{': ' + why if why else ''}")

    # ------------------------------------------------------------------ modes
    def set_mode(self, mode: int) -> None:
        """Enter a mode. Raises CommandError(DENIED / UNSUPPORTED) with the reason."""
        try:
            mode = Mode(int(mode))
        except ValueError:
            raise CommandError(mavlink.MAV_RESULT_UNSUPPORTED, f"Mode change to {mode} failed: unknown mode") from None
        if mode == self.mode:
            return
        if mode in GPS_MODES and not self.position_ok():
            raise CommandError(mavlink.MAV_RESULT_DENIED, f"Mode change to {mode.name} failed: requires position")
        if mode == Mode.AUTO:
            if len(self.mission.items) < 2:
                raise CommandError(mavlink.MAV_RESULT_DENIED, "Mode change to AUTO failed: no mission")
            if self.armed and self.land_complete and self.mission.items[self.mission.current_seq].command != mavlink.MAV_CMD_NAV_TAKEOFF:
                raise CommandError(mavlink.MAV_RESULT_DENIED, "Auto: Missing Takeoff Cmd")
        est = self.est
        self.mode = mode
        self._land_pause_until_s = -math.inf      # a failsafe sets it after entering LAND
        self._guided = None
        self._takeoff_z = None
        here = est.position_ned_m.copy()
        self._shaper.reset(here, est.velocity_ned_m_s)
        self._hold_pos = here
        self._hold_yaw = self.yaw_rad
        if mode == Mode.BRAKE:
            # stop point: where a constant deceleration would stop us
            v = est.velocity_ned_m_s.copy()
            v[2] = 0.0
            self._hold_pos = here + v * np.linalg.norm(v) / (2 * 3.0)
        if mode == Mode.RTL:
            self._rtl_phase = "climb"
            self._rtl_timer = 0.0
            if self.land_complete:
                self._rtl_phase = "land"
        if mode == Mode.AUTO:
            self._auto_seq = max(self.mission.current_seq, 1)
            self._auto_phase = ""
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"Mode {mode.name}")

    def _run_mode(self, est: Estimate, dt_s: float) -> np.ndarray:
        n = self.airframe.rotor_count
        if not self.armed:
            self.controller.reset()
            self._collective_n, self._thrust_direct = 0.0, False
            return np.zeros(n)
        sp = self._mode_setpoint(est, dt_s)
        if sp is None:   # landed and idle
            self.controller.reset()
            self._shaper.reset(est.position_ned_m)
            self._collective_n, self._thrust_direct = 0.0, False
            self._idle_timer += dt_s
            delay = self.params.int("DISARM_DELAY")
            if delay and self._idle_timer >= delay:
                self.disarm("auto disarm (landed)")
            return np.full(n, self.params["MOT_SPIN_ARM"])
        self._idle_timer = 0.0
        cmd = self.controller.step(est, sp, dt_s)
        self._collective_n = cmd.collective_n
        self._thrust_direct = sp.thrust_fraction is not None
        self.last_command = cmd
        return np.clip(cmd.throttle, 0.0, 1.0)

    def _pilot_input(self) -> tuple[float, float, float, float] | None:
        """(pitch, roll, throttle 0..1, yaw) from MANUAL_CONTROL, or None (sticks centred)."""
        if self._pilot is None or self.time_s - self._pilot[4] > PILOT_TIMEOUT_S:
            return None
        x, y, z, r, _ = self._pilot
        return x, y, z, r

    def _position_sp(self, target: np.ndarray, dt_s: float, yaw: float | None = None) -> Setpoint:
        pos, vel = self._shaper.step(target, dt_s)
        return Setpoint(position_ned_m=pos, velocity_ned_m_s=vel, yaw_rad=self._hold_yaw if yaw is None else yaw)

    def _mode_setpoint(self, est: Estimate, dt_s: float) -> Setpoint | None:
        mode = self.mode
        landed = self.land_complete
        pilot = self._pilot_input()
        if mode == Mode.STABILIZE:
            thr = 0.0 if pilot is None else pilot[2]
            if landed and thr < 0.05:
                return None
            if landed:
                self._set_landed(False)
            roll = 0.0 if pilot is None else pilot[1] * math.radians(self.params["ANGLE_MAX"] / 100.0)
            pitch = 0.0 if pilot is None else -pilot[0] * math.radians(self.params["ANGLE_MAX"] / 100.0)
            return Setpoint(attitude_wxyz=euler_to_quat(roll, pitch, self._hold_yaw),
                            thrust_fraction=thr)
        if mode in (Mode.ALT_HOLD, Mode.LOITER):
            climb = 0.0
            if pilot is not None:
                climb = (pilot[2] - 0.5) * 2.0 * self.params["PILOT_SPEED_UP"] / 100.0
                if abs(pilot[2] - 0.5) < 0.05:
                    climb = 0.0
            if landed and climb <= 0.0:
                return None
            if landed:
                self._set_landed(False)
                self._shaper.reset(est.position_ned_m)
                self._hold_pos = est.position_ned_m.copy()
            if mode == Mode.ALT_HOLD:
                roll = 0.0 if pilot is None else pilot[1] * math.radians(self.params["ANGLE_MAX"] / 100.0)
                pitch = 0.0 if pilot is None else -pilot[0] * math.radians(self.params["ANGLE_MAX"] / 100.0)
                if climb == 0.0:
                    return Setpoint(attitude_wxyz=euler_to_quat(roll, pitch, self._hold_yaw),
                                    position_ned_m=np.array([0.0, 0.0, self._hold_pos[2]]))
                self._hold_pos[2] = est.position_ned_m[2]
                return Setpoint(attitude_wxyz=euler_to_quat(roll, pitch, self._hold_yaw), climb_rate_m_s=climb)
            if pilot is not None:
                vxy = np.array([pilot[0], pilot[1]]) * self.params["WPNAV_SPEED"] / 100.0
                if np.linalg.norm(vxy) > 0.05 or climb != 0.0:
                    self._hold_pos = est.position_ned_m.copy()
                    self._shaper.reset(est.position_ned_m, est.velocity_ned_m_s)
                    return Setpoint(velocity_ned_m_s=np.array([vxy[0], vxy[1], -climb]), yaw_rad=self._hold_yaw)
            return self._position_sp(self._hold_pos, dt_s)
        if mode == Mode.BRAKE:
            if landed:
                return None
            return Setpoint(position_ned_m=self._hold_pos, velocity_ned_m_s=np.zeros(3), yaw_rad=self._hold_yaw)
        if mode == Mode.LAND:
            return self._land_setpoint(est, dt_s, self._hold_pos)
        if mode == Mode.RTL:
            return self._rtl_setpoint(est, dt_s)
        if mode == Mode.AUTO:
            return self._auto_setpoint(est, dt_s)
        if mode in (Mode.GUIDED, Mode.GUIDED_NOGPS):
            return self._guided_setpoint(est, dt_s)
        return None

    def _land_setpoint(self, est: Estimate, dt_s: float, xy_target: np.ndarray) -> Setpoint | None:
        if self.land_complete:
            return None
        if self.time_s < self._land_pause_until_s:      # failsafe land: hold, then descend
            return self._position_sp(self._hold_pos.copy(), dt_s)
        p = self.params
        alt = self.relative_alt_m()
        speed = p["LAND_SPEED"] / 100.0
        if alt > p["LAND_ALT_LOW"] / 100.0:
            speed = (p["LAND_SPEED_HIGH"] or p["WPNAV_SPEED_DN"]) / 100.0
        # horizontal: hold; vertical: descend at the land speed
        sp_pos, sp_vel = self._shaper.step(np.array([xy_target[0], xy_target[1], est.position_ned_m[2]]), dt_s)
        return Setpoint(position_ned_m=np.array([sp_pos[0], sp_pos[1], np.nan]),
                        velocity_ned_m_s=np.array([sp_vel[0], sp_vel[1], speed]),
                        climb_rate_m_s=-speed, yaw_rad=self._hold_yaw)

    def _rtl_setpoint(self, est: Estimate, dt_s: float) -> Setpoint | None:
        p = self.params
        rtl_z = self.home_ned[2] - p["RTL_ALT"] / 100.0
        phase = self._rtl_phase
        if phase == "climb":
            target = self._hold_pos.copy()
            target[2] = min(rtl_z, est.position_ned_m[2])   # never descend to climb
            self._rtl_climb_z = target[2]
            if abs(est.position_ned_m[2] - target[2]) < 0.3:
                self._rtl_phase = "return"
            return self._position_sp(target, dt_s)
        if phase == "return":
            target = np.array([self.home_ned[0], self.home_ned[1], getattr(self, "_rtl_climb_z", rtl_z)])
            if np.linalg.norm(est.position_ned_m[:2] - target[:2]) < p["WPNAV_RADIUS"] / 100.0 \
                    and np.linalg.norm(self._shaper.pos[:2] - target[:2]) < 0.01:
                self._rtl_phase = "loiter"
                self._rtl_timer = 0.0
            return self._position_sp(target, dt_s)
        if phase == "loiter":
            self._rtl_timer += dt_s
            if self._rtl_timer * 1000.0 >= p["RTL_LOIT_TIME"]:
                self._rtl_phase = "land"
            return self._position_sp(self._shaper.pos.copy(), dt_s)
        return self._land_setpoint(est, dt_s, self.home_ned)

    # ------------------------------------------------------------------ guided
    def _guided_setpoint(self, est: Estimate, dt_s: float) -> Setpoint | None:
        g = self._guided
        if self._takeoff_z is not None:
            target = np.array([self._hold_pos[0], self._hold_pos[1], self._takeoff_z])
            if abs(est.position_ned_m[2] - self._takeoff_z) < 0.3 and abs(self._shaper.pos[2] - self._takeoff_z) < 0.01:
                self._takeoff_z = None
                self._hold_pos = target
            return self._position_sp(target, dt_s)
        timeout = self.params["GUID_TIMEOUT"]
        if self.land_complete:
            # on the ground only an attitude target with thrust (rotor-assisted walking, GUID_OPTIONS
            # bit 3) or a climb demand spins the rotors up; the landed state stays the detector's
            live = g is not None and g.kind == "att" and self.time_s - g.time_s <= timeout
            if not (live and ((g.thrust or 0.0) > 0.0 or (g.climb_rate_m_s or 0.0) > 0.0)):
                return None
        if g is None:
            if self.mode == Mode.GUIDED_NOGPS:
                return Setpoint(attitude_wxyz=euler_to_quat(0.0, 0.0, self._hold_yaw), climb_rate_m_s=0.0)
            return self._position_sp(self._hold_pos, dt_s)
        if g.kind in ("vel", "accel", "att") and self.time_s - g.time_s > timeout:
            # lapsed: stop (velocity 0 / level attitude holding altitude)
            if g.kind == "att":
                return Setpoint(attitude_wxyz=euler_to_quat(0.0, 0.0, quat_to_euler(g.q)[2]), climb_rate_m_s=0.0)
            return Setpoint(velocity_ned_m_s=np.zeros(3), yaw_rad=self._hold_yaw)
        if g.kind == "stop":
            return Setpoint(velocity_ned_m_s=np.zeros(3), yaw_rad=self._hold_yaw)
        if g.kind == "pos":
            return self._position_sp(g.pos, dt_s, g.yaw_rad)
        if g.kind == "posvel":
            return Setpoint(position_ned_m=g.pos, velocity_ned_m_s=g.vel, yaw_rad=g.yaw_rad,
                            yaw_rate_rad_s=g.yaw_rate_rad_s)
        if g.kind == "vel":
            return Setpoint(velocity_ned_m_s=g.vel, yaw_rad=g.yaw_rad, yaw_rate_rad_s=g.yaw_rate_rad_s)
        if g.kind == "accel":
            return Setpoint(velocity_ned_m_s=est.velocity_ned_m_s.copy(), accel_ned_m_s2=g.accel,
                            yaw_rad=g.yaw_rad, yaw_rate_rad_s=g.yaw_rate_rad_s)
        if g.kind == "att":
            if self.land_complete and g.thrust is None:
                self._set_landed(False)          # a climb demand from the ground: take off
            return Setpoint(attitude_wxyz=g.q, thrust_fraction=g.thrust, climb_rate_m_s=g.climb_rate_m_s,
                            yaw_rate_rad_s=0.0)
        return None

    def _set_guided(self, target: _GuidedTarget) -> None:
        target.time_s = self.time_s
        if target.kind == "pos":
            self._hold_pos = target.pos.copy()
            if target.yaw_rad is not None:
                self._hold_yaw = target.yaw_rad
        elif target.kind in ("vel", "accel", "stop", "posvel"):
            self._shaper.reset(self.est.position_ned_m, self.est.velocity_ned_m_s)
            self._hold_pos = self.est.position_ned_m.copy()
            if target.yaw_rad is not None:
                self._hold_yaw = target.yaw_rad
        self._guided = target

    def takeoff(self, alt_m: float) -> None:
        """Guided takeoff to alt_m above home. Raises CommandError(FAILED) with the reason."""
        if not math.isfinite(alt_m):
            raise CommandError(mavlink.MAV_RESULT_DENIED, "Takeoff: altitude not a number")
        if self.mode not in TAKEOFF_MODES:
            raise CommandError(mavlink.MAV_RESULT_FAILED, f"Takeoff: not in GUIDED ({self.mode.name})")
        if not self.armed:
            raise CommandError(mavlink.MAV_RESULT_FAILED, "Takeoff: not armed")
        target_z = self.home_ned[2] - alt_m
        if self._takeoff_z is not None and abs(self._takeoff_z - target_z) < 1e-3:
            return   # a retry of the takeoff in progress
        if not self.land_complete:
            raise CommandError(mavlink.MAV_RESULT_FAILED, "Takeoff: already flying")
        if target_z >= self.est.position_ned_m[2] - 0.1:
            raise CommandError(mavlink.MAV_RESULT_FAILED, "Takeoff: target altitude below vehicle")
        self._start_takeoff(target_z)

    def _start_takeoff(self, target_z: float) -> None:
        self._takeoff_z = target_z
        self._guided = None
        self._hold_pos = self.est.position_ned_m.copy()
        self._hold_yaw = self.yaw_rad
        self._shaper.reset(self.est.position_ned_m)
        self.controller.reset()
        self._set_landed(False)

    # ------------------------------------------------------------------ auto
    def _auto_setpoint(self, est: Estimate, dt_s: float) -> Setpoint | None:
        items = self.mission.items
        if self._auto_seq >= len(items):
            # mission over: hold (ArduPilot loiters at the last waypoint)
            if self.land_complete:
                return None
            return self._position_sp(self._hold_pos, dt_s)
        item = items[self._auto_seq]
        p = self.params
        cmd = item.command
        if self._auto_phase == "":
            self._auto_phase = "start"
            self.mission.current_seq = self._auto_seq
            self._queue(self._mission_current())
            self._auto_timer = 0.0
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            if self._auto_phase == "start":
                target_z = self.home_ned[2] - item.z
                if self.land_complete:
                    self._start_takeoff(target_z)
                    self._auto_takeoff_z = target_z
                else:
                    self._auto_takeoff_z = min(target_z, est.position_ned_m[2])
                self._auto_phase = "run"
            target = np.array([self._hold_pos[0], self._hold_pos[1], self._auto_takeoff_z])
            self._takeoff_z = None
            if abs(est.position_ned_m[2] - target[2]) < 0.3 and abs(self._shaper.pos[2] - target[2]) < 0.01:
                self._hold_pos = target
                return self._auto_next(est, dt_s)
            return self._position_sp(target, dt_s)
        if cmd == mavlink.MAV_CMD_NAV_WAYPOINT:
            if self._auto_phase == "start":
                n, e, d = self._item_ned(item)
                self._auto_target = np.array([n, e, d])
                self._auto_phase = "run"
            target = self._auto_target
            radius = max(item.param2, p["WPNAV_RADIUS"] / 100.0) if item.param2 > 0 else p["WPNAV_RADIUS"] / 100.0
            if self._auto_phase == "run" and np.linalg.norm(est.position_ned_m - target) < radius \
                    and np.linalg.norm(self._shaper.pos - target) < 0.01:
                self._auto_phase = "hold"
                self._auto_timer = 0.0
            if self._auto_phase == "hold":
                self._auto_timer += dt_s
                if self._auto_timer >= item.param1:
                    self._hold_pos = target.copy()
                    return self._auto_next(est, dt_s)
            return self._position_sp(target, dt_s)
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            if self._auto_phase == "start":
                if item.x != 0 or item.y != 0:
                    n, e, _ = self._item_ned(item)
                    self._auto_target = np.array([n, e, est.position_ned_m[2]])
                else:
                    self._auto_target = est.position_ned_m.copy()
                self._auto_phase = "land"
            if self.land_complete:
                return None
            return self._land_setpoint(est, dt_s, self._auto_target)
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.set_mode(Mode.RTL)
            return self._rtl_setpoint(est, dt_s)
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if item.param2 > 0:
                self._shaper.speed_xy_m_s = min(item.param2, 20.0)
            return self._auto_next(est, dt_s)
        return self._auto_next(est, dt_s)

    def _auto_next(self, est: Estimate, dt_s: float) -> Setpoint | None:
        self._queue(self._enc.mission_item_reached_encode(self._auto_seq))
        self._auto_seq += 1
        self._auto_phase = ""
        if self._auto_seq < len(self.mission.items):
            self.mission.current_seq = self._auto_seq
        return self._position_sp(self._hold_pos, dt_s)

    def _item_ned(self, item) -> tuple[float, float, float]:
        lat, lon = item.x / 1e7, item.y / 1e7
        if item.frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            alt_amsl = item.z
        else:
            home_alt = self.origin.alt_amsl_m - self.home_ned[2]
            alt_amsl = home_alt + item.z
        return self.origin.to_ned(lat, lon, alt_amsl)

    # ------------------------------------------------------------------ MAVLink in
    def handle(self, msg, link=None) -> list:
        """Process one received message; returns the direct replies (to the sender's link).

        Never raises for bad content: refusals become acks/STATUSTEXTs, and messages the stub
        does not handle are counted in :attr:`dropped`.
        """
        t = msg.get_type()
        if t == "BAD_DATA":
            self._count_drop("bad_data")
            return []
        tsys = getattr(msg, "target_system", None)
        tcomp = getattr(msg, "target_component", None)
        if tsys not in (None, 0, self.sysid) or tcomp not in (None, 0, self.compid):
            self._count_drop("for_other_component")   # e.g. the companion's own commands
            return []
        handler = getattr(self, f"_on_{t.lower()}", None)
        if handler is None:
            if t.startswith("MISSION_"):
                return self._on_mission(msg)
            self._count_drop(f"unhandled:{t}")
            return []
        return handler(msg) or []

    def _count_drop(self, key: str) -> None:
        self.dropped[key] = self.dropped.get(key, 0) + 1

    def _gcs_seen(self, msg) -> None:
        """ArduPilot's sysid_myggcs_seen: traffic from SYSID_MYGCS that feeds the GCS failsafe
        (heartbeats of any MAV_TYPE, and MANUAL_CONTROL pilot input; ArduPilot also counts
        RC_CHANNELS_OVERRIDE, which the stub does not take). Only the sender's system id
        counts, not its component or type."""
        if msg.get_srcSystem() == self.params.int("SYSID_MYGCS"):
            self._gcs_last_hb = self.time_s

    def _on_heartbeat(self, msg):
        self._gcs_seen(msg)
        return []

    def _on_mission(self, msg):
        if msg.get_type() == "MISSION_SET_CURRENT":
            if not self.mission.set_current(msg.seq):
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Mission: no item {msg.seq}")
                return []
            if self.mode == Mode.AUTO:
                self._auto_seq = self.mission.current_seq
                self._auto_phase = ""
            return [self._mission_current()]
        before = self.mission.changed
        flying_auto = self.mode == Mode.AUTO and self.armed
        replies = self.mission.handle(msg, self.time_s, flying_auto)
        if self.mission.last_error:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, self.mission.last_error)
            self.mission.last_error = None
        if self.mission.changed != before and self.mode == Mode.AUTO:
            self._auto_seq = max(self.mission.current_seq, 1)
            self._auto_phase = ""
        if not replies and msg.get_type() != "MISSION_ACK":
            self._count_drop(f"unhandled:{msg.get_type()}")
        return replies

    def _on_manual_control(self, msg):
        self._gcs_seen(msg)

        def n(v):
            return max(-1.0, min(1.0, v / 1000.0))
        self._pilot = (n(msg.x), n(msg.y), max(0.0, min(1.0, msg.z / 1000.0)), n(msg.r), self.time_s)
        return []

    def _on_set_mode(self, msg):
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "SET_MODE without custom mode ignored")
            return [self._enc.command_ack_encode(11, mavlink.MAV_RESULT_DENIED, 0, 0, msg.get_srcSystem(),
                                                 msg.get_srcComponent())]
        try:
            self.set_mode(msg.custom_mode)
            result = mavlink.MAV_RESULT_ACCEPTED
        except CommandError as exc:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, exc.reason)
            result = exc.result
        # ArduPilot acks SET_MODE with command id 11 (MAVLINK_MSG_ID_SET_MODE)
        return [self._enc.command_ack_encode(11, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())]

    # ---- params
    def _param_value(self, name: str):
        spec = self.params.spec(name)
        return self._enc.param_value_encode(name.encode(), float(self.params[name]), PARAM_TYPE_ID[spec.ptype],
                                            len(self.params), self.params.index(name))

    def _on_param_request_list(self, msg):
        return [self._param_value(n) for n in self.params.names()]

    def _on_param_request_read(self, msg):
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode().rstrip("\x00")
        if msg.param_index >= 0 and not name:
            if msg.param_index >= len(self.params):
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param: no index {msg.param_index}")
                return []
            name = self.params.name_at(msg.param_index)
        elif msg.param_index >= 0 and msg.param_index < len(self.params) and name not in self.params:
            name = self.params.name_at(msg.param_index)
        if name not in self.params:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param: unknown {name}")
            self._count_drop("unknown_param")
            return []
        return [self._param_value(name)]

    def _on_param_set(self, msg):
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode().rstrip("\x00")
        if name not in self.params:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param: unknown {name}")
            self._count_drop("unknown_param")
            return []
        old = self.params[name]
        try:
            self.params.set(name, msg.param_value)
            self._param_changed(name)
        except ParamRejected as exc:
            self.params.set(name, old)          # refused by the table or by whoever applies it
            self._param_changed(name, reverted=True)
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param: {exc}")
        reply = self._param_value(name)
        self._queue(reply)        # ArduPilot announces the new value on every link
        return []

    def _param_changed(self, name: str, reverted: bool = False) -> None:
        """Apply a value set at run time. Raises ParamRejected if it cannot be applied (the
        caller puts the old value back and calls this again with ``reverted``)."""
        if name == "SIM_BATT_VOLTAGE" and not reverted:
            try:
                self.battery.set_open_circuit_voltage(self.params[name])
            except ValueError as exc:
                raise ParamRejected(f"{name}: {exc}") from None
            self.statustext(mavlink.MAV_SEVERITY_INFO, f"SIM: battery set to {self.params[name]:.2f}V")
        for hook in self.param_hooks:
            hook(name, self.params[name])
        if name.startswith(("ATC_", "PSC_", "WPNAV_", "ANGLE_MAX", "MOT_SPIN", "PILOT_ACC")):
            self.controller.gains = Gains.from_params(self.params)
            sp = self._new_shaper(self._shaper.pos)
            sp.vel = self._shaper.vel
            self._shaper = sp
        elif name == "SIM_GPS_NUMSATS":
            self.sensors.num_sats = self.params.int(name)

    # ---- commands
    def _on_command_long(self, msg):
        return self._command(msg, is_int=False)

    def _on_command_int(self, msg):
        return self._command(msg, is_int=True)

    def _command(self, msg, is_int: bool):
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        params = (msg.param1, msg.param2, msg.param3, msg.param4,
                  msg.x if is_int else msg.param5, msg.y if is_int else msg.param6,
                  msg.z if is_int else msg.param7)
        key = (src, msg.command, is_int, getattr(msg, "frame", None), tuple(
            "nan" if isinstance(v, float) and math.isnan(v) else v for v in params))
        now = self.time_s
        self._retry_cache = {k: v for k, v in self._retry_cache.items() if now - v[1] < RETRY_WINDOW_S}
        if not is_int and msg.confirmation > 0 and key in self._retry_cache:
            result = self._retry_cache[key][0]
            return [self._enc.command_ack_encode(msg.command, result, 0, 0, src[0], src[1])]
        try:
            extra = self._do_command(msg.command, params, msg, is_int)
            result = mavlink.MAV_RESULT_ACCEPTED
        except CommandError as exc:
            result = exc.result
            if not exc.reason.startswith("PreArm"):     # prearm reasons were sent by arm()
                self.statustext(mavlink.MAV_SEVERITY_WARNING, exc.reason)
            extra = []
        except (ValueError, OverflowError):              # NaN/inf where a whole number belongs
            result = mavlink.MAV_RESULT_DENIED
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Command {msg.command}: bad parameter")
            extra = []
        self._retry_cache[key] = (result, now)
        ack = self._enc.command_ack_encode(msg.command, result, 0, 0, src[0], src[1])
        return [ack] + (extra or [])

    def _do_command(self, cmd: int, prm: tuple, msg, is_int: bool) -> list:
        m = mavlink
        p1, p2, p3, p4, x, y, z = prm
        if cmd == m.MAV_CMD_COMPONENT_ARM_DISARM:
            forced = abs(p2 - FORCE_MAGIC) < 0.5
            if p1 == 1.0:
                self.arm(forced)
            elif p1 == 0.0:
                self.disarm("commanded", forced)
            else:
                raise CommandError(m.MAV_RESULT_DENIED, f"Arm: param1 must be 0 or 1, got {p1:g}")
            return []
        if cmd == m.MAV_CMD_DO_SET_MODE:
            if not int(p1) & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                raise CommandError(m.MAV_RESULT_DENIED, "Mode: base mode needs CUSTOM_MODE_ENABLED")
            self.set_mode(int(p2))
            return []
        if cmd == m.MAV_CMD_NAV_TAKEOFF:
            self.takeoff(float(z))
            return []
        if cmd == m.MAV_CMD_NAV_LAND:
            self.set_mode(Mode.LAND)
            return []
        if cmd == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.set_mode(Mode.RTL)
            return []
        if cmd == m.MAV_CMD_DO_REPOSITION:
            self._reposition(prm, msg, is_int)
            return []
        if cmd == m.MAV_CMD_DO_CHANGE_SPEED:
            if not (p2 > 0 and math.isfinite(p2)):
                raise CommandError(m.MAV_RESULT_DENIED, f"Change speed: {p2:g} m/s is not a speed")
            if int(p1) in (0, 1):
                self._shaper.speed_xy_m_s = min(p2, 20.0)
            elif int(p1) == 2:
                self._shaper.climb_m_s = min(p2, 10.0)
            elif int(p1) == 3:
                self._shaper.descent_m_s = min(p2, 5.0)
            else:
                raise CommandError(m.MAV_RESULT_DENIED, f"Change speed: unknown speed type {p1:g}")
            return []
        if cmd == m.MAV_CMD_MISSION_START:
            if len(self.mission.items) < 2:
                raise CommandError(m.MAV_RESULT_FAILED, "Mission start: no mission")
            if self.mode != Mode.AUTO:
                self.set_mode(Mode.AUTO)
            first = int(p1)
            if first > 0:
                self.mission.set_current(first)
            self._auto_seq = max(self.mission.current_seq, 1)
            self._auto_phase = ""
            return []
        if cmd == m.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not self.mission.set_current(int(p1)):
                raise CommandError(m.MAV_RESULT_DENIED, f"Mission: no item {int(p1)}")
            if self.mode == Mode.AUTO:
                self._auto_seq = self.mission.current_seq
                self._auto_phase = ""
            return [self._mission_current()]
        if cmd == m.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(int(p1))
        if cmd == m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return [self._autopilot_version()]
        if cmd == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._set_interval(int(p1), p2)
            return []
        if cmd == m.MAV_CMD_DO_SET_HOME:
            if p1 == 1.0:
                self.home_ned = self.est.position_ned_m.copy()
            else:
                lat, lon = (x / 1e7, y / 1e7) if is_int else (x, y)
                self.home_ned = np.array(self._to_ned_checked(lat, lon, z))
            self._queue(self._home_position())
            return []
        raise CommandError(m.MAV_RESULT_UNSUPPORTED, f"Unsupported command {cmd}")

    def _to_ned_checked(self, lat, lon, alt):
        try:
            return self.origin.to_ned(lat, lon, alt)
        except ValueError as exc:
            raise CommandError(mavlink.MAV_RESULT_DENIED, f"Bad location: {exc}") from None

    def _reposition(self, prm, msg, is_int):
        m = mavlink
        p1, p2, p3, p4, x, y, z = prm
        if not self.armed or self.land_complete:
            raise CommandError(m.MAV_RESULT_DENIED, "Reposition: not flying")
        frame = msg.frame if is_int else m.MAV_FRAME_GLOBAL_RELATIVE_ALT
        if frame not in (m.MAV_FRAME_GLOBAL, m.MAV_FRAME_GLOBAL_INT, m.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                         m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            raise CommandError(m.MAV_RESULT_DENIED, f"Reposition: unsupported frame {frame}")
        if is_int:
            lat, lon = x / 1e7, y / 1e7
        else:
            lat, lon = x, y
        if not math.isfinite(z):
            alt_amsl = self.origin.alt_amsl_m - self.est.position_ned_m[2]
        elif frame in (m.MAV_FRAME_GLOBAL, m.MAV_FRAME_GLOBAL_INT):
            alt_amsl = z
        else:
            alt_amsl = self.origin.alt_amsl_m - self.home_ned[2] + z
        if (is_int and x == 0 and y == 0) or (not is_int and (math.isnan(lat) or math.isnan(lon))):
            n, e = self.est.position_ned_m[0], self.est.position_ned_m[1]
            d = self.origin.to_ned(0 + self.origin.lat_deg, self.origin.lon_deg, alt_amsl)[2]
        else:
            n, e, d = self._to_ned_checked(lat, lon, alt_amsl)
        if self.mode != Mode.GUIDED:
            self.set_mode(Mode.GUIDED)
        if p1 > 0 and math.isfinite(p1):
            self._shaper.speed_xy_m_s = min(p1, 20.0)
        yaw = math.radians(p4) if math.isfinite(p4) else None
        self._set_guided(_GuidedTarget(kind="pos", pos=np.array([n, e, d]), yaw_rad=yaw))

    def _request_message(self, msg_id: int) -> list:
        names = {mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION",
                 mavlink.MAVLINK_MSG_ID_HOME_POSITION: "HOME_POSITION"}
        for name in self._builders:
            mid = getattr(mavlink, f"MAVLINK_MSG_ID_{name}", None)
            if mid is not None:
                names.setdefault(mid, name)
        name = names.get(msg_id)
        if name is None:
            raise CommandError(mavlink.MAV_RESULT_UNSUPPORTED, f"Request message: {msg_id} not supported")
        return [self._builders[name]()]

    def _set_interval(self, msg_id: int, interval_us: float) -> None:
        name = None
        for n in self._builders:
            if getattr(mavlink, f"MAVLINK_MSG_ID_{n}", None) == msg_id:
                name = n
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
        elif interval_us * 1e-6 < self.dt_s - 1e-12:
            raise CommandError(mavlink.MAV_RESULT_DENIED,
                               f"Message interval: {interval_us:g} us faster than the {self.loop_hz:g} Hz loop")
        else:
            self._interval_s[name] = interval_us * 1e-6
            self._next_due[name] = self.time_s

    # ---- guided targets
    def _ignored(self, what: str, why: str) -> None:
        self._count_drop(f"ignored:{what}")
        if self.time_s - self._ignored_last_text > 2.0:
            self._ignored_last_text = self.time_s
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"{what} ignored: {why}")

    def _on_set_position_target_local_ned(self, msg):
        self._position_target(msg, global_=False)
        return []

    def _on_set_position_target_global_int(self, msg):
        self._position_target(msg, global_=True)
        return []

    def _position_target(self, msg, global_: bool) -> None:
        m = mavlink
        what = "SET_POS_TARGET"
        if self.mode != Mode.GUIDED:
            return self._ignored(what, f"not in GUIDED ({self.mode.name})")
        if not self.armed or (self.land_complete and self._takeoff_z is None):
            return self._ignored(what, "not flying")
        tm = msg.type_mask
        frame_ = msg.coordinate_frame
        pos_ignore = tm & 0b111 == 0b111
        vel_ignore = tm & 0b111000 == 0b111000
        acc_ignore = tm & 0b111000000 == 0b111000000
        force = bool(tm & m.POSITION_TARGET_TYPEMASK_FORCE_SET)
        yaw_ignore = bool(tm & m.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
        rate_ignore = bool(tm & m.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
        partial = any(0 < (tm >> s) & 0b111 < 0b111 for s in (0, 3, 6))
        if partial or force:
            return self._ignored(what, f"type_mask 0x{tm:X} not supported")
        if pos_ignore and vel_ignore and acc_ignore:
            return self._ignored(what, f"type_mask 0x{tm:X} sets nothing")
        vals = [msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz, msg.yaw, msg.yaw_rate]
        pos = None
        if not pos_ignore:
            if global_:
                if frame_ not in (m.MAV_FRAME_GLOBAL, m.MAV_FRAME_GLOBAL_INT, m.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                     m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                    return self._ignored(what, f"frame {frame_} not supported")
                if not math.isfinite(msg.alt):
                    return self._stop(what)
                alt_amsl = msg.alt if frame_ in (m.MAV_FRAME_GLOBAL, m.MAV_FRAME_GLOBAL_INT) \
                    else self.origin.alt_amsl_m - self.home_ned[2] + msg.alt
                try:
                    pos = np.array(self.origin.to_ned(msg.lat_int / 1e7, msg.lon_int / 1e7, alt_amsl))
                except ValueError:
                    return self._ignored(what, "bad location")
            else:
                raw = np.array([msg.x, msg.y, msg.z], dtype=float)
                if not np.all(np.isfinite(raw)):
                    return self._stop(what)
                pos = self._local_to_ned(raw, frame_, offset=True)
                if pos is None:
                    return self._ignored(what, f"frame {frame_} not supported")
        used = []
        if not vel_ignore:
            used += vals[0:3]
        if not acc_ignore:
            used += vals[3:6]
        if not yaw_ignore:
            used.append(vals[6])
        if not rate_ignore:
            used.append(vals[7])
        if not all(math.isfinite(v) for v in used):
            return self._stop(what)
        frame = frame_
        vel = None if vel_ignore else self._local_to_ned(np.array(vals[0:3]), frame if not global_ else 1, offset=False)
        acc = None if acc_ignore else self._local_to_ned(np.array(vals[3:6]), frame if not global_ else 1, offset=False)
        if (not vel_ignore and vel is None) or (not acc_ignore and acc is None):
            return self._ignored(what, f"frame {frame} not supported")
        yaw = None if yaw_ignore else float(vals[6])
        rate = 0.0 if rate_ignore else float(vals[7])
        if pos is not None and vel is not None:
            kind = "posvel"
        elif pos is not None:
            kind = "pos"
        elif vel is not None:
            kind = "vel"
        else:
            kind = "accel"
        if kind == "pos" and self._takeoff_z is not None:
            self._takeoff_z = None
        self._set_guided(_GuidedTarget(kind=kind, pos=pos, vel=vel, accel=acc, yaw_rad=yaw, yaw_rate_rad_s=rate))

    def _local_to_ned(self, v: np.ndarray, frame: int, offset: bool) -> np.ndarray | None:
        m = mavlink
        yaw = self.yaw_rad
        c, s = math.cos(yaw), math.sin(yaw)
        if frame == m.MAV_FRAME_LOCAL_NED:
            return v.copy()
        if frame == m.MAV_FRAME_LOCAL_OFFSET_NED:
            return v + self.est.position_ned_m if offset else v.copy()
        if frame in (m.MAV_FRAME_BODY_NED, m.MAV_FRAME_BODY_OFFSET_NED, m.MAV_FRAME_BODY_FRD):
            # as ArduPilot: x forward / y right of the heading, positions relative to the vehicle
            r = np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])
            return r + self.est.position_ned_m if offset else r
        return None

    def _stop(self, what: str) -> None:
        self._ignored(what, "NaN in target: stopping")
        self._set_guided(_GuidedTarget(kind="stop"))

    def _on_set_attitude_target(self, msg):
        what = "SET_ATT_TARGET"
        if self.mode not in (Mode.GUIDED, Mode.GUIDED_NOGPS):
            self._ignored(what, f"not in GUIDED* ({self.mode.name})")
            return []
        if not self.armed:
            self._ignored(what, "not armed")
            return []
        tm = msg.type_mask
        att_ignore = bool(tm & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
        thr_ignore = bool(tm & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
        q = np.array(msg.q, dtype=float)
        if att_ignore:
            q = euler_to_quat(0.0, 0.0, self._hold_yaw) if self._guided is None or self._guided.q is None else self._guided.q
        elif not np.all(np.isfinite(q)) or abs(float(np.linalg.norm(q)) - 1.0) > 1e-3:
            self._ignored(what, "quaternion not unit length")
            self._set_guided(_GuidedTarget(kind="stop") if self.mode == Mode.GUIDED else
                             _GuidedTarget(kind="att", q=euler_to_quat(0, 0, self._hold_yaw), climb_rate_m_s=0.0))
            return []
        thrust = float(msg.thrust)
        if thr_ignore:
            thrust = 0.5
        if not math.isfinite(thrust) or not 0.0 <= thrust <= 1.0:
            self._ignored(what, f"thrust {thrust} outside 0..1")
            return []
        if self.params.int("GUID_OPTIONS") & 8 and not thr_ignore:
            target = _GuidedTarget(kind="att", q=q, thrust=thrust)
        else:
            p = self.params
            up, dn = p["PILOT_SPEED_UP"] / 100.0, (p["PILOT_SPEED_DN"] or p["PILOT_SPEED_UP"]) / 100.0
            climb = (thrust - 0.5) * 2.0 * (up if thrust >= 0.5 else dn)
            target = _GuidedTarget(kind="att", q=q, climb_rate_m_s=climb)
        if self.land_complete and target.thrust is None and (target.climb_rate_m_s or 0) <= 0:
            self._guided = None
            return []
        self._set_guided(target)
        return []

    # ------------------------------------------------------------------ telemetry out
    def _telemetry(self) -> None:
        for name, ticks in self._streams.items():
            if name in self._interval_s:
                continue
            if self.ticks % ticks == 0:
                self._queue(self._builders[name]())
        for name, interval in self._interval_s.items():
            if math.isinf(interval):
                continue
            due = self._next_due.get(name, self.time_s)
            if self.time_s + 1e-9 >= due:
                self._queue(self._builders[name]())
                self._next_due[name] = max(due + interval, self.time_s)

    def base_mode(self) -> int:
        m = mavlink
        b = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m.MAV_MODE_FLAG_STABILIZE_ENABLED | m.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.mode in (Mode.GUIDED, Mode.AUTO, Mode.RTL, Mode.GUIDED_NOGPS):
            b |= m.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            b |= m.MAV_MODE_FLAG_SAFETY_ARMED
        return b

    def _heartbeat(self):
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        if self.failsafe_gcs or self.failsafe_batt:
            status = mavlink.MAV_STATE_CRITICAL
        return self._enc.heartbeat_encode(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                          self.base_mode(), int(self.mode), status, 3)

    SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
               | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
               | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
               | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
               | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
               | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
               | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_PREARM_CHECK)

    def _sys_status(self):
        m = mavlink
        present = self.SENSORS
        health = present | m.MAV_SYS_STATUS_GEOFENCE     # no fence, so never breached (as ArduPilot)
        if self.sensors.gps_fix_type < 3:
            health &= ~m.MAV_SYS_STATUS_SENSOR_GPS
        if self.failsafe_batt:
            health &= ~m.MAV_SYS_STATUS_SENSOR_BATTERY
        if self.prearm_failures() and not self.armed:
            health &= ~m.MAV_SYS_STATUS_PREARM_CHECK
        r = self.battery.reading()
        remaining = int(max(0.0, min(100.0, 100.0 * (1 - r.consumed_mah / max(self.params["BATT_CAPACITY"], 1.0)))))
        errors = sum(self.dropped.values()) & 0xFFFF
        return self._enc.sys_status_encode(present, present, health, 200, int(r.voltage_v * 1000),
                                           int(r.current_a * 100), remaining, 0, errors, 0, 0, 0, 0)

    def _global_position_int(self):
        p = self.est.position_ned_m
        v = self.est.velocity_ned_m_s
        lat, lon, alt = self.origin.to_global(*p)
        hdg = int(round(math.degrees(self.yaw_rad) % 360.0 * 100)) % 36000
        return self._enc.global_position_int_encode(self.time_boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                    int(round(alt * 1000)), int(round(self.relative_alt_m() * 1000)),
                                                    int(round(v[0] * 100)), int(round(v[1] * 100)),
                                                    int(round(v[2] * 100)), hdg)

    def _local_position_ned(self):
        p, v = self.est.position_ned_m, self.est.velocity_ned_m_s
        return self._enc.local_position_ned_encode(self.time_boot_ms, *map(float, p), *map(float, v))

    def _attitude(self):
        r, pch, y = quat_to_euler(self.est.quaternion_wxyz)
        w = self.est.rates_frd_rad_s
        return self._enc.attitude_encode(self.time_boot_ms, r, pch, y, float(w[0]), float(w[1]), float(w[2]))

    def _gps_raw_int(self):
        p = self.gps_ned
        v = self.est.velocity_ned_m_s
        lat, lon, alt = self.origin.to_global(*p)
        fix = self.sensors.gps_fix_type
        gs = float(np.linalg.norm(v[:2]))
        cog = int(round(math.degrees(math.atan2(v[1], v[0])) % 360 * 100)) % 36000 if gs > 0.2 else 65535
        return self._enc.gps_raw_int_encode(int(self.time_s * 1e6), fix, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                            int(round(alt * 1000)), 70, 110, int(gs * 100), cog,
                                            self.sensors.num_sats, int(round(alt * 1000)), 500, 800, 100, 0, 0)

    def landed_state(self) -> int:
        m = mavlink
        if self.land_complete:
            return m.MAV_LANDED_STATE_ON_GROUND
        if self._takeoff_z is not None or (self.mode == Mode.AUTO and self._auto_seq < len(self.mission.items)
                                           and self.mission.items[self._auto_seq].command == m.MAV_CMD_NAV_TAKEOFF):
            return m.MAV_LANDED_STATE_TAKEOFF
        if self.mode == Mode.LAND or (self.mode == Mode.RTL and self._rtl_phase == "land") \
                or (self.mode == Mode.AUTO and self._auto_phase == "land"):
            return m.MAV_LANDED_STATE_LANDING
        return m.MAV_LANDED_STATE_IN_AIR

    def _extended_sys_state(self):
        return self._enc.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, self.landed_state())

    def _battery_status(self):
        r = self.battery.reading()
        cells = self.params.int("SIM_BATT_CELLS")
        per = int(r.voltage_v / cells * 1000)
        volts = [per] * min(cells, 10) + [65535] * (10 - min(cells, 10))
        cap = max(self.params["BATT_CAPACITY"], 1.0)
        remaining = int(max(0.0, min(100.0, 100.0 * (1 - r.consumed_mah / cap))))
        t_rem = int(max(cap - r.consumed_mah, 0) / 1000.0 / max(r.current_a, 0.1) * 3600)
        return self._enc.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                                               32767, volts, int(r.current_a * 100), int(r.consumed_mah),
                                               int(r.consumed_mah * r.voltage_v * 0.36), remaining, t_rem,
                                               mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL if self.failsafe_batt == 2 else
                                               mavlink.MAV_BATTERY_CHARGE_STATE_LOW if self.failsafe_batt else
                                               mavlink.MAV_BATTERY_CHARGE_STATE_OK)

    def _vfr_hud(self):
        v = self.est.velocity_ned_m_s
        gs = float(np.linalg.norm(v[:2]))
        _, _, alt = self.origin.to_global(*self.est.position_ned_m)
        hdg = int(round(math.degrees(self.yaw_rad) % 360)) % 360
        thr = int(round(100 * float(np.mean(self.throttle))))
        return self._enc.vfr_hud_encode(gs, gs, hdg, thr, alt, -float(v[2]))

    def _home_position(self):
        lat, lon, alt = self.origin.to_global(*self.home_ned)
        return self._enc.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                              *map(float, self.home_ned), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                              int(self.time_s * 1e6))

    def _mission_current(self):
        m = mavlink
        n = len(self.mission.items)
        if n == 0:
            state = m.MISSION_STATE_NO_MISSION
        elif self.mode == Mode.AUTO and self._auto_seq >= n:
            state = m.MISSION_STATE_COMPLETE
        elif self.mode == Mode.AUTO:
            state = m.MISSION_STATE_ACTIVE
        else:
            state = m.MISSION_STATE_NOT_STARTED
        return self._enc.mission_current_encode(self.mission.current_seq, n, state, 0)

    def _system_time(self):
        return self._enc.system_time_encode(0, self.time_boot_ms)

    def _autopilot_version(self):
        m = mavlink
        caps = (m.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | m.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | m.MAV_PROTOCOL_CAPABILITY_MISSION_INT | m.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | m.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | m.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | m.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT | m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | m.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
        a, b, c = FIRMWARE_VERSION
        ver = (a << 24) | (b << 16) | (c << 8) | m.FIRMWARE_VERSION_TYPE_OFFICIAL
        return self._enc.autopilot_version_encode(caps, ver, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x1209, 0x5741,
                                                  0x4D47_0001, [0] * 18)
