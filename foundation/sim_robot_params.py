"""The simulated robot's uncertain physics (``params_data/sim_robot.toml``, written by
``morphogear identify``): joint-zero spreads, backlash, the servos' stiffness and damping, the
frame's mass split and centre of mass, the floor's friction, the mocap's noise, and where the values came from.
Loaded and checked as every params file is (:mod:`foundation.params`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from foundation.params import (
    LEG_JOINTS,
    SUPPORTED_VERSION,
    ParamsError,
    _Num,
    _read_toml,
    _section,
    _top,
    _Vec,
    default_params_dir,
)

SIM_ROBOT_FILE = "sim_robot.toml"
# the spread of each trial's starting heading when a file does not give one, deg
PLACEMENT_YAW_SIGMA_DEG = 0.5


class _Strings:
    """A list of names, each from ``choices``, at least one, none twice."""

    def __init__(self, choices: tuple[str, ...]):
        self.choices = choices

    def check(self, path, key, value):
        if not isinstance(value, list) or not value:
            raise ParamsError(path, key, f"expected a non-empty list from {list(self.choices)}, got {value!r}")
        for i, v in enumerate(value):
            if v not in self.choices:
                raise ParamsError(path, f"{key}[{i}]", f"{v!r} is not one of {list(self.choices)}")
        if len(set(value)) != len(value):
            raise ParamsError(path, key, f"a name is listed twice: {value!r}")
        return tuple(value)


class _Text:
    def check(self, path, key, value):
        if not isinstance(value, str):
            raise ParamsError(path, key, f"expected a string, got {value!r}")
        return value


@dataclass(frozen=True)
class SimRobotParams:
    """What the simulated MorphoGear's physics takes that the robot's geometry does not fix: the
    build tolerances one robot is drawn from (per seed), its servos' tuning, its frame's mass
    split, the floor and the mocap. Radians and SI; the file has degrees.

    ``frame_mass_share``: (motors with props and ESCs, arms, battery) as shares of the frame's
    mass (the body's mass less the legs'); the plate with the electronics gets the rest.
    ``com_offset_m``: the whole robot's centre of mass off the hips' centre, (forward, right)
    in the body frame, m (the model moves the battery to put it there).
    ``provenance``: where the values came from (``source``, ``command``, ``commit``,
    ``date_utc``, ``report``, ``note``), as the file states it.
    ``friction_patch_sigma``: the log-normal spread of the floor's grip from one tile to the
    next (``floor.friction_patch_sigma``, optional: 0, one grip per trial, when absent).
    ``placement_yaw_sigma_rad``: the spread of the heading each trial starts with, the robot
    set down by hand (``placement.yaw_sigma_deg``, optional: 0.5 deg when absent).
    """

    path: str
    hip_yaw_zero_sigma_rad: float
    pitch_knee_zero_sigma_rad: float
    backlash_rad: float
    backlash_spread: float
    backlash_joints: tuple[str, ...]
    servo_saturation_error_rad: float
    servo_damping_ratio: float
    frame_mass_share: tuple[float, float, float]
    com_offset_m: tuple[float, float]
    friction_min: float
    friction_max: float
    mocap_position_sigma_m: float
    provenance: tuple[tuple[str, str], ...]
    friction_patch_sigma: float = 0.0
    placement_yaw_sigma_rad: float = math.radians(PLACEMENT_YAW_SIGMA_DEG)

    @property
    def source(self) -> str:
        """One line naming the file and where its values came from."""
        p = dict(self.provenance)
        how = p.get("source", "")
        extra = ", ".join(f"{k} {p[k]}" for k in ("commit", "date_utc") if p.get(k))
        return f"{Path(self.path).name} ({how}{'; ' + extra if extra else ''})"


_SIM_PROVENANCE = {"source": _Text(), "command": _Text(), "commit": _Text(), "date_utc": _Text(),
                   "report": _Text(), "note": _Text()}
_SIM_JOINTS = {
    # a horn seats on its spline in 14.4 deg steps: a zero set by eye is within a few degrees
    "hip_yaw_zero_sigma_deg": _Num(0.0, 5.0),
    "pitch_knee_zero_sigma_deg": _Num(0.0, 5.0),
    "backlash_deg": _Num(0.0, 5.0),
    "backlash_spread": _Num(0.0, 0.99),
    "backlash_joints": _Strings(LEG_JOINTS),
}
_SIM_SERVOS = {"saturation_error_deg": _Num(0.5, 20.0), "damping_ratio": _Num(0.05, 3.0)}
# com_offset_m: the whole robot's centre of mass off the hips' centre, (forward, right), m
COM_OFFSET_MAX_M = 0.1        # each of its two parts within +- this
_SIM_MASS = {"motors_share": _Num(0.0, 0.6), "arms_share": _Num(0.0, 0.3), "battery_share": _Num(0.0, 0.5),
             "com_offset_m": _Vec(2, -COM_OFFSET_MAX_M, COM_OFFSET_MAX_M)}
_SIM_FLOOR = {"friction_min": _Num(0.05, 3.0), "friction_max": _Num(0.05, 3.0)}
# keys a file may leave out, with the value they then take. floor.friction_patch_sigma: the
# log-normal spread of the grip from one floor tile to the next (the simulator's patchy grip;
# 0: one grip over the whole floor)
FRICTION_PATCH_SIGMA_MAX = 2.0
# placement.yaw_sigma_deg: the spread of each trial's starting heading (a robot set down by hand;
# the paper states its start position's spread, 0.48 cm, not its heading's)
PLACEMENT_YAW_SIGMA_MAX_DEG = 10.0
SIM_ROBOT_OPTIONAL = {"floor": {"friction_patch_sigma": (_Num(0.0, FRICTION_PATCH_SIGMA_MAX), 0.0)},
                      "placement": {"yaw_sigma_deg": (_Num(0.0, PLACEMENT_YAW_SIGMA_MAX_DEG), PLACEMENT_YAW_SIGMA_DEG)}}
# the metrics read the mocap's position (its noise per axis); what reaches the companion is the same samples
_SIM_MOCAP = {"position_sigma_m": _Num(0.0, 0.02)}
SIM_ROBOT_SCHEMA = {"joints": _SIM_JOINTS, "servos": _SIM_SERVOS, "mass": _SIM_MASS, "floor": _SIM_FLOOR,
                    "mocap": _SIM_MOCAP}


def load_sim_robot(path: str | os.PathLike[str] | None = None) -> SimRobotParams:
    """Load and validate ``sim_robot.toml`` (default: the one in :func:`default_params_dir`).

    Raises:
        ParamsError: naming the file and the key: an unknown, missing or out-of-range key, a
            friction range with its minimum above its maximum, mass shares that leave the
            plate nothing (they must sum below 1), a centre-of-mass offset with no battery to
            carry it, a provenance value that is not a string.
    """
    path = Path(path) if path else default_params_dir() / SIM_ROBOT_FILE
    data = _read_toml(path)
    # a section of optional keys alone may be left out whole
    only_optional = [n for n in SIM_ROBOT_OPTIONAL if n not in SIM_ROBOT_SCHEMA]
    _top(path, {k: v for k, v in data.items() if k not in only_optional}, ("provenance", *SIM_ROBOT_SCHEMA))
    prov = data["provenance"]
    if not isinstance(prov, dict):
        raise ParamsError(path, "provenance", "expected a table")
    for key, value in prov.items():
        if key not in _SIM_PROVENANCE:
            raise ParamsError(path, f"provenance.{key}", f"unknown key (allowed: {', '.join(_SIM_PROVENANCE)})")
        _SIM_PROVENANCE[key].check(path, f"provenance.{key}", value)
    if "source" not in prov:
        raise ParamsError(path, "provenance.source", "missing key")
    sections = dict(data)
    optional: dict[str, Any] = {}
    for name, keys in SIM_ROBOT_OPTIONAL.items():
        raw = data.get(name)
        if name not in SIM_ROBOT_SCHEMA and name in data:
            if not isinstance(raw, dict):
                raise ParamsError(path, name, f"expected a table, got {type(raw).__name__}")
            extra = [k for k in raw if k not in keys]
            if extra:
                raise ParamsError(path, f"{name}.{extra[0]}", f"unknown key (allowed: {', '.join(keys)})")
        for key, (check, default) in keys.items():
            optional[f"{name}.{key}"] = default
            if isinstance(raw, dict) and key in raw:
                sections[name] = raw = {k: v for k, v in raw.items() if k != key}
                optional[f"{name}.{key}"] = check.check(path, f"{name}.{key}", data[name][key])
    s = {name: _section(path, name, sections[name], schema) for name, schema in SIM_ROBOT_SCHEMA.items()}
    if s["floor"]["friction_min"] > s["floor"]["friction_max"]:
        raise ParamsError(path, "floor.friction_min", "above floor.friction_max")
    m = s["mass"]
    share = (m["motors_share"], m["arms_share"], m["battery_share"])
    if sum(share) >= 1.0:
        raise ParamsError(path, "mass", f"the shares sum to {sum(share):g}: the plate must keep some mass (< 1)")
    if any(m["com_offset_m"]) and share[2] <= 0:
        raise ParamsError(path, "mass.com_offset_m", "an offset needs a battery to carry it (battery_share is 0)")
    j, sv, mo = s["joints"], s["servos"], s["mocap"]
    return SimRobotParams(
        path=str(path), hip_yaw_zero_sigma_rad=j["hip_yaw_zero_sigma_rad"],
        pitch_knee_zero_sigma_rad=j["pitch_knee_zero_sigma_rad"], backlash_rad=j["backlash_rad"],
        backlash_spread=j["backlash_spread"], backlash_joints=j["backlash_joints"],
        servo_saturation_error_rad=sv["saturation_error_rad"], servo_damping_ratio=sv["damping_ratio"],
        frame_mass_share=share, com_offset_m=tuple(m["com_offset_m"]), friction_min=s["floor"]["friction_min"], friction_max=s["floor"]["friction_max"],
        mocap_position_sigma_m=mo["position_sigma_m"],
        provenance=tuple((k, str(v)) for k, v in prov.items()), friction_patch_sigma=optional["floor.friction_patch_sigma"],
        placement_yaw_sigma_rad=math.radians(optional["placement.yaw_sigma_deg"]))


def sim_robot_toml(values: Mapping[str, Mapping[str, Any]], provenance: Mapping[str, str],
                   comments: Mapping[str, str] | None = None) -> str:
    """The text of a ``sim_robot.toml`` from ``values`` (``{section: {file key: value}}``, the
    file's keys and units) and ``provenance``; :func:`load_sim_robot` reads it back. A key of
    ``comments`` (``"section.key"``) adds a comment after that line.

    Raises:
        ParamsError: a section or key the schema does not have (nothing is written unchecked).
    """
    def q(s: str) -> str:
        return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", " ") + '"'

    comments = comments or {}
    lines = ["# The simulated robot's uncertain physics: the build tolerances each seed's robot is drawn from,",
             "# the servos' tuning, the frame's mass split and centre of mass, the floor, the mocap, the placement. Read by",
             "# foundation.sim_robot_params.load_sim_robot; the experiments' defaults (mav_sim_stub.experiments).",
             "# docs/identification.md says what each value is and how 'morphogear identify' fits them.",
             f"version = {SUPPORTED_VERSION}", "", "[provenance]"]
    for key, value in provenance.items():
        if key not in _SIM_PROVENANCE:
            raise ParamsError(SIM_ROBOT_FILE, f"provenance.{key}", "unknown key")
        lines.append(f"{key} = {q(str(value))}")
    for section in values:
        if section not in SIM_ROBOT_SCHEMA and section not in SIM_ROBOT_OPTIONAL:
            raise ParamsError(SIM_ROBOT_FILE, section, "unknown section")
    # the sections of optional keys alone are written when given
    extra = {n: {} for n in SIM_ROBOT_OPTIONAL if n not in SIM_ROBOT_SCHEMA and values.get(n)}
    for section, schema in {**SIM_ROBOT_SCHEMA, **extra}.items():
        lines += ["", f"[{section}]"]
        given = values.get(section, {})
        optional = SIM_ROBOT_OPTIONAL.get(section, {})
        for key in given:
            if key not in schema and key not in optional:
                raise ParamsError(SIM_ROBOT_FILE, f"{section}.{key}", "unknown key")
        for key in (*schema, *(k for k in optional if k in given)):
            if key not in given:
                raise ParamsError(SIM_ROBOT_FILE, f"{section}.{key}", "missing key")
            v = given[key]
            if isinstance(v, (list, tuple)):
                text = "[" + ", ".join(q(x) if isinstance(x, str) else f"{float(x):.6g}" for x in v) + "]"
            else:
                text = f"{float(v):.6g}"
            note = comments.get(f"{section}.{key}")
            lines.append(f"{key} = {text}" + (f"   # {note}" if note else ""))
    return "\n".join(lines) + "\n"
