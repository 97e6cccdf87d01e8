"""Failsafes (ArduCopter ``events.cpp`` / ``failsafe.cpp`` and AP_BattMonitor's failsafe): the
ground-station heartbeat and the battery.

GCS failsafe (FS_GCS_ENABLE, FS_GCS_TIMEOUT), as ArduCopter's ``failsafe_gcs_check`` /
``failsafe_gcs_on_event``: off until SYSID_MYGCS was heard once (heartbeats of any MAV_TYPE and
MANUAL_CONTROL count, by system id); checked armed or not (disarmed it is only announced);
landed and armed it disarms; otherwise FS_GCS_ENABLE picks the action: 2 in AUTO continues the
mission, 4 (SmartRTL or land) and 5 LAND (the stub has no SmartRTL), 7 BRAKE, the rest RTL.
A heartbeat again clears it ("GCS Failsafe Cleared").

Battery failsafe: low below BATT_LOW_VOLT for BATT_LOW_TIMER s or under BATT_LOW_MAH left,
critical likewise with BATT_CRT_*; each level is announced once and runs BATT_FS_LOW_ACT /
BATT_FS_CRT_ACT (1 and 4 LAND, others RTL, 0 nothing) in the air, or disarms on the ground.

A failsafe's mode falls back to LAND when refused (ArduCopter's ``set_mode_RTL_or_land_with_
pause``), and a failsafe LAND holds for :data:`~.mode_land.LAND_PAUSE_S` before descending.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mav_sim_stub.fc.errors import CommandError
from mav_sim_stub.fc.mode import Mode

if TYPE_CHECKING:
    from mav_sim_stub.fc.firmware import FlightController

# FS_GCS_ENABLE -> mode (other non-zero values: RTL)
GCS_FAILSAFE_MODE = {4: Mode.LAND, 5: Mode.LAND, 7: Mode.BRAKE}
GCS_CONTINUE_IN_AUTO = 2


class Failsafes:
    """The GCS and battery failsafes of one firmware; :meth:`update` once per FC loop."""

    def __init__(self, fc: FlightController):
        self.fc = fc
        self.gcs_last_heard_s: float | None = None
        self.gcs = False
        self.battery = 0              # 0 none, 1 low, 2 critical
        self._batt_low_timer_s = 0.0
        self._batt_crt_timer_s = 0.0

    def gcs_heard(self, time_s: float) -> None:
        """Traffic from SYSID_MYGCS arrived (feeds the GCS failsafe)."""
        self.gcs_last_heard_s = time_s

    def update(self, dt_s: float) -> None:
        self._check_gcs()
        self._check_battery(dt_s)

    def _check_gcs(self) -> None:
        fc = self.fc
        fs = fc.params.int("FS_GCS_ENABLE")
        if not fs or self.gcs_last_heard_s is None:
            return
        lost = fc.time_s - self.gcs_last_heard_s > fc.params["FS_GCS_TIMEOUT"]
        if lost and not self.gcs:
            self.gcs = True
            if not fc.armed:
                fc.statustext(mavlink.MAV_SEVERITY_CRITICAL, "GCS Failsafe")
            elif fc.land_complete:
                fc.statustext(mavlink.MAV_SEVERITY_CRITICAL, "GCS Failsafe - Disarming")
                fc.disarm("GCS failsafe")
            elif fs == GCS_CONTINUE_IN_AUTO and fc.mode == Mode.AUTO:
                # ArduPilot 4.x turns the old "continue mission" value 2 into RTL plus the
                # FS_OPTIONS bit "continue if in AUTO": the same behaviour
                fc.statustext(mavlink.MAV_SEVERITY_CRITICAL, "GCS Failsafe - Continuing Auto Mode")
            else:
                fc.statustext(mavlink.MAV_SEVERITY_CRITICAL, "GCS Failsafe")
                self.enter_mode(GCS_FAILSAFE_MODE.get(fs, Mode.RTL))
        elif not lost and self.gcs:
            self.gcs = False
            fc.statustext(mavlink.MAV_SEVERITY_WARNING, "GCS Failsafe Cleared")

    def _check_battery(self, dt_s: float) -> None:
        fc = self.fc
        p = fc.params
        r = fc.battery.reading()
        remaining_mah = p["BATT_CAPACITY"] - r.consumed_mah
        delay = p["BATT_LOW_TIMER"]
        crt_v = p["BATT_CRT_VOLT"] > 0 and r.voltage_v < p["BATT_CRT_VOLT"]
        low_v = p["BATT_LOW_VOLT"] > 0 and r.voltage_v < p["BATT_LOW_VOLT"]
        self._batt_crt_timer_s = self._batt_crt_timer_s + dt_s if crt_v else 0.0
        self._batt_low_timer_s = self._batt_low_timer_s + dt_s if low_v else 0.0
        crit = self._batt_crt_timer_s >= delay and crt_v or (p["BATT_CRT_MAH"] > 0 and remaining_mah < p["BATT_CRT_MAH"])
        low = self._batt_low_timer_s >= delay and low_v or (p["BATT_LOW_MAH"] > 0 and remaining_mah < p["BATT_LOW_MAH"])
        level = 2 if crit else 1 if low else 0
        if level <= self.battery:
            return
        self.battery = level
        name = "critical" if level == 2 else "low"
        fc.statustext(mavlink.MAV_SEVERITY_CRITICAL,
                      f"Battery 1 is {name} {r.voltage_v:.2f}V used {r.consumed_mah:.0f} mAh")
        act = p.int("BATT_FS_CRT_ACT" if level == 2 else "BATT_FS_LOW_ACT")
        if fc.armed and not fc.land_complete and act:
            self.enter_mode(Mode.LAND if act in (1, 4) else Mode.RTL)
        elif fc.armed and fc.land_complete and act:
            fc.disarm("Battery failsafe")

    def enter_mode(self, mode: Mode) -> None:
        """Enter a failsafe's mode, or LAND if that mode is refused; a failsafe LAND pauses."""
        fc = self.fc
        try:
            fc.set_mode(mode)
        except CommandError:
            mode = Mode.LAND
            fc.set_mode(mode)
        if mode == Mode.LAND:
            fc.modes[Mode.LAND].pause()
