"""The parameter protocol (ArduPilot ``GCS_Param.cpp``) and applying a value at run time.

PARAM_REQUEST_LIST answers every parameter as PARAM_VALUE (values float-cast, as ArduPilot
sends them); PARAM_REQUEST_READ by name or index (unknown: a STATUSTEXT, no reply); PARAM_SET
checks the value against the table (:mod:`.params_store`), applies it, and announces the new
value on every link (ArduPilot does); a value refused by the table or by whoever applies it
is put back, and the old value announced. A change takes effect at once: the controller gains
and the position controller's limits (ATC_*, PSC_*, WPNAV_*, ANGLE_MAX, MOT_SPIN_*, PILOT_ACC*), the GPS's
satellites (SIM_GPS_NUMSATS), the battery's open-circuit voltage (SIM_BATT_VOLTAGE), and the
firmware's ``param_hooks`` (``morphogear sim`` applies SIM_SRV_* to its servo bus there).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mav_sim_stub.fc.control import Gains
from mav_sim_stub.fc.params_store import PARAM_TYPE_ID, ParamRejected

if TYPE_CHECKING:
    from mav_sim_stub.fc.firmware import FlightController

RETUNE_PREFIXES = ("ATC_", "PSC_", "WPNAV_", "ANGLE_MAX", "MOT_SPIN", "PILOT_ACC")


def _param_name(raw) -> str:
    return raw.rstrip("\x00") if isinstance(raw, str) else raw.decode().rstrip("\x00")


class ParamProtocol:
    """PARAM_* messages of one firmware."""

    def __init__(self, fc: FlightController):
        self.fc = fc

    def param_value(self, name: str):
        fc = self.fc
        spec = fc.params.spec(name)
        return fc.mav.param_value_encode(name.encode(), float(fc.params[name]), PARAM_TYPE_ID[spec.ptype],
                                         len(fc.params), fc.params.index(name))

    def request_list(self, msg) -> list:
        return [self.param_value(n) for n in self.fc.params.names()]

    def request_read(self, msg) -> list:
        fc = self.fc
        params = fc.params
        name = _param_name(msg.param_id)
        if msg.param_index >= 0 and not name:
            if msg.param_index >= len(params):
                fc.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param: no index {msg.param_index}")
                return []
            name = params.name_at(msg.param_index)
        elif msg.param_index >= 0 and msg.param_index < len(params) and name not in params:
            name = params.name_at(msg.param_index)
        if name not in params:
            fc.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param: unknown {name}")
            fc.count_drop("unknown_param")
            return []
        return [self.param_value(name)]

    def set(self, msg) -> list:
        fc = self.fc
        name = _param_name(msg.param_id)
        if name not in fc.params:
            fc.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param: unknown {name}")
            fc.count_drop("unknown_param")
            return []
        old = fc.params[name]
        try:
            fc.params.set(name, msg.param_value)
            self.changed(name)
        except ParamRejected as exc:
            fc.params.set(name, old)          # refused by the table or by whoever applies it
            self.changed(name, reverted=True)
            fc.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param: {exc}")
        fc.queue(self.param_value(name))      # ArduPilot announces the new value on every link
        return []

    def changed(self, name: str, reverted: bool = False) -> None:
        """Apply a value set at run time. Raises ParamRejected if it cannot be applied (the
        caller puts the old value back and calls this again with ``reverted``)."""
        fc = self.fc
        if name == "SIM_BATT_VOLTAGE" and not reverted:
            try:
                fc.battery.set_open_circuit_voltage(fc.params[name])
            except ValueError as exc:
                raise ParamRejected(f"{name}: {exc}") from None
            fc.statustext(mavlink.MAV_SEVERITY_INFO, f"SIM: battery set to {fc.params[name]:.2f}V")
        for hook in fc.param_hooks:
            hook(name, fc.params[name])
        if name.startswith(RETUNE_PREFIXES):
            fc.controller.gains = Gains.from_params(fc.params)
            old = fc.pos_control
            fc.pos_control = fc.new_pos_control(old.pos)
            fc.pos_control.reset(old.pos, old.vel)
        elif name == "SIM_GPS_NUMSATS":
            fc.sensors.num_sats = fc.params.int(name)
