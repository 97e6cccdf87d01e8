"""Incoming MAVLink (ArduCopter ``GCS_Mavlink.cpp`` handle_message): what each message does.

:meth:`GcsMavlink.handle` never raises for bad content: refusals become acks or STATUSTEXTs,
and messages the stub does not take are counted in the firmware's ``dropped`` (by reason), which
SYS_STATUS reports as errors. Messages addressed to another system or component (the
companion's own commands) are not the FC's. Handled here, beside the command, parameter and
mission protocols it hands on to:

* HEARTBEAT and MANUAL_CONTROL from SYSID_MYGCS feed the GCS failsafe (only the sender's system
  id counts, not its component or type; ArduPilot also counts RC_CHANNELS_OVERRIDE, which the
  stub does not take); MANUAL_CONTROL is the pilot's sticks for STABILIZE, ALT_HOLD, LOITER.
* SET_MODE (custom mode only), acked as ArduPilot does with command id 11.
* VISION_POSITION_ESTIMATE, ODOMETRY, ATT_POS_MOCAP: ExternalNav (:mod:`.extnav`).
* SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT (GUIDED, flying): ArduPilot's type-mask rules
  (position, velocity, acceleration each all-or-nothing; FORCE_SET refused), local, offset and
  body frames; a NaN in a used field stops the vehicle.
* SET_ATTITUDE_TARGET (GUIDED or GUIDED_NOGPS, armed): a unit quaternion (else the vehicle
  stops); thrust 0..1 is a climb-rate demand (0.5 holds, PILOT_SPEED_UP / _DN at the ends)
  unless GUID_OPTIONS bit 3 makes it a direct thrust fraction.

A target refused is counted and explained by a STATUSTEXT at most every :data:`IGNORED_TEXT_S`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from foundation.ardupilot import thrust_is_thrust
from foundation.quat import euler_to_quat
from mav_sim_stub.fc.commands import GLOBAL_FRAMES, RELATIVE_FRAMES, CommandHandler
from mav_sim_stub.fc.errors import CommandError
from mav_sim_stub.fc.mode import Mode
from mav_sim_stub.fc.mode_guided import GuidedTarget
from mav_sim_stub.fc.params_protocol import ParamProtocol

if TYPE_CHECKING:
    from mav_sim_stub.fc.firmware import FlightController

IGNORED_TEXT_S = 2.0
SET_MODE_ACK_ID = 11            # ArduPilot acks SET_MODE with command id 11 (MAVLINK_MSG_ID_SET_MODE)
GUIDED_MODES = (Mode.GUIDED, Mode.GUIDED_NOGPS)
QUATERNION_TOLERANCE = 1e-3


class GcsMavlink:
    """Message dispatch for one firmware."""

    def __init__(self, fc: FlightController):
        self.fc = fc
        self.commands = CommandHandler(fc)
        self.params = ParamProtocol(fc)
        self._ignored_last_text = -1e9
        self._handlers = {
            "HEARTBEAT": self._heartbeat, "MANUAL_CONTROL": self._manual_control, "SET_MODE": self._set_mode,
            "COMMAND_LONG": lambda msg: self.commands.handle(msg, is_int=False),
            "COMMAND_INT": lambda msg: self.commands.handle(msg, is_int=True),
            "PARAM_REQUEST_LIST": self.params.request_list, "PARAM_REQUEST_READ": self.params.request_read,
            "PARAM_SET": self.params.set,
            "VISION_POSITION_ESTIMATE": self._extnav("vision_position_estimate"),
            "ODOMETRY": self._extnav("odometry"), "ATT_POS_MOCAP": self._extnav("att_pos_mocap"),
            "SET_POSITION_TARGET_LOCAL_NED": lambda msg: self._position_target(msg, global_=False),
            "SET_POSITION_TARGET_GLOBAL_INT": lambda msg: self._position_target(msg, global_=True),
            "SET_ATTITUDE_TARGET": self._attitude_target,
        }

    def handle(self, msg) -> list:
        """Process one received message; returns the direct replies (to the sender's link)."""
        fc = self.fc
        t = msg.get_type()
        if t == "BAD_DATA":
            fc.count_drop("bad_data")
            return []
        tsys = getattr(msg, "target_system", None)
        tcomp = getattr(msg, "target_component", None)
        if tsys not in (None, 0, fc.sysid) or tcomp not in (None, 0, fc.compid):
            fc.count_drop("for_other_component")   # e.g. the companion's own commands
            return []
        handler = self._handlers.get(t)
        if handler is None:
            if t.startswith("MISSION_"):
                return self._mission(msg)
            fc.count_drop(f"unhandled:{t}")
            return []
        return handler(msg) or []

    # -- ground station, pilot, mode
    def _gcs_seen(self, msg) -> None:
        """ArduPilot's sysid_myggcs_seen: traffic from SYSID_MYGCS."""
        fc = self.fc
        if msg.get_srcSystem() == fc.params.int("SYSID_MYGCS"):
            fc.failsafes.gcs_heard(fc.time_s)

    def _heartbeat(self, msg):
        self._gcs_seen(msg)
        return []

    def _manual_control(self, msg):
        self._gcs_seen(msg)

        def n(v):
            return max(-1.0, min(1.0, v / 1000.0))
        self.fc.set_pilot(n(msg.x), n(msg.y), max(0.0, min(1.0, msg.z / 1000.0)), n(msg.r))
        return []

    def _set_mode(self, msg):
        fc = self.fc
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            fc.statustext(mavlink.MAV_SEVERITY_WARNING, "SET_MODE without custom mode ignored")
            return [fc.mav.command_ack_encode(SET_MODE_ACK_ID, mavlink.MAV_RESULT_DENIED, 0, 0, *src)]
        try:
            fc.set_mode(msg.custom_mode)
            result = mavlink.MAV_RESULT_ACCEPTED
        except CommandError as exc:
            fc.statustext(mavlink.MAV_SEVERITY_WARNING, exc.reason)
            result = exc.result
        return [fc.mav.command_ack_encode(SET_MODE_ACK_ID, result, 0, 0, *src)]

    # -- mission protocol
    def _mission(self, msg):
        fc = self.fc
        auto = fc.modes[Mode.AUTO]
        if msg.get_type() == "MISSION_SET_CURRENT":
            if not fc.mission.set_current(msg.seq):
                fc.statustext(mavlink.MAV_SEVERITY_WARNING, f"Mission: no item {msg.seq}")
                return []
            if fc.mode == Mode.AUTO:
                auto.restart(fc.mission.current_seq)
            return [fc.telemetry.mission_current()]
        before = fc.mission.changed
        flying_auto = fc.mode == Mode.AUTO and fc.armed
        replies = fc.mission.handle(msg, fc.time_s, flying_auto)
        if fc.mission.last_error:
            fc.statustext(mavlink.MAV_SEVERITY_WARNING, fc.mission.last_error)
            fc.mission.last_error = None
        if fc.mission.changed != before and fc.mode == Mode.AUTO:
            auto.restart(max(fc.mission.current_seq, 1))
        if not replies and msg.get_type() != "MISSION_ACK":
            fc.count_drop(f"unhandled:{msg.get_type()}")
        return replies

    # -- ExternalNav
    def _extnav(self, method: str):
        def take(msg):
            fc = self.fc
            getattr(fc.extnav, method)(msg, fc.time_s, fc.params.int("VISO_TYPE") != 0)
            return []
        return take

    # -- guided targets
    def _ignored(self, what: str, why: str) -> None:
        fc = self.fc
        fc.count_drop(f"ignored:{what}")
        if fc.time_s - self._ignored_last_text > IGNORED_TEXT_S:
            self._ignored_last_text = fc.time_s
            fc.statustext(mavlink.MAV_SEVERITY_WARNING, f"{what} ignored: {why}")

    def _stop(self, what: str) -> None:
        self._ignored(what, "NaN in target: stopping")
        self.fc.modes[Mode.GUIDED].set_target(GuidedTarget(kind="stop"))

    def _position_target(self, msg, global_: bool) -> list:
        fc = self.fc
        m = mavlink
        what = "SET_POS_TARGET"
        if fc.mode != Mode.GUIDED:
            self._ignored(what, f"not in GUIDED ({fc.mode.name})")
            return []
        if not fc.armed or (fc.land_complete and fc.takeoff_z is None):
            self._ignored(what, "not flying")
            return []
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
            self._ignored(what, f"type_mask 0x{tm:X} not supported")
            return []
        if pos_ignore and vel_ignore and acc_ignore:
            self._ignored(what, f"type_mask 0x{tm:X} sets nothing")
            return []
        vals = [msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz, msg.yaw, msg.yaw_rate]
        pos = None
        if not pos_ignore:
            if global_:
                if frame_ not in GLOBAL_FRAMES + RELATIVE_FRAMES:
                    self._ignored(what, f"frame {frame_} not supported")
                    return []
                if not math.isfinite(msg.alt):
                    self._stop(what)
                    return []
                alt_amsl = msg.alt if frame_ in GLOBAL_FRAMES else fc.origin.alt_amsl_m - fc.home_ned[2] + msg.alt
                try:
                    pos = np.array(fc.origin.to_ned(msg.lat_int / 1e7, msg.lon_int / 1e7, alt_amsl))
                except ValueError:
                    self._ignored(what, "bad location")
                    return []
            else:
                raw = np.array([msg.x, msg.y, msg.z], dtype=float)
                if not np.all(np.isfinite(raw)):
                    self._stop(what)
                    return []
                pos = self._local_to_ned(raw, frame_, offset=True)
                if pos is None:
                    self._ignored(what, f"frame {frame_} not supported")
                    return []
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
            self._stop(what)
            return []
        vframe = m.MAV_FRAME_LOCAL_NED if global_ else frame_
        vel = None if vel_ignore else self._local_to_ned(np.array(vals[0:3]), vframe, offset=False)
        acc = None if acc_ignore else self._local_to_ned(np.array(vals[3:6]), vframe, offset=False)
        if (not vel_ignore and vel is None) or (not acc_ignore and acc is None):
            self._ignored(what, f"frame {frame_} not supported")
            return []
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
        if kind == "pos" and fc.takeoff_z is not None:
            fc.takeoff_z = None
        fc.flightmode.set_target(GuidedTarget(kind=kind, pos=pos, vel=vel, accel=acc, yaw_rad=yaw,
                                              yaw_rate_rad_s=rate))
        return []

    def _local_to_ned(self, v: np.ndarray, frame: int, offset: bool) -> np.ndarray | None:
        """A vector in a local frame as NED (positions relative to the vehicle for the offset and
        body frames, as ArduPilot: body x forward / y right of the heading); None: unsupported."""
        fc = self.fc
        m = mavlink
        if frame == m.MAV_FRAME_LOCAL_NED:
            return v.copy()
        if frame == m.MAV_FRAME_LOCAL_OFFSET_NED:
            return v + fc.est.position_ned_m if offset else v.copy()
        if frame in (m.MAV_FRAME_BODY_NED, m.MAV_FRAME_BODY_OFFSET_NED, m.MAV_FRAME_BODY_FRD):
            yaw = fc.yaw_rad
            c, s = math.cos(yaw), math.sin(yaw)
            r = np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])
            return r + fc.est.position_ned_m if offset else r
        return None

    def _attitude_target(self, msg) -> list:
        fc = self.fc
        what = "SET_ATT_TARGET"
        if fc.mode not in GUIDED_MODES:
            self._ignored(what, f"not in GUIDED* ({fc.mode.name})")
            return []
        if not fc.armed:
            self._ignored(what, "not armed")
            return []
        guided = fc.flightmode
        tm = msg.type_mask
        att_ignore = bool(tm & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
        thr_ignore = bool(tm & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
        q = np.array(msg.q, dtype=float)
        if att_ignore:
            q = euler_to_quat(0.0, 0.0, fc.hold_yaw) if guided.target is None or guided.target.q is None \
                else guided.target.q
        elif not np.all(np.isfinite(q)) or abs(float(np.linalg.norm(q)) - 1.0) > QUATERNION_TOLERANCE:
            self._ignored(what, "quaternion not unit length")
            guided.set_target(GuidedTarget(kind="stop") if fc.mode == Mode.GUIDED else
                              GuidedTarget(kind="att", q=euler_to_quat(0, 0, fc.hold_yaw), climb_rate_m_s=0.0))
            return []
        thrust = float(msg.thrust)
        if thr_ignore:
            thrust = 0.5
        if not math.isfinite(thrust) or not 0.0 <= thrust <= 1.0:
            self._ignored(what, f"thrust {thrust} outside 0..1")
            return []
        if thrust_is_thrust(fc.params.int("GUID_OPTIONS")) and not thr_ignore:
            target = GuidedTarget(kind="att", q=q, thrust=thrust)
        else:
            p = fc.params
            up, dn = p["PILOT_SPEED_UP"] / 100.0, (p["PILOT_SPEED_DN"] or p["PILOT_SPEED_UP"]) / 100.0
            climb = (thrust - 0.5) * 2.0 * (up if thrust >= 0.5 else dn)
            target = GuidedTarget(kind="att", q=q, climb_rate_m_s=climb)
        if fc.land_complete and target.thrust is None and (target.climb_rate_m_s or 0) <= 0:
            guided.clear_target()
            return []
        guided.set_target(target)
        return []
