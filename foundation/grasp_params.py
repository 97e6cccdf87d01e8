"""Grasping (``params_data/grasp.toml``: how a gripper's close is judged from its servo, the
holding squeeze, the grasp centre and approach, the payload limits) and landing on the legs
(``params_data/landing.toml``: each leg's landing pose, touchdown from the servos, compliance,
levelling), loaded and checked as every params file is (:mod:`foundation.params`: file and key
named, nothing clipped).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from foundation.params import (
    ParamsError,
    _Num,
    _read_toml,
    _section,
    _top,
    _Vec,
    default_params_dir,
)


@dataclass(frozen=True)
class GraspDetect:
    """How a gripper's close is judged from its servo (angles are the gripper servo's, rad)."""

    still_rad: float
    judge_after_rad: float
    closed_tolerance_rad: float
    empty_load_fraction: float
    min_short_rad: float
    hold_load_fraction: float
    slip_rad: float
    hold_settle_s: float
    release_load_fraction: float
    release_s: float
    timeout_s: float


@dataclass(frozen=True)
class GraspParams:
    """Grasp detection, the holding squeeze, the grasp centre and the payload limits."""

    path: str
    detect: GraspDetect
    squeeze_rad: float
    grasp_beyond_foot_m: float
    grasp_depth_m: float
    approach_m: float
    max_payload_kg: float
    max_hover_throttle: float


_GRASP_DETECT = {
    "still_deg": _Num(0.05, 10.0), "judge_after_deg": _Num(0.0, 90.0),
    "closed_tolerance_deg": _Num(0.1, 30.0), "empty_load_fraction": _Num(0.0, 1.0),
    "min_short_deg": _Num(0.1, 90.0), "hold_load_fraction": _Num(0.0, 1.0),
    "slip_deg": _Num(0.1, 30.0), "hold_settle_s": _Num(0.0, 5.0), "release_load_fraction": _Num(0.0, 1.0),
    "release_s": _Num(0.0, 5.0), "timeout_s": _Num(0.1, 30.0),
}
_GRASP_HOLD = {"squeeze_deg": _Num(0.0, 20.0)}
_GRASP_REACH = {"grasp_beyond_foot_m": _Num(0.0, 0.3), "grasp_depth_m": _Num(0.0, 0.3),
                "approach_m": _Num(0.0, 0.3)}
_GRASP_CARRY = {"max_payload_kg": _Num(0.0, 20.0), "max_hover_throttle": _Num(0.05, 1.0)}


def load_grasp(path: str | os.PathLike[str] | None = None) -> GraspParams:
    """Load and validate ``grasp.toml``.

    Raises:
        ParamsError: naming the file, the key and the allowed values (a closed tolerance not
            under the shortfall that means holding, a release load not under the holding load,
            a squeeze not under that shortfall).
    """
    path = Path(path) if path else default_params_dir() / "grasp.toml"
    data = _read_toml(path)
    _top(path, data, ("detect", "hold", "reach", "carry"))
    detect = GraspDetect(**_section(path, "detect", data["detect"], _GRASP_DETECT))
    if detect.closed_tolerance_rad >= detect.min_short_rad:
        raise ParamsError(path, "detect.closed_tolerance_deg", "must be below detect.min_short_deg "
                          "(a stop between them is neither closed nor holding)")
    if detect.release_load_fraction >= detect.hold_load_fraction:
        raise ParamsError(path, "detect.release_load_fraction", "must be below detect.hold_load_fraction")
    hold = _section(path, "hold", data["hold"], _GRASP_HOLD)
    if hold["squeeze_rad"] >= detect.min_short_rad:
        raise ParamsError(path, "hold.squeeze_deg", "must be below detect.min_short_deg (the holding goal "
                          "would pass the closed angle)")
    reach = _section(path, "reach", data["reach"], _GRASP_REACH)
    carry = _section(path, "carry", data["carry"], _GRASP_CARRY)
    return GraspParams(path=str(path), detect=detect, squeeze_rad=hold["squeeze_rad"], **reach, **carry)


@dataclass(frozen=True)
class LandingParams:
    """The landing pose, touchdown per leg, compliance and levelling (body frame FRD, m)."""

    path: str
    foot_drop_m: tuple[float, float, float, float]
    preshape_s: float
    settle_s: float
    touch_lift_m: float
    confirm_reads: int
    after_landed_s: float
    press_m: float
    lead_s: float
    max_retract_m: float
    extend_m_s: float
    reach_after_s: float
    stop_speed_m_s: float
    level_s: float
    level_tolerance_rad: float
    level_passes: int
    flat_m: float


_PRESHAPE = {"foot_drop_m": _Vec(4, 0.0, 0.15), "move_s": _Num(0.1, 10.0), "settle_s": _Num(0.0, 5.0)}
_TOUCHDOWN = {"foot_lift_m": _Num(0.001, 0.05), "confirm_reads": _Num(1, 20, integer=True),
              "after_landed_s": _Num(0.0, 5.0)}
_COMPLY = {"press_m": _Num(0.0, 0.03), "lead_s": _Num(0.0, 0.5), "max_retract_m": _Num(0.0, 0.2),
           "extend_m_s": _Num(0.0, 2.0), "stop_speed_m_s": _Num(0.0, 2.0),
           "reach_after_s": _Num(0.0, 2.0)}
_LEVEL = {"move_s": _Num(0.1, 10.0), "tolerance_deg": _Num(0.1, 10.0), "passes": _Num(1, 5, integer=True),
          "flat_m": _Num(0.0, 0.1)}


def load_landing(path: str | os.PathLike[str] | None = None) -> LandingParams:
    """Load and validate ``landing.toml``.

    Raises:
        ParamsError: naming the file, the key and the allowed values.
    """
    path = Path(path) if path else default_params_dir() / "landing.toml"
    data = _read_toml(path)
    _top(path, data, ("preshape", "touchdown", "comply", "level"))
    p = _section(path, "preshape", data["preshape"], _PRESHAPE)
    t = _section(path, "touchdown", data["touchdown"], _TOUCHDOWN)
    c = _section(path, "comply", data["comply"], _COMPLY)
    lv = _section(path, "level", data["level"], _LEVEL)
    return LandingParams(path=str(path), foot_drop_m=p["foot_drop_m"], preshape_s=p["move_s"],
                         settle_s=p["settle_s"], touch_lift_m=t["foot_lift_m"], confirm_reads=t["confirm_reads"],
                         after_landed_s=t["after_landed_s"],
                         press_m=c["press_m"], lead_s=c["lead_s"], max_retract_m=c["max_retract_m"],
                         extend_m_s=c["extend_m_s"], stop_speed_m_s=c["stop_speed_m_s"],
                         reach_after_s=c["reach_after_s"], level_s=lv["move_s"],
                         level_tolerance_rad=lv["tolerance_rad"], level_passes=lv["passes"], flat_m=lv["flat_m"])
