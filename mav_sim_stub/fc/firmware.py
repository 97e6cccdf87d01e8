"""The ArduCopter-like firmware: one FC loop, the state the concerns share, the public API.

:class:`FlightController` is stepped with a fixed ``dt_s`` (1 / SCHED_LOOP_RATE) by whichever
runner owns time. One loop, in ArduCopter's order (its fast loop and scheduler): read the
vehicle's truth through :class:`~.sensors.Sensors` and the position source (:mod:`.extnav`),
the battery, the land detector (:mod:`.land_detector`), the failsafes (:mod:`.failsafes`), the
current flight mode (:mod:`.mode` and one ``mode_*`` module per mode, one object each) and the :mod:`.control` cascade, the
motors, the mission protocol's timers and the telemetry streams (:mod:`.telemetry`).

MAVLink comes in as pymavlink message objects through :meth:`FlightController.handle`
(:mod:`.gcs_mavlink`, :mod:`.commands`, :mod:`.params_protocol`), which returns the direct
replies (COMMAND_ACK, PARAM_VALUE, mission protocol); telemetry, STATUSTEXTs and other
unprompted messages are drained with :meth:`FlightController.outgoing`.

The concerns are cut as ArduCopter's source is, so each can be read beside its counterpart:

============================  ===========================================================
module                        ArduCopter
============================  ===========================================================
``firmware``                  ``Copter.cpp`` (loop), ``mode.cpp`` (``set_mode``)
``mode``, ``mode_*``            ``mode.cpp``, ``mode_*.cpp``
``land_detector``             ``land_detector.cpp``
``failsafes``                 ``events.cpp``, ``failsafe.cpp``
``arming``                    ``AP_Arming_Copter``, ``motors.cpp`` (auto disarm)
``gcs_mavlink``, ``commands`` ``GCS_Mavlink.cpp`` (messages, commands)
``params_protocol``           ``GCS_Param.cpp``
``telemetry``                 GCS stream scheduling and ``send_*``
``extnav``                    EK3_SRC1_POSXY / AP_VisualOdom
``control``                   AC_PosControl / AC_AttitudeControl / the motor mixer
============================  ===========================================================
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from foundation.ardupilot import LandedState
from foundation.quat import euler_frd
from foundation.units import GRAVITY_M_S2
from mav_sim_stub.fc import hover_learn
from mav_sim_stub.fc.arming import Arming
from mav_sim_stub.fc.battery import BatteryModel
from mav_sim_stub.fc.control import Airframe, CascadeController, Gains
from mav_sim_stub.fc.errors import CommandError
from mav_sim_stub.fc.extnav import POSXY_EXTNAV, ExternalNav
from mav_sim_stub.fc.failsafes import Failsafes
from mav_sim_stub.fc.gcs_mavlink import GcsMavlink
from mav_sim_stub.fc.geo import GeoOrigin
from mav_sim_stub.fc.land_detector import LandDetector
from mav_sim_stub.fc.mission import MissionProtocol
from mav_sim_stub.fc.mode import FlightMode, Mode
from mav_sim_stub.fc.mode_althold import ModeAltHold
from mav_sim_stub.fc.mode_auto import ModeAuto
from mav_sim_stub.fc.mode_brake import ModeBrake
from mav_sim_stub.fc.mode_guided import ModeGuided, ModeGuidedNoGPS
from mav_sim_stub.fc.mode_land import ModeLand
from mav_sim_stub.fc.mode_loiter import ModeLoiter
from mav_sim_stub.fc.mode_rtl import ModeRTL
from mav_sim_stub.fc.mode_stabilize import ModeStabilize
from mav_sim_stub.fc.params_store import FcParams
from mav_sim_stub.fc.pos_control import PosControl
from mav_sim_stub.fc.sensors import Estimate, Sensors
from mav_sim_stub.fc.telemetry import FIRMWARE_VERSION, Telemetry

PILOT_TIMEOUT_S = 1.0
TAKEOFF_MODES = (Mode.GUIDED,)
# one class per mode number the stub flies (ArduCopter's Copter::mode_from_mode_num)
MODE_CLASSES: tuple[type[FlightMode], ...] = (
    ModeStabilize, ModeAltHold, ModeAuto, ModeGuided, ModeLoiter, ModeRTL, ModeLand, ModeBrake, ModeGuidedNoGPS,
)

__all__ = ["CommandError", "FlightController", "Mode"]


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

    Shared navigation state (ArduCopter's ``pos_control`` / ``wp_nav`` targets), which the
    modes, arming and commands hand to each other: ``pos_control`` (the position controller's
    kinematic target, :mod:`.pos_control`), ``hold_pos`` / ``hold_yaw`` (the position and heading
    a mode holds, NED m and rad; a mode entered holds its stopping point),
    ``takeoff_z`` (NED z of a takeoff in progress, or None).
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
        if p.int("MOT_HOVER_LEARN") != hover_learn.LEARN_OFF:
            self.controller.mass_kg = self._hover_mass_kg()     # what the learnt hover throttle says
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
        self.mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        self._outbox: deque = deque()
        self.dropped: dict[str, int] = {}
        # time and state
        self.time_s = 0.0
        self.ticks = 0
        self.armed = False
        self.est: Estimate = self.sensors.estimate(vehicle.state())
        self.gps_ned = self.est.position_ned_m.copy()     # the GPS sensor, whatever the EKF uses
        self.extnav = ExternalNav(self.est.position_ned_m, self.count_drop)
        self.est = self.extnav.position_source(self.est, 0.0, self.uses_extnav)
        self.home_ned = self.est.position_ned_m.copy()
        self.throttle = np.zeros(self.airframe.rotor_count)
        self.collective_n = 0.0         # what the cascade asked of the rotors together, N
        self.thrust_direct = False      # the running setpoint sets the thrust itself
        self._pilot: tuple[float, float, float, float, float] | None = None   # x, y, z, r, time
        # shared navigation state
        self.pos_control = self.new_pos_control(self.est.position_ned_m)
        self.hold_pos = self.est.position_ned_m.copy()
        self.hold_yaw = euler_frd(self.est.quaternion_wxyz)[2]
        self.takeoff_z: float | None = None
        # the concerns
        self.modes: dict[Mode, FlightMode] = {cls.number: cls(self) for cls in MODE_CLASSES}
        self.flightmode: FlightMode = self.modes[Mode.STABILIZE]
        self.land_detector = LandDetector(self, self.est.feet_in_contact)
        self.failsafes = Failsafes(self)
        self.arming = Arming(self)
        self.telemetry = Telemetry(self, telemetry_hz)
        self.gcs = GcsMavlink(self)
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"ArduCopter V{'.'.join(map(str, FIRMWARE_VERSION))} (MorphoGear stub)")

    # ------------------------------------------------------------------ state others read
    @property
    def mode(self) -> Mode:
        return self.flightmode.number

    @property
    def land_complete(self) -> bool:
        return self.land_detector.land_complete

    @property
    def touchdown_speed_m_s(self) -> float | None:
        """Vertical speed (down-positive) at the first touch of the latest landing."""
        return self.land_detector.touchdown_speed_m_s

    @property
    def failsafe_gcs(self) -> bool:
        return self.failsafes.gcs

    @property
    def failsafe_batt(self) -> int:
        """0 none, 1 low, 2 critical."""
        return self.failsafes.battery

    @property
    def extnav_time_s(self) -> float | None:
        return self.extnav.time_s

    @property
    def extnav_received(self) -> int:
        return self.extnav.received

    @property
    def extnav_resets(self) -> int:
        return self.extnav.resets

    @property
    def extnav_ignored(self) -> int:
        return self.extnav.ignored

    @property
    def time_boot_ms(self) -> int:
        return int(self.time_s * 1000) & 0xFFFFFFFF

    @property
    def yaw_rad(self) -> float:
        return euler_frd(self.est.quaternion_wxyz)[2]

    def relative_alt_m(self) -> float:
        """Height above home, m."""
        return float(self.home_ned[2] - self.est.position_ned_m[2])

    def landed_state(self) -> int:
        """MAV_LANDED_STATE, as EXTENDED_SYS_STATE reports it."""
        if self.land_complete:
            return LandedState.ON_GROUND
        if self.takeoff_z is not None or self.flightmode.is_taking_off():
            return LandedState.TAKEOFF
        if self.flightmode.is_landing():
            return LandedState.LANDING
        return LandedState.IN_AIR

    # ------------------------------------------------------------------ messages out
    def statustext(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (truncated to MAVLink's 50 characters, which is the field size)."""
        self._outbox.append((self.mav.statustext_encode(severity, text.encode()[:50]), None))

    def queue(self, msg, dest=None) -> None:
        """Queue a message for :meth:`outgoing` (``dest`` None: every link)."""
        self._outbox.append((msg, dest))

    def outgoing(self) -> list:
        """Drain queued messages: list of (message, destination or None for every link)."""
        out = list(self._outbox)
        self._outbox.clear()
        return out

    def count_drop(self, key: str) -> None:
        """Count a message not taken, by reason (SYS_STATUS reports the total as errors)."""
        self.dropped[key] = self.dropped.get(key, 0) + 1

    # ------------------------------------------------------------------ the loop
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
        self.gps_ned = est.position_ned_m           # estimates are never changed in place
        est = self.extnav.position_source(est, dt_s, self.uses_extnav)
        self.est = est
        self.battery.step(dt_s, self.vehicle.rotor_thrust_n())
        self.land_detector.update(est, dt_s)
        self.failsafes.update(dt_s)
        throttle = self._run_mode(est, dt_s)
        self.throttle = throttle
        self.vehicle.set_motor_throttle(throttle)
        for m in self.mission.step(self.time_s):
            self.queue(m)
        self.telemetry.step(self.ticks, self.time_s)

    def _run_mode(self, est: Estimate, dt_s: float) -> np.ndarray:
        n = self.airframe.rotor_count
        if not self.armed:
            self.controller.reset()
            self.collective_n, self.thrust_direct = 0.0, False
            return np.zeros(n)
        sp = self.flightmode.run(est, dt_s)
        if sp is None:   # landed and idle
            self.controller.reset()
            self.pos_control.reset(est.position_ned_m)
            self.collective_n, self.thrust_direct = 0.0, False
            self.arming.idle_on_ground(dt_s)
            return np.full(n, self.params["MOT_SPIN_ARM"])
        self.arming.idle_s = 0.0
        cmd = self.controller.step(est, sp, dt_s)
        self.collective_n = cmd.collective_n
        self.thrust_direct = sp.thrust_fraction is not None
        self._learn_hover(est, sp, dt_s)
        return cmd.throttle            # within MOT_SPIN_MIN..1: the mixer keeps it there

    # ------------------------------------------------------------------ hover throttle
    def _hover_mass_kg(self) -> float:
        """The mass MOT_THST_HOVER implies (kg): hover thrust fraction x all rotors' thrust / g."""
        af = self.airframe
        return self.params["MOT_THST_HOVER"] * af.rotor_count * af.max_thrust_n / GRAVITY_M_S2

    def _learn_hover(self, est: Estimate, sp, dt_s: float) -> None:
        """MOT_HOVER_LEARN: the hover throttle follows the throttle flown in a steady hover
        (:mod:`mav_sim_stub.fc.hover_learn`), and the cascade's mass with it."""
        if self.params.int("MOT_HOVER_LEARN") == hover_learn.LEARN_OFF:
            return
        roll, pitch, _ = euler_frd(est.quaternion_wxyz)
        asked = sp.climb_rate_m_s if sp.climb_rate_m_s is not None else (
            -float(sp.velocity_ned_m_s[2]) if sp.velocity_ned_m_s is not None else 0.0)
        if not hover_learn.hovering(self.armed, self.land_complete, sp.thrust_fraction is not None, asked,
                                    -float(est.velocity_ned_m_s[2]), roll, pitch):
            return
        af = self.airframe
        throttle = self.collective_n / (af.rotor_count * af.max_thrust_n)
        self.params.set("MOT_THST_HOVER", hover_learn.learn(self.params["MOT_THST_HOVER"], throttle, dt_s))
        self.controller.mass_kg = self._hover_mass_kg()

    # ------------------------------------------------------------------ position source
    @property
    def uses_extnav(self) -> bool:
        return self.params.int("EK3_SRC1_POSXY") == POSXY_EXTNAV

    def extnav_fresh(self) -> bool:
        return self.extnav.fresh(self.time_s)

    def position_ok(self) -> bool:
        """A horizontal position estimate the position modes can use: a 3D GPS fix with the GPS
        as source, or fresh ExternalNav with ExternalNav as source."""
        return self.extnav_fresh() if self.uses_extnav else self.sensors.gps_fix_type >= 3

    # ------------------------------------------------------------------ pilot input
    def set_pilot(self, pitch: float, roll: float, throttle: float, yaw: float) -> None:
        """MANUAL_CONTROL sticks: pitch, roll, yaw -1..1, throttle 0..1."""
        self._pilot = (pitch, roll, throttle, yaw, self.time_s)

    def pilot_input(self) -> tuple[float, float, float, float] | None:
        """(pitch, roll, throttle 0..1, yaw) from MANUAL_CONTROL, or None (sticks centred: no
        input for PILOT_TIMEOUT_S)."""
        if self._pilot is None or self.time_s - self._pilot[4] > PILOT_TIMEOUT_S:
            return None
        x, y, z, r, _ = self._pilot
        return x, y, z, r

    # ------------------------------------------------------------------ arming, modes
    def prearm_failures(self) -> list[str]:
        """Reasons arming would be refused now ("PreArm: ..."), empty if none."""
        return self.arming.prearm_failures()

    def arm(self, forced: bool = False) -> None:
        """Raises CommandError(DENIED) with the failed check as its reason."""
        self.arming.arm(forced)

    def disarm(self, why: str = "", forced: bool = False) -> None:
        """Raises CommandError(DENIED) when flying and not forced."""
        self.arming.disarm(why, forced)

    def set_land_complete(self, landed: bool) -> None:
        """Set the landed state (a mode taking off clears it)."""
        self.land_detector.set_landed(landed)

    def set_mode(self, mode: int) -> None:
        """Enter a mode (ArduCopter's ``Copter::set_mode``). Raises CommandError(DENIED /
        UNSUPPORTED) with the reason; a refused mode changes nothing."""
        try:
            number = Mode(int(mode))
        except ValueError:
            raise CommandError(mavlink.MAV_RESULT_UNSUPPORTED, f"Mode change to {mode} failed: unknown mode") from None
        if number == self.mode:
            return
        new = self.modes[number]
        if new.requires_position and not self.position_ok():
            raise CommandError(mavlink.MAV_RESULT_DENIED, f"Mode change to {number.name} failed: requires position")
        new.check_enter()
        est = self.est
        self.flightmode = new
        self.takeoff_z = None
        # as ArduCopter's modes start their position controller: the target from where the
        # vehicle is, at its velocity, holding where it can stop (get_stopping_point_xy/z)
        here = est.position_ned_m.copy()
        self.pos_control.reset(here, est.velocity_ned_m_s)
        self.hold_pos = self.pos_control.stopping_point(here, est.velocity_ned_m_s)
        self.hold_yaw = self.yaw_rad
        new.enter()
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"Mode {number.name}")

    def takeoff(self, alt_m: float) -> None:
        """Guided takeoff to alt_m above home. Raises CommandError(FAILED) with the reason."""
        if not math.isfinite(alt_m):
            raise CommandError(mavlink.MAV_RESULT_DENIED, "Takeoff: altitude not a number")
        if self.mode not in TAKEOFF_MODES:
            raise CommandError(mavlink.MAV_RESULT_FAILED, f"Takeoff: not in GUIDED ({self.mode.name})")
        self.flightmode.user_takeoff(alt_m)

    def new_pos_control(self, pos) -> PosControl:
        """A position controller target at ``pos`` with the WPNAV_* / PILOT_ACCEL_Z limits and
        the PSC_POS*_P gains."""
        p = self.params
        return PosControl(pos, p["WPNAV_SPEED"] / 100.0, p["WPNAV_SPEED_UP"] / 100.0, p["WPNAV_SPEED_DN"] / 100.0,
                          p["WPNAV_ACCEL"] / 100.0, p["PILOT_ACCEL_Z"] / 100.0, p["PSC_POSXY_P"], p["PSC_POSZ_P"])

    # ------------------------------------------------------------------ MAVLink in
    def handle(self, msg, link=None) -> list:
        """Process one received message; returns the direct replies (to the sender's link).

        Never raises for bad content: refusals become acks/STATUSTEXTs, and messages the stub
        does not handle are counted in :attr:`dropped`.
        """
        return self.gcs.handle(msg)
