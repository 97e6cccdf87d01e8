"""The FC stub's parameter table: ArduPilot names, types and ranges; defaults from a .parm file.

Values travel on the wire the ArduPilot way (float-cast: an integer parameter is sent as the
float with the same numeric value, ``param_type`` names its real type). The table is the schema:
a default file with an unknown or missing name is an error, and a PARAM_SET outside the range or
of a non-integral value for an integer parameter is refused (the firmware answers with the
unchanged value and a STATUSTEXT saying why). ArduPilot units are kept at this edge (cm, cm/s,
centidegrees, mAh); :class:`FcParams` accessors with unit names give SI values.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

from foundation.params import ParamsError, default_params_dir, load_parm

INT8, INT16, INT32, REAL32 = "INT8", "INT16", "INT32", "REAL32"
# MAV_PARAM_TYPE numbers
PARAM_TYPE_ID = {INT8: 2, INT16: 4, INT32: 6, REAL32: 9}


@dataclass(frozen=True)
class ParamSpec:
    name: str
    ptype: str
    lo: float
    hi: float
    doc: str
    bits: int | None = None      # a bitmask parameter: only these bits may be set


def _specs() -> dict[str, ParamSpec]:
    rows = [
        # identity
        ("SYSID_THISMAV", INT32, 1, 255, "MAVLink system id of the FC"),
        ("SYSID_MYGCS", INT32, 1, 255, "system id whose heartbeats (any type) and MANUAL_CONTROL feed the GCS failsafe"),
        ("FORMAT_VERSION", INT32, 0, 1000, "parameter format (informational)"),
        # arming
        ("ARMING_CHECK", INT32, 0, 1_000_000, "prearm checks: 0 none, 1 all"),
        ("DISARM_DELAY", INT32, 0, 127, "s landed and idle before auto-disarm (0 off)"),
        ("AUTO_OPTIONS", INT32, 0, 255, "bit 0: allow arming in AUTO"),
        # battery monitor and failsafe
        ("BATT_CAPACITY", INT32, 0, 100_000, "mAh"),
        ("BATT_ARM_VOLT", REAL32, 0, 100, "V, prearm minimum"),
        ("BATT_LOW_VOLT", REAL32, 0, 100, "V, low failsafe (0 off)"),
        ("BATT_CRT_VOLT", REAL32, 0, 100, "V, critical failsafe (0 off)"),
        ("BATT_LOW_MAH", REAL32, 0, 100_000, "mAh remaining, low failsafe (0 off)"),
        ("BATT_CRT_MAH", REAL32, 0, 100_000, "mAh remaining, critical failsafe (0 off)"),
        ("BATT_LOW_TIMER", INT32, 0, 120, "s below a voltage threshold before it counts"),
        ("BATT_FS_LOW_ACT", INT32, 0, 5, "0 none, 1 land, 2 RTL, 3/4 SmartRTL (RTL/land)"),
        ("BATT_FS_CRT_ACT", INT32, 0, 5, "as BATT_FS_LOW_ACT"),
        # GCS failsafe
        ("FS_GCS_ENABLE", INT32, 0, 7, "0 off, 1/3/6 RTL, 2 continue AUTO else RTL, 4/5 land (after 4 s), 7 brake"),
        ("FS_GCS_TIMEOUT", REAL32, 2, 120, "s without GCS heartbeat"),
        # guided
        ("GUID_TIMEOUT", REAL32, 0.1, 5, "s before a velocity/attitude target lapses"),
        ("GUID_OPTIONS", INT32, 0, 255, "bit 3 (8): SET_ATTITUDE_TARGET thrust is thrust"),
        # navigation speeds (ArduPilot units: cm, cm/s)
        ("WPNAV_SPEED", REAL32, 20, 2000, "cm/s horizontal"),
        ("WPNAV_SPEED_UP", REAL32, 10, 1000, "cm/s climb"),
        ("WPNAV_SPEED_DN", REAL32, 10, 500, "cm/s descent"),
        ("WPNAV_ACCEL", REAL32, 50, 500, "cm/s/s horizontal"),
        ("WPNAV_RADIUS", REAL32, 5, 1000, "cm waypoint radius"),
        ("PILOT_SPEED_UP", REAL32, 50, 500, "cm/s pilot climb"),
        ("PILOT_SPEED_DN", REAL32, 0, 500, "cm/s pilot descent (0: PILOT_SPEED_UP)"),
        ("PILOT_ACCEL_Z", REAL32, 50, 500, "cm/s/s vertical"),
        ("LAND_SPEED", REAL32, 10, 200, "cm/s final descent"),
        ("LAND_SPEED_HIGH", REAL32, 0, 500, "cm/s descent above LAND_ALT_LOW (0: WPNAV_SPEED_DN)"),
        ("LAND_ALT_LOW", REAL32, 100, 10000, "cm"),
        ("RTL_ALT", REAL32, 200, 30000, "cm return altitude"),
        ("RTL_SPEED", REAL32, 0, 2000, "cm/s (0: WPNAV_SPEED)"),
        ("RTL_LOIT_TIME", REAL32, 0, 60000, "ms hover above home before landing"),
        ("ANGLE_MAX", REAL32, 1000, 8000, "cdeg lean limit"),
        # motors
        ("MOT_SPIN_ARM", REAL32, 0, 0.2, "throttle when armed and idle"),
        ("MOT_SPIN_MIN", REAL32, 0, 0.3, "lowest throttle in flight"),
        ("MOT_THST_HOVER", REAL32, 0.125, 0.6875, "hover throttle estimate"),
        ("MOT_HOVER_LEARN", INT8, 0, 2, "learn MOT_THST_HOVER in a steady hover: 0 no, 1 learn, 2 learn and save"),
        # attitude controller (SI gains)
        ("ATC_ANG_RLL_P", REAL32, 0, 20, "1/s"),
        ("ATC_ANG_PIT_P", REAL32, 0, 20, "1/s"),
        ("ATC_ANG_YAW_P", REAL32, 0, 20, "1/s"),
        ("ATC_RAT_RLL_P", REAL32, 0, 100, "rad/s^2 per rad/s"),
        ("ATC_RAT_RLL_I", REAL32, 0, 100, ""),
        ("ATC_RAT_RLL_D", REAL32, 0, 5, ""),
        ("ATC_RAT_PIT_P", REAL32, 0, 100, ""),
        ("ATC_RAT_PIT_I", REAL32, 0, 100, ""),
        ("ATC_RAT_PIT_D", REAL32, 0, 5, ""),
        ("ATC_RAT_YAW_P", REAL32, 0, 100, ""),
        ("ATC_RAT_YAW_I", REAL32, 0, 100, ""),
        ("ATC_RATE_RP_MAX", REAL32, 10, 1080, "deg/s roll/pitch rate limit"),
        ("ATC_RATE_Y_MAX", REAL32, 10, 1080, "deg/s yaw rate limit"),
        # position controller (SI gains)
        ("PSC_POSXY_P", REAL32, 0, 10, "1/s"),
        ("PSC_VELXY_P", REAL32, 0, 10, "1/s"),
        ("PSC_VELXY_I", REAL32, 0, 10, "1/s^2"),
        ("PSC_POSZ_P", REAL32, 0, 10, "1/s"),
        ("PSC_VELZ_P", REAL32, 0, 20, "1/s"),
        ("PSC_VELZ_I", REAL32, 0, 20, "1/s^2"),
        # loop
        ("SCHED_LOOP_RATE", INT32, 50, 2000, "Hz main loop"),
        # position sources (ArduPilot EKF3 source set 1 and visual odometry; see firmware.py)
        ("VISO_TYPE", INT8, 0, 3, "visual odometry: 0 none (ExtNav messages ignored), 1 MAVLink, 3 VOXL"),
        ("EK3_SRC1_POSXY", INT8, 0, 7, "horizontal position source: 3 GPS, 6 ExternalNav (the stub knows 3 and 6)"),
        # simulation
        ("SIM_OPOS_LAT", REAL32, -89, 89, "deg origin latitude"),
        ("SIM_OPOS_LNG", REAL32, -180, 180, "deg origin longitude"),
        ("SIM_OPOS_ALT", REAL32, -500, 9000, "m origin ground altitude AMSL"),
        ("SIM_OPOS_HDG", REAL32, -180, 360, "deg initial heading"),
        ("SIM_BATT_VOLTAGE", REAL32, 1, 60, "V pack voltage: at boot the full-charge voltage; set at run "
                                            "time, the pack's charge jumps to this open-circuit voltage"),
        ("SIM_BATT_CELLS", INT32, 1, 14, "series cells"),
        ("SIM_BATT_CAP_AH", REAL32, 0.1, 100, "Ah true capacity"),
        ("SIM_BATT_START", REAL32, 0, 100, "% charge at boot"),
        ("SIM_BATT_RES", REAL32, 0, 1, "ohm internal resistance"),
        ("SIM_BATT_HOVER_A", REAL32, 0, 500, "A drawn at hover thrust"),
        ("SIM_BATT_IDLE_A", REAL32, 0, 50, "A drawn by avionics and servos"),
        ("SIM_POS_NOISE", REAL32, 0, 5, "m 1-sigma position noise"),
        ("SIM_VEL_NOISE", REAL32, 0, 5, "m/s 1-sigma velocity noise"),
        ("SIM_ATT_NOISE", REAL32, 0, 0.2, "rad 1-sigma attitude noise"),
        ("SIM_GYR_NOISE", REAL32, 0, 1, "rad/s 1-sigma gyro noise"),
        ("SIM_GPS_NUMSATS", INT32, 0, 40, "satellites (below 6: no 3D fix)"),
        ("SIM_SEED", INT32, 0, 2**31 - 1, "sensor noise seed"),
        # servo bus fault injection (applied by ``morphogear sim`` to its Dynamixel emulator
        # while it runs; see mav_sim_stub/fault_injection.py)
        ("SIM_SRV_FAIL_ID", INT32, 0, 252, "servo id that stops answering, as if unplugged (0 none)"),
        ("SIM_SRV_HWERR_ID", INT32, 0, 252, "servo id that raises SIM_SRV_HWERR (0 none)"),
        ("SIM_SRV_HWERR", INT32, 0, 255, "hardware error bits: 1 input voltage, 4 overheating, "
                                         "32 overload", 0b0010_0101),
        ("SIM_SRV_NOISE", REAL32, 0, 1, "probability that a byte on the servo bus is corrupted "
                                        "(each direction)"),
    ]
    return {r[0]: ParamSpec(*r) for r in rows}


SPECS: dict[str, ParamSpec] = _specs()


class ParamRejected(ValueError):
    """A PARAM_SET the FC refuses: unknown name, non-finite, out of range or non-integral."""


class FcParams:
    """The live parameter table (mutable: PARAM_SET changes it). Index order = schema order."""

    def __init__(self, values: dict[str, float]):
        self._values: dict[str, float] = {}
        for name in SPECS:
            if name not in values:
                raise ParamsError("<fc params>", name, "missing key")
        for name, v in values.items():
            self._values[name] = self._check(name, v)
        self._names = list(SPECS)

    @classmethod
    def load(cls, path: str | os.PathLike[str] | None = None, **overrides: float) -> FcParams:
        """Defaults from an ArduPilot ``.parm`` file (``params_data/fc_defaults.parm``), then overrides.

        Raises:
            ParamsError: the file is malformed, names an unknown parameter, misses one, or has a
                value outside the parameter's range.
        """
        path = path or default_params_dir() / "fc_defaults.parm"
        raw = load_parm(path)
        for name, v in raw.items():
            if name not in SPECS:
                raise ParamsError(path, name, "unknown FC parameter")
            try:
                cls._check(name, v)
            except ParamRejected as exc:
                raise ParamsError(path, name, str(exc)) from None
        for name in SPECS:
            if name not in raw:
                raise ParamsError(path, name, "missing key")
        raw.update(overrides)
        return cls(raw)

    @staticmethod
    def _check(name: str, value: float) -> float:
        spec = SPECS.get(name)
        if spec is None:
            raise ParamRejected(f"unknown parameter {name}")
        v = float(value)
        if not math.isfinite(v):
            raise ParamRejected(f"{name}: value must be finite")
        if spec.ptype != REAL32 and not v.is_integer():
            raise ParamRejected(f"{name}: integer parameter, got {v:g}")
        if not (spec.lo <= v <= spec.hi):
            raise ParamRejected(f"{name}: {v:g} outside {spec.lo:g}..{spec.hi:g}")
        if spec.bits is not None and int(v) & ~spec.bits:
            raise ParamRejected(f"{name}: bits 0x{int(v) & ~spec.bits:X} not supported "
                                f"(allowed mask 0x{spec.bits:X})")
        return v

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __contains__(self, name: str) -> bool:
        return name in self._values

    def __len__(self) -> int:
        return len(self._names)

    def names(self) -> list[str]:
        return list(self._names)

    def index(self, name: str) -> int:
        return self._names.index(name)

    def name_at(self, index: int) -> str:
        return self._names[index]

    def spec(self, name: str) -> ParamSpec:
        return SPECS[name]

    def set(self, name: str, value: float) -> float:
        """Set a value; returns it as stored.

        Raises:
            ParamRejected: unknown name, or value not allowed (see module docstring).
        """
        v = self._check(name, value)
        self._values[name] = v
        return v

    def int(self, name: str) -> int:
        return int(self._values[name])
