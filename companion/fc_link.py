"""What the companion knows about the flight controller and about its ground links.

The FC itself is one of the router's endpoints (``--fc tcp:127.0.0.1:5760``, a serial port
on the robot; :mod:`companion.links` picks the transport). This module turns the FC's
unprompted stream into the supervisor's inputs:

* :class:`FcMonitor` reads HEARTBEAT (armed flag, custom_mode), EXTENDED_SYS_STATE (landed
  state), BATTERY_STATUS / SYS_STATUS (remaining %, and the charge state that says the FC's
  battery failsafe triggered) and ATTITUDE (yaw) of the FC (1/1) into a
  frozen :class:`companion.supervisor.FcTelemetry`, and declares the link lost after
  ``timeout_s`` without an FC heartbeat (3 s, as MAVSDK does) -- a serial link never "closes",
  so heartbeats, not sockets, decide.
* :class:`HeartbeatWatch` does the same for scripts and ground stations (any heartbeat heard on
  a non-FC endpoint; lost after 5 s, ArduPilot's FS_GCS_TIMEOUT default).
* :func:`command_long` builds a COMMAND_LONG frame the companion sends to the FC.
"""

from __future__ import annotations

import math
from dataclasses import replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.supervisor import LANDED_UNDEFINED, FcTelemetry

MAV_MODE_FLAG_SAFETY_ARMED = 128
FC_LINK_TIMEOUT_S = 3.0
GCS_LINK_TIMEOUT_S = 5.0
_YAW_REPORT_RAD = math.radians(1.0)
# BATTERY_STATUS charge states that mean the FC's battery failsafe has triggered (ArduPilot
# reports LOW / CRITICAL with BATT_LOW_* / BATT_CRT_*)
_CHARGE_FAILSAFE = frozenset({mavlink.MAV_BATTERY_CHARGE_STATE_LOW, mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL,
                              mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY, mavlink.MAV_BATTERY_CHARGE_STATE_FAILED})


class FcMonitor:
    """FC telemetry and link state from the FC's messages.

    Args:
        fc_sysid, fc_compid: the FC's MAVLink id (1/1).
        timeout_s: link lost after this long without an FC heartbeat.
    """

    def __init__(self, fc_sysid: int = 1, fc_compid: int = 1, timeout_s: float = FC_LINK_TIMEOUT_S):
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be positive, got {timeout_s!r}")
        self.fc_sysid = fc_sysid
        self.fc_compid = fc_compid
        self.timeout_s = timeout_s
        self.telemetry: FcTelemetry | None = None
        self.link_up = False
        self.last_heartbeat_s: float | None = None
        self._reported: FcTelemetry | None = None
        self._from_sys_status = False   # battery from SYS_STATUS until a BATTERY_STATUS arrives

    def update(self, msg, now_s: float) -> bool:
        """Take one message; True when the telemetry changed in a way the supervisor must see
        (armed, mode, landed state, battery percent, or yaw by more than 1 degree)."""
        if msg.get_srcSystem() != self.fc_sysid or msg.get_srcComponent() != self.fc_compid:
            return False
        t = self.telemetry or FcTelemetry(armed=False)
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS:
                return False
            self.last_heartbeat_s = now_s
            t = replace(t, armed=bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED),
                        custom_mode=int(msg.custom_mode))
        elif mtype == "EXTENDED_SYS_STATE":
            t = replace(t, landed_state=int(msg.landed_state))
        elif mtype == "BATTERY_STATUS" and msg.id == 0:
            self._from_sys_status = False
            t = replace(t, battery_remaining_pct=None if msg.battery_remaining < 0
                        else float(msg.battery_remaining),
                        battery_failsafe=int(getattr(msg, "charge_state", 0)) in _CHARGE_FAILSAFE)
        elif mtype == "SYS_STATUS" and (t.battery_remaining_pct is None or self._from_sys_status):
            self._from_sys_status = True
            t = replace(t, battery_remaining_pct=None if msg.battery_remaining < 0
                        else float(msg.battery_remaining))
        elif mtype == "ATTITUDE":
            t = replace(t, yaw_rad=float(msg.yaw))
        else:
            return False
        self.telemetry = t
        return self._changed()

    def _changed(self) -> bool:
        t, r = self.telemetry, self._reported
        if t is None:
            return False
        if r is None or (t.armed, t.custom_mode, t.landed_state, t.battery_remaining_pct, t.battery_failsafe) != \
                (r.armed, r.custom_mode, r.landed_state, r.battery_remaining_pct, r.battery_failsafe) or \
                (t.yaw_rad is None) != (r.yaw_rad is None) or \
                (t.yaw_rad is not None and abs(math.remainder(t.yaw_rad - r.yaw_rad, 2 * math.pi)) > _YAW_REPORT_RAD):
            self._reported = t
            return True
        return False

    def check_link(self, now_s: float) -> bool | None:
        """New link state if it changed (True up, False lost), else None."""
        up = self.last_heartbeat_s is not None and now_s - self.last_heartbeat_s <= self.timeout_s
        if up != self.link_up:
            self.link_up = up
            return up
        return None

    def disconnected(self) -> None:
        """The FC endpoint's transport dropped: the link is lost now, not after the timeout."""
        self.last_heartbeat_s = None

    @property
    def landed_state(self) -> int:
        return self.telemetry.landed_state if self.telemetry else LANDED_UNDEFINED


class HeartbeatWatch:
    """Whether any script or ground station is heard (heartbeats on non-FC endpoints)."""

    def __init__(self, timeout_s: float = GCS_LINK_TIMEOUT_S):
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be positive, got {timeout_s!r}")
        self.timeout_s = timeout_s
        self.last_s: float | None = None
        self.link_up = False
        self.heard: set[tuple[int, int]] = set()

    def heartbeat(self, sysid: int, compid: int, now_s: float) -> None:
        self.heard.add((sysid, compid))
        self.last_s = now_s

    def check_link(self, now_s: float) -> bool | None:
        """New link state if it changed; None before anyone was ever heard or if unchanged."""
        if self.last_s is None:
            return None
        up = now_s - self.last_s <= self.timeout_s
        if up != self.link_up:
            self.link_up = up
            return up
        return None


def command_long(mav: mavlink.MAVLink, command: int, params: tuple[float, ...],
                 target_system: int = 1, target_component: int = 1) -> tuple[bytes, object]:
    """Encode a COMMAND_LONG from ``mav``'s id; returns (frame, message).

    Raises:
        ValueError: not exactly 7 params.
    """
    if len(params) != 7:
        raise ValueError(f"COMMAND_LONG takes 7 params, got {len(params)}")
    msg = mav.command_long_encode(target_system, target_component, command, 0, *params)
    return msg.pack(mav), msg
