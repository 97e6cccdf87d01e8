"""Loader for ``params_data/assist.toml``: rotor assist while walking, as a frozen value.

Same rules as :mod:`foundation.params` (its validation helpers are reused): a ``version``, every
key checked against a schema with its unit and range, unknown or missing keys and out-of-range
values raise :class:`foundation.params.ParamsError` naming the file and the key. The ``[fc]``
table holds ArduPilot parameter names and values that rotor-assisted walking sets on the FC
(GUID_OPTIONS and the roll/pitch attitude gains).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from foundation.ardupilot import thrust_is_thrust
from foundation.params import (
    ParamsError,
    _Num,
    _read_toml,
    _section,
    _top,
    default_params_dir,
)

__all__ = ["NON_TAKEOFF_WEIGHT_FRACTION", "AssistParams", "load_assist"]

# ArduCopter's get_non_takeoff_throttle() is half the hover throttle: carrying this share of the
# weight or more, the rotors' throttle clears the FC's land_complete (it reports IN_AIR)
NON_TAKEOFF_WEIGHT_FRACTION = 0.5


class _Bool:
    """A TOML boolean (true / false), not a number that happens to equal one."""

    def check(self, path, key, value):
        if not isinstance(value, bool):
            raise ParamsError(path, key, f"expected true or false, got {value!r}")
        return value


_ASSIST = {
    "default_weight_fraction": _Num(0.0, 0.95),
    "max_weight_fraction": _Num(0.0, 0.95),
    "lift_cap_weight_fraction": _Num(0.0, 0.95),
    "spin_up_s": _Num(0.05, 10.0),
    "spin_down_s": _Num(0.05, 10.0),
    "stream_rate_hz": _Num(2.0, 100.0),
    # the straight-body canter (modes.walk.schedule.CANTER_ASSISTED) walks only at or above this share
    "straight_canter_min_weight_fraction": _Num(0.05, 0.95),
    "straight_canter_when_assisted": _Bool(),
}
_FC = {
    "GUID_OPTIONS": _Num(0, 255, integer=True),
    "MOT_SPIN_MIN": _Num(0.0, 0.3),
    "ATC_ANG_RLL_P": _Num(0.0, 30.0), "ATC_ANG_PIT_P": _Num(0.0, 30.0),
    "ATC_RAT_RLL_P": _Num(0.0, 100.0), "ATC_RAT_PIT_P": _Num(0.0, 100.0),
    "ATC_RAT_RLL_I": _Num(0.0, 50.0), "ATC_RAT_PIT_I": _Num(0.0, 50.0),
    "ATC_RAT_RLL_D": _Num(0.0, 5.0), "ATC_RAT_PIT_D": _Num(0.0, 5.0),
}


@dataclass(frozen=True)
class AssistParams:
    """Rotor-assist settings (fractions are of the robot's weight)."""

    path: str
    default_weight_fraction: float
    max_weight_fraction: float
    lift_cap_weight_fraction: float
    spin_up_s: float
    spin_down_s: float
    stream_rate_hz: float
    straight_canter_min_weight_fraction: float
    straight_canter_when_assisted: bool
    fc: tuple[tuple[str, float], ...]       # ArduPilot (name, value) pairs set on the FC

    @property
    def fc_params(self) -> dict[str, float]:
        return dict(self.fc)


def load_assist(path: str | os.PathLike[str] | None = None) -> AssistParams:
    """Load and validate ``assist.toml`` (default: the one in :func:`default_params_dir`).

    Raises:
        foundation.params.ParamsError: naming the file and the key; also when the default is
            above the maximum, the maximum at or above the lift cap, the straight-body canter's
            minimum above the maximum, or GUID_OPTIONS lacks
            bit 3 (the thrust would be a climb-rate demand).
    """
    path = Path(path) if path else default_params_dir() / "assist.toml"
    data = _read_toml(path)
    _top(path, data, ("assist", "fc"))
    a = _section(path, "assist", data["assist"], _ASSIST)
    fc = _section(path, "fc", data["fc"], _FC)
    if a["default_weight_fraction"] > a["max_weight_fraction"]:
        raise ParamsError(path, "assist.default_weight_fraction", "above max_weight_fraction")
    if a["max_weight_fraction"] >= NON_TAKEOFF_WEIGHT_FRACTION:
        raise ParamsError(path, "assist.max_weight_fraction",
                          f"must be below {NON_TAKEOFF_WEIGHT_FRACTION:g}: ArduCopter clears land_complete above half "
                          "the hover throttle (get_non_takeoff_throttle) and the FC would take the walking "
                          "robot for flying (failsafes that climb instead of disarming)")
    if a["max_weight_fraction"] >= a["lift_cap_weight_fraction"]:
        raise ParamsError(path, "assist.max_weight_fraction", "must be below lift_cap_weight_fraction")
    if a["straight_canter_min_weight_fraction"] > a["max_weight_fraction"]:
        raise ParamsError(path, "assist.straight_canter_min_weight_fraction",
                          "above max_weight_fraction (the straight-body canter could never walk)")
    if not thrust_is_thrust(fc["GUID_OPTIONS"]):
        raise ParamsError(path, "fc.GUID_OPTIONS", "bit 3 (8) must be set: thrust as a thrust fraction")
    return AssistParams(path=str(path), fc=tuple((k, float(v)) for k, v in fc.items()), **a)
