"""One loader for every parameter file: files in, frozen typed values out.

The files live in a params folder: a command's ``--params DIR``, else ``$MORPHOGEAR_PARAMS``,
else the one bundled with the package (``foundation/params_data/``; :func:`params_dir`).

Every parameter file carries a ``version``; every key is checked against a schema that gives
its type, unit and allowed range. An unknown key, a missing key, a key in the wrong unit
(``femur_mm`` where ``femur_m`` is expected) or an out-of-range value raises
:class:`ParamsError`, which names the file, the key and what was allowed. Nothing is clipped.

Units live in the key names. Angles are degrees in the files (``*_deg``) and radians in the
loaded values (``*_rad``); everything else is SI as written.

Frames (documented once, used everywhere):
  * body frame: x forward, y right, z down (FRD), origin at the body's geometric centre;
  * MAVLink local frame: NED;
  * leg frame: origin on the hip-yaw axis at hip height, x pointing out along the leg's mount
    angle, z down; a positive hip yaw turns the leg clockwise seen from above (about +z).
  * hip pitch and knee follow the authors' code: the femur's angle above horizontal (the
    standing pose has hip pitch -theta1_init) and the knee angle relative to the femur
    (standing: knee = -(90 deg - theta1_init), so the tibia points straight down).

Size: about 800 lines: the schema primitives every params file is checked with, and the
loaders of the files that share them (robot, servo models, gait, calibration, ArduPilot
.parm); the estimator's, rotor assist's, grasping and landing's and the simulated robot's
params have modules of their own (:mod:`foundation.estimator_params`,
:mod:`foundation.assist_params`, :mod:`foundation.grasp_params`,
:mod:`foundation.sim_robot_params`).
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

SUPPORTED_VERSION = 1
JOINTS = ("hip_yaw", "hip_pitch", "knee", "gripper")
LEG_JOINTS = ("hip_yaw", "hip_pitch", "knee")

_UNIT_SUFFIXES = ("_m", "_mm", "_cm", "_deg", "_rad", "_kg", "_g", "_s", "_ms", "_us", "_hz",
                  "_n", "_nm", "_rpm", "_in")


class ParamsError(ValueError):
    """A parameter file is unreadable, incompatible or has a bad key or value."""

    def __init__(self, path: str | os.PathLike[str], key: str | None, message: str):
        self.path = str(path)
        self.key = key
        self.reason = message
        where = f"{self.path}: {key}" if key else self.path
        super().__init__(f"{where}: {message}")


PARAMS_ENV = "MORPHOGEAR_PARAMS"


def bundled_params_dir() -> Path:
    """The params that ship inside the package (``foundation/params_data/``): the robot as built.

    It is package data, so it is there in a wheel as in a checkout; on an installed robot it
    sits in site-packages, so a robot's own values (its calibration) belong in a folder of its
    own (:func:`default_params_dir`).
    """
    return Path(__file__).resolve().parent / "params_data"


def params_dir(path: str | os.PathLike[str] | None = None) -> Path:
    """The params folder to load from: ``path`` if given (a command's ``--params DIR``), else
    ``$MORPHOGEAR_PARAMS`` if set, else :func:`bundled_params_dir`.

    Raises:
        ParamsError: ``path`` or ``$MORPHOGEAR_PARAMS`` names something that is not a folder
            (nothing falls back to the bundled params behind the user's back).
    """
    if path is not None and str(path) != "":
        d = Path(path).expanduser()
        if not d.is_dir():
            raise ParamsError(d, None, "no such params folder")
        return d
    env = os.environ.get(PARAMS_ENV)
    if env:
        d = Path(env).expanduser()
        if not d.is_dir():
            raise ParamsError(d, None, f"no such params folder (from ${PARAMS_ENV})")
        return d
    return bundled_params_dir()


def is_installed_bundle(folder: str | os.PathLike[str]) -> bool:
    """True when ``folder`` is :func:`bundled_params_dir` of an installed package (in
    site-packages, replaced by the next upgrade), not of a source checkout (where the bundled
    params are the project's files, next to its ``pyproject.toml``)."""
    bundled = bundled_params_dir()
    try:
        same = Path(folder).expanduser().resolve() == bundled
    except OSError:
        return False
    return same and not (bundled.parents[1] / "pyproject.toml").is_file()


def check_params_writable(folder: str | os.PathLike[str]) -> None:
    """Refuse to write a robot's own values (a calibration) into the installed package's
    bundled params: ``pip install -U`` would replace them without a word.

    Raises:
        ParamsError: ``folder`` is the installed package's bundled params; the message says
            how to make a folder of the robot's own.
    """
    if is_installed_bundle(folder):
        raise ParamsError(folder, None, "this is the params bundled with the installed package (an upgrade "
                          "replaces it): make the robot's own folder with 'morphogear params init DIR' and pass "
                          f"--params DIR (or set ${PARAMS_ENV}=DIR)")


def default_params_dir() -> Path:
    """The params folder when none is given: ``$MORPHOGEAR_PARAMS`` if set, else the bundled one.

    Raises:
        ParamsError: ``$MORPHOGEAR_PARAMS`` names something that is not a folder.
    """
    return params_dir(None)


# ---------------------------------------------------------------------------------------------
# Schema primitives


@dataclass(frozen=True)
class _Num:
    lo: float
    hi: float
    integer: bool = False
    doc: str = ""

    def check(self, path, key, value):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamsError(path, key, f"expected a number in [{self.lo}, {self.hi}], got {value!r}")
        if self.integer and not (isinstance(value, int) or float(value).is_integer()):
            raise ParamsError(path, key, f"expected a whole number in [{self.lo}, {self.hi}], got {value!r}")
        if not math.isfinite(float(value)) or not (self.lo <= value <= self.hi):
            raise ParamsError(path, key, f"{value!r} is outside the allowed range [{self.lo}, {self.hi}]")
        return int(value) if self.integer else float(value)


@dataclass(frozen=True)
class _Choice:
    choices: tuple

    def check(self, path, key, value):
        if value not in self.choices:
            raise ParamsError(path, key, f"{value!r} is not one of {list(self.choices)}")
        return value


@dataclass(frozen=True)
class _Vec:
    n: int
    lo: float
    hi: float

    def check(self, path, key, value):
        if not isinstance(value, list) or len(value) != self.n:
            raise ParamsError(path, key, f"expected a list of {self.n} numbers, got {value!r}")
        num = _Num(self.lo, self.hi)
        return tuple(num.check(path, f"{key}[{i}]", v) for i, v in enumerate(value))


@dataclass(frozen=True)
class _IntList:
    n: int
    choices: tuple

    def check(self, path, key, value):
        if not isinstance(value, list) or len(value) != self.n:
            raise ParamsError(path, key, f"expected a list of {self.n} values, got {value!r}")
        for i, v in enumerate(value):
            if v not in self.choices:
                raise ParamsError(path, f"{key}[{i}]", f"{v!r} is not one of {list(self.choices)}")
        return tuple(value)


def _stem(key: str) -> str:
    for suf in sorted(_UNIT_SUFFIXES, key=len, reverse=True):
        if key.endswith(suf):
            return key[: -len(suf)]
    return key


def _section(path, name: str, raw: Any, schema: Mapping[str, Any]) -> dict[str, Any]:
    """Check one table against its schema; return values with ``_deg`` keys turned to ``_rad``."""
    if not isinstance(raw, dict):
        raise ParamsError(path, name, f"expected a table, got {type(raw).__name__}")
    out: dict[str, Any] = {}
    for key, value in raw.items():
        full = f"{name}.{key}" if name else key
        if key not in schema:
            same = [k for k in schema if _stem(k) == _stem(key) and k != key]
            if same:
                raise ParamsError(path, full, f"wrong unit: expected {same[0]!r}")
            raise ParamsError(path, full, f"unknown key (allowed: {', '.join(sorted(schema))})")
        val = schema[key].check(path, full, value)
        if key.endswith("_deg"):
            key = key[:-4] + "_rad"
            val = tuple(math.radians(v) for v in val) if isinstance(val, tuple) else math.radians(val)
        out[key] = val
    missing = [k for k in schema if k not in raw]
    if missing:
        where = f"{name}.{missing[0]}" if name else missing[0]
        raise ParamsError(path, where, "missing key")
    return out


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ParamsError(path, None, "file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ParamsError(path, None, f"not valid TOML: {exc}") from None
    version = data.get("version")
    if version is None:
        raise ParamsError(path, "version", "missing key")
    if version != SUPPORTED_VERSION:
        raise ParamsError(path, "version", f"unsupported version {version!r} (this build reads {SUPPORTED_VERSION})")
    return data


def _top(path, data: dict[str, Any], allowed: tuple[str, ...]) -> None:
    for key in data:
        if key not in allowed and key != "version":
            raise ParamsError(path, key, f"unknown section (allowed: {', '.join(allowed)})")
    for key in allowed:
        if key not in data:
            raise ParamsError(path, key, "missing section")


# ---------------------------------------------------------------------------------------------
# Robot description


@dataclass(frozen=True)
class BodyParams:
    mass_kg: float
    frame_radius_m: float
    frame_thickness_m: float
    imu_position_m: tuple[float, float, float]


@dataclass(frozen=True)
class RotorParams:
    count: int
    opposite_distance_m: float
    prop_diameter_in: float
    first_angle_rad: float
    height_m: float
    max_thrust_n: float
    motor_time_constant_s: float
    yaw_torque_per_thrust_m: float
    spin: tuple[int, ...]

    def positions_m(self) -> tuple[tuple[float, float, float], ...]:
        """Rotor hub positions in the body frame (FRD), rotor 1 first, clockwise from above."""
        r = self.opposite_distance_m / 2.0
        out = []
        for i in range(self.count):
            a = self.first_angle_rad + 2.0 * math.pi * i / self.count
            out.append((r * math.cos(a), r * math.sin(a), self.height_m))
        return tuple(out)


@dataclass(frozen=True)
class LegGeometry:
    hip_offset_m: float
    femur_m: float
    tibia_m: float
    hip_yaw_min_rad: float
    hip_yaw_max_rad: float
    hip_pitch_min_rad: float
    hip_pitch_max_rad: float
    knee_min_rad: float
    knee_max_rad: float
    knee_branch: str
    femur_mass_kg: float
    tibia_mass_kg: float
    hip_mass_kg: float
    foot_radius_m: float

    @property
    def lower_limits_rad(self) -> tuple[float, float, float]:
        return (self.hip_yaw_min_rad, self.hip_pitch_min_rad, self.knee_min_rad)

    @property
    def upper_limits_rad(self) -> tuple[float, float, float]:
        return (self.hip_yaw_max_rad, self.hip_pitch_max_rad, self.knee_max_rad)


@dataclass(frozen=True)
class GripperParams:
    """The two-finger gripper at each tibia's end (robot.toml ``[gripper]``).

    ``open_rad`` / ``closed_rad`` are the gripper servo's angles; the two fingers pivot beside
    the foot, ``finger_pivot_m`` either side of the tibia's axis, and each turns from
    ``finger_open_rad`` to ``finger_closed_rad`` (its angle out from the tibia's axis, in the
    plane of the tibia and the hip-pitch axis) as the servo goes from open to closed, through
    a linkage of :attr:`finger_ratio` finger radians per servo radian.
    """

    stroke_m: float
    open_rad: float
    closed_rad: float
    finger_mass_kg: float
    finger_length_m: float
    finger_pivot_m: float
    finger_open_rad: float
    finger_closed_rad: float

    @property
    def finger_ratio(self) -> float:
        """Finger rad per servo rad (the linkage); positive, the fingers close as the servo does."""
        return (self.finger_open_rad - self.finger_closed_rad) / (self.closed_rad - self.open_rad)


@dataclass(frozen=True)
class LegMount:
    name: str
    index: int
    mount_angle_rad: float
    hip_height_m: float
    hip_position_m: tuple[float, float, float]   # hip-yaw axis at hip height, body frame


@dataclass(frozen=True)
class BusParams:
    protocol: int
    baud: int
    return_delay_us: int


@dataclass(frozen=True)
class ServoSpec:
    id: int
    leg: str
    joint: str
    model: str
    direction: int
    zero_offset_rad: float


@dataclass(frozen=True)
class ServoModel:
    name: str
    model_number_p1: int
    model_number_p2: int
    stall_torque_nm: float
    no_load_speed_rpm: float
    mass_kg: float

    @property
    def max_speed_rad_s(self) -> float:
        return self.no_load_speed_rpm * 2.0 * math.pi / 60.0


@dataclass(frozen=True)
class RobotParams:
    path: str
    body: BodyParams
    rotors: RotorParams
    leg_geometry: LegGeometry
    gripper: GripperParams
    legs: tuple[LegMount, ...]
    bus: BusParams
    servos: tuple[ServoSpec, ...]
    servo_models: Mapping[str, ServoModel] = field(repr=False)

    @property
    def leg_names(self) -> tuple[str, ...]:
        return tuple(leg.name for leg in self.legs)

    def leg(self, name: str) -> LegMount:
        for leg in self.legs:
            if leg.name == name:
                return leg
        raise KeyError(name)

    def servo(self, leg: str, joint: str) -> ServoSpec:
        for s in self.servos:
            if s.leg == leg and s.joint == joint:
                return s
        raise KeyError((leg, joint))

    def joint_max_speed_rad_s(self) -> tuple[tuple[float, float, float], ...]:
        """No-load speed of each leg's hip yaw, hip pitch and knee servo, leg order."""
        return tuple(
            tuple(self.servo_models[self.servo(leg.name, j).model].max_speed_rad_s for j in LEG_JOINTS)
            for leg in self.legs
        )

    @property
    def legs_mass_kg(self) -> float:
        g = self.leg_geometry
        return len(self.legs) * (g.hip_mass_kg + g.femur_mass_kg + g.tibia_mass_kg + 2 * self.gripper.finger_mass_kg)

    @property
    def frame_mass_kg(self) -> float:
        return self.body.mass_kg - self.legs_mass_kg


_BODY = {
    "mass_kg": _Num(1.0, 50.0),
    "frame_radius_m": _Num(0.05, 0.5),
    "frame_thickness_m": _Num(0.01, 0.3),
    "imu_position_m": _Vec(3, -0.5, 0.5),
}
_ROTORS = {
    "count": _Num(4, 8, integer=True),
    "opposite_distance_m": _Num(0.2, 3.0),
    "prop_diameter_in": _Num(3.0, 40.0),
    "first_angle_deg": _Num(-180.0, 180.0),
    "height_m": _Num(-0.5, 0.5),
    "max_thrust_n": _Num(1.0, 500.0),
    "motor_time_constant_s": _Num(0.001, 1.0),
    "yaw_torque_per_thrust_m": _Num(0.0, 0.2),
    "spin": None,   # filled per count
}
_LEG_GEOM = {
    "hip_offset_m": _Num(0.0, 0.5),
    "femur_m": _Num(0.02, 1.0),
    "tibia_m": _Num(0.02, 1.0),
    "hip_yaw_min_deg": _Num(-180.0, 0.0),
    "hip_yaw_max_deg": _Num(0.0, 180.0),
    "hip_pitch_min_deg": _Num(-180.0, 0.0),
    "hip_pitch_max_deg": _Num(0.0, 180.0),
    "knee_min_deg": _Num(-180.0, 0.0),
    "knee_max_deg": _Num(0.0, 180.0),
    "knee_branch": _Choice(("negative", "positive")),
    "femur_mass_kg": _Num(0.0, 5.0),
    "tibia_mass_kg": _Num(0.0, 5.0),
    "hip_mass_kg": _Num(0.0, 5.0),
    "foot_radius_m": _Num(0.002, 0.1),
}
_GRIPPER = {
    "stroke_m": _Num(0.005, 0.3),
    "open_deg": _Num(-180.0, 180.0),
    "closed_deg": _Num(-180.0, 180.0),
    "finger_mass_kg": _Num(0.0, 1.0),
    "finger_length_m": _Num(0.01, 0.3),
    "finger_pivot_m": _Num(0.0, 0.1),
    "finger_open_deg": _Num(-90.0, 135.0),
    "finger_closed_deg": _Num(-90.0, 135.0),
}
_LEG = {
    "name": _Choice(("right_front", "right_hind", "left_hind", "left_front")),
    "mount_angle_deg": _Num(-180.0, 180.0),
    "hip_height_m": _Num(-0.3, 0.3),
}
_BUS = {
    "protocol": _Choice((1, 2)),
    "baud": _Choice((9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000, 4500000)),
    "return_delay_us": _Num(0, 508, integer=True),
}
_SERVO = {
    "id": _Num(0, 252, integer=True),
    "leg": _Choice(("right_front", "right_hind", "left_hind", "left_front")),
    "joint": _Choice(JOINTS),
    "model": _Choice(("MX-28", "MX-64", "MX-106")),
    "direction": _Choice((1, -1)),
    "zero_offset_deg": _Num(-180.0, 180.0),
}
_MODEL = {
    "model_number_p1": _Num(0, 65535, integer=True),
    "model_number_p2": _Num(0, 65535, integer=True),
    "stall_torque_nm": _Num(0.1, 100.0),
    "no_load_speed_rpm": _Num(1.0, 1000.0),
    "mass_kg": _Num(0.0, 2.0),
}


def load_servo_models(path: str | os.PathLike[str] | None = None) -> dict[str, ServoModel]:
    """Load ``servo_models.toml``: performance data of each Dynamixel model."""
    path = Path(path) if path else default_params_dir() / "servo_models.toml"
    data = _read_toml(path)
    _top(path, data, ("models",))
    models = {}
    if not isinstance(data["models"], dict) or not data["models"]:
        raise ParamsError(path, "models", "expected one table per model")
    for name, raw in data["models"].items():
        vals = _section(path, f"models.{name}", raw, _MODEL)
        models[name] = ServoModel(name=name, **vals)
    return models


def load_robot(path: str | os.PathLike[str] | None = None,
               servo_models_path: str | os.PathLike[str] | None = None) -> RobotParams:
    """Load and validate ``robot.toml`` (and the servo model data it refers to).

    Raises:
        ParamsError: naming the file, the key and the allowed values.
    """
    path = Path(path) if path else default_params_dir() / "robot.toml"
    if servo_models_path is None:
        servo_models_path = path.parent / "servo_models.toml"
    models = load_servo_models(servo_models_path)
    data = _read_toml(path)
    _top(path, data, ("body", "rotors", "leg_geometry", "gripper", "legs", "bus", "servos"))

    body = BodyParams(**_section(path, "body", data["body"], _BODY))
    rotor_schema = dict(_ROTORS)
    count = data["rotors"].get("count") if isinstance(data["rotors"], dict) else None
    rotor_schema["spin"] = _IntList(count if isinstance(count, int) else 6, (1, -1))
    rotors = RotorParams(**_section(path, "rotors", data["rotors"], rotor_schema))
    geom = LegGeometry(**_section(path, "leg_geometry", data["leg_geometry"], _LEG_GEOM))
    gripper = GripperParams(**_section(path, "gripper", data["gripper"], _GRIPPER))
    if gripper.closed_rad == gripper.open_rad:
        raise ParamsError(path, "gripper.closed_deg", "must differ from open_deg")
    if gripper.finger_ratio <= 0:
        raise ParamsError(path, "gripper.finger_closed_deg",
                          "the fingers must turn inward (finger_closed_deg below finger_open_deg) as the "
                          "servo goes from open_deg to closed_deg")

    if not isinstance(data["legs"], list) or len(data["legs"]) != 4:
        raise ParamsError(path, "legs", "expected exactly 4 [[legs]] entries")
    legs = []
    for i, raw in enumerate(data["legs"]):
        vals = _section(path, f"legs[{i}]", raw, _LEG)
        a = vals["mount_angle_rad"]
        r = body.frame_radius_m
        legs.append(LegMount(name=vals["name"], index=i, mount_angle_rad=a,
                             hip_height_m=vals["hip_height_m"],
                             hip_position_m=(r * math.cos(a), r * math.sin(a), vals["hip_height_m"])))
    names = [leg.name for leg in legs]
    if len(set(names)) != 4:
        raise ParamsError(path, "legs", f"leg names must be distinct, got {names}")

    bus = BusParams(**_section(path, "bus", data["bus"], _BUS))
    if not isinstance(data["servos"], list):
        raise ParamsError(path, "servos", "expected [[servos]] entries")
    servos = []
    for i, raw in enumerate(data["servos"]):
        vals = _section(path, f"servos[{i}]", raw, _SERVO)
        if vals["model"] not in models:
            raise ParamsError(path, f"servos[{i}].model", f"{vals['model']!r} has no entry in {servo_models_path}")
        servos.append(ServoSpec(**vals))
    ids = [s.id for s in servos]
    dup = {i for i in ids if ids.count(i) > 1}
    if dup:
        raise ParamsError(path, "servos", f"duplicate servo ids {sorted(dup)}")
    have = {(s.leg, s.joint) for s in servos}
    for leg in names:
        for joint in JOINTS:
            if (leg, joint) not in have:
                raise ParamsError(path, "servos", f"no servo for {leg}.{joint}")
    if len(servos) != len(have):
        raise ParamsError(path, "servos", "two servos map to the same joint")
    g = geom
    if g.femur_m + g.tibia_m <= 0.05:
        raise ParamsError(path, "leg_geometry", "legs too short to stand")

    robot = RobotParams(path=str(path), body=body, rotors=rotors, leg_geometry=geom, gripper=gripper,
                        legs=tuple(legs), bus=bus, servos=tuple(servos), servo_models=models)
    if robot.frame_mass_kg <= 0.5:
        raise ParamsError(path, "body.mass_kg", f"leaves {robot.frame_mass_kg:.2f} kg for the frame after the legs")
    return robot


# ---------------------------------------------------------------------------------------------
# Gait defaults

# The readings of the paper the gait engine can run (params_data/gait.toml, docs/gait.md):
# eq. 4's hip yaw theta0 over the trot's support sweep, and the canter's ground segment.
EQ4_YAW_INPUTS = ("literal", "support_leg")
CANTER_GROUND_SEGMENTS = ("paper", "centred")


@dataclass(frozen=True)
class GaitCommon:
    control_rate_hz: float
    theta1_init_rad: float
    step_length_m: float
    transition_s: float
    max_joint_speed_margin: float
    stop_lift_m: float
    start_lift_m: float

    @property
    def dt_s(self) -> float:
        return 1.0 / self.control_rate_hz


@dataclass(frozen=True)
class TrotParams:
    cycle_s: float
    swing_height_m: float
    lift_height_m: float
    eq4_yaw: str            # one of EQ4_YAW_INPUTS


@dataclass(frozen=True)
class CanterParams:
    cycle_s: float
    spiral_squash: float
    ground_segment: str     # one of CANTER_GROUND_SEGMENTS


@dataclass(frozen=True)
class GallopParams:
    cycle_s: float
    swing_height_m: float
    spiral_squash: float
    eq4_yaw: str            # one of EQ4_YAW_INPUTS


@dataclass(frozen=True)
class GaitParams:
    path: str
    common: GaitCommon
    trot: TrotParams
    canter: CanterParams
    gallop: GallopParams


_COMMON = {
    "control_rate_hz": _Num(10.0, 2000.0),
    "theta1_init_deg": _Num(0.0, 80.0),
    "step_length_m": _Num(0.0, 0.5),
    "transition_s": _Num(0.05, 20.0),
    "max_joint_speed_margin": _Num(0.05, 1.0),
    "stop_lift_m": _Num(0.005, 0.2),
    "start_lift_m": _Num(0.005, 0.2),
}
_TROT = {"cycle_s": _Num(0.2, 30.0), "swing_height_m": _Num(0.0, 0.3), "lift_height_m": _Num(0.0, 0.3),
         "eq4_yaw": _Choice(EQ4_YAW_INPUTS)}
_CANTER = {"cycle_s": _Num(0.2, 30.0), "spiral_squash": _Num(0.05, 1.0),
           "ground_segment": _Choice(CANTER_GROUND_SEGMENTS)}
_GALLOP = {"cycle_s": _Num(0.2, 30.0), "swing_height_m": _Num(0.0, 0.3), "spiral_squash": _Num(0.05, 1.0),
           "eq4_yaw": _Choice(EQ4_YAW_INPUTS)}


def load_gait(path: str | os.PathLike[str] | None = None) -> GaitParams:
    """Load and validate ``gait.toml``.

    Raises:
        ParamsError: naming the file, the key and the allowed values.
    """
    path = Path(path) if path else default_params_dir() / "gait.toml"
    data = _read_toml(path)
    _top(path, data, ("common", "trot", "canter", "gallop"))
    return GaitParams(
        path=str(path),
        common=GaitCommon(**_section(path, "common", data["common"], _COMMON)),
        trot=TrotParams(**_section(path, "trot", data["trot"], _TROT)),
        canter=CanterParams(**_section(path, "canter", data["canter"], _CANTER)),
        gallop=GallopParams(**_section(path, "gallop", data["gallop"], _GALLOP)),
    )


# ---------------------------------------------------------------------------------------------
# Joint calibration (written by ``morphogear calibrate``)

CALIBRATION_LIMIT_DEG = 7.2     # half a spline tooth (14.4 deg): more is a mis-seated horn, not a zero


@dataclass(frozen=True)
class Calibration:
    """Per-joint zero corrections, (4, 3) rad in legs order (hip yaw, hip pitch, knee): the
    true joint angle is the angle the servo map gives plus this. ``source`` says what measured
    it (``"none"``, ``"sim seed N"``, ``"robot"``), ``created_utc`` when; ``hip_yaw_sigma_rad``
    how well the hip-yaw zeros are known (one sigma: 1 deg for zeros set by eye, the fit's
    standard error after a calibration), which weighs the next calibration against this one."""

    path: str
    source: str
    created_utc: str
    method: str
    hip_yaw_sigma_rad: float
    offsets_rad: np.ndarray = field(repr=False)

    def offset(self, leg_index: int, joint: str) -> float:
        return float(self.offsets_rad[leg_index, LEG_JOINTS.index(joint)])


_CAL_META = {"source": None, "created_utc": None, "method": None,
             "hip_yaw_sigma_deg": _Num(0.001, 10.0)}


def load_calibration(path: str | os.PathLike[str] | None = None,
                     leg_names: tuple[str, ...] | None = None) -> Calibration:
    """Load and validate ``calibration.toml``: a ``[calibration]`` table (source, created_utc,
    method: strings) and ``[joint_zero_offset_deg]`` with one ``[hip_yaw, hip_pitch, knee]``
    list per leg of ``leg_names`` (default: the robot's), each within +-7.2 deg.

    Raises:
        ParamsError: naming the file and the key (missing/unknown leg, bad value, out of range).
    """
    path = Path(path) if path else default_params_dir() / "calibration.toml"
    if leg_names is None:
        beside = path.parent / "robot.toml"
        leg_names = load_robot(beside if beside.exists() else None).leg_names
    data = _read_toml(path)
    _top(path, data, ("calibration", "joint_zero_offset_deg"))
    meta = data["calibration"]
    if not isinstance(meta, dict):
        raise ParamsError(path, "calibration", "expected a table")
    for key, value in meta.items():
        if key not in _CAL_META:
            raise ParamsError(path, f"calibration.{key}", f"unknown key (allowed: {', '.join(_CAL_META)})")
        if _CAL_META[key] is not None:
            _CAL_META[key].check(path, f"calibration.{key}", value)
        elif not isinstance(value, str):
            raise ParamsError(path, f"calibration.{key}", f"expected a string, got {value!r}")
    for key in _CAL_META:
        if key not in meta:
            raise ParamsError(path, f"calibration.{key}", "missing key")
    schema = {name: _Vec(3, -CALIBRATION_LIMIT_DEG, CALIBRATION_LIMIT_DEG) for name in leg_names}
    # _Vec values are degrees here; the table's key names carry no unit, so convert by hand
    vals = _section(path, "joint_zero_offset_deg", data["joint_zero_offset_deg"], schema)
    offsets = np.radians(np.array([vals[name] for name in leg_names], dtype=float))
    offsets.setflags(write=False)
    return Calibration(str(path), meta["source"], meta["created_utc"], meta["method"],
                       math.radians(float(meta["hip_yaw_sigma_deg"])), offsets)


def calibration_toml(cal_offsets_rad: np.ndarray, leg_names: tuple[str, ...], *, source: str,
                     created_utc: str, method: str, hip_yaw_sigma_rad: float, comment: str = "") -> str:
    """The text of a ``calibration.toml`` (what :func:`load_calibration` reads)."""
    def q(s: str) -> str:
        return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'

    lines = ["# Joint zero corrections (morphogear calibrate). Loaded by foundation.params.load_calibration;",
             "# the true joint angle = the servo map's angle + the offset. Limit +-7.2 deg (half a",
             "# spline tooth). Applied by the companion to the servo map (apply_calibration) and by",
             "# morphogear experiment --calibrated.", *(f"# {c}" for c in comment.splitlines() if c),
             f"version = {SUPPORTED_VERSION}", "", "[calibration]", f"source = {q(source)}",
             f"created_utc = {q(created_utc)}", f"method = {q(method)}",
             f"hip_yaw_sigma_deg = {math.degrees(hip_yaw_sigma_rad):.4f}   # one sigma of the hip-yaw zeros", "",
             "[joint_zero_offset_deg]   # hip_yaw, hip_pitch, knee"]
    for name, row in zip(leg_names, np.degrees(np.asarray(cal_offsets_rad, dtype=float)), strict=True):
        lines.append(f"{name} = [{row[0]:.4f}, {row[1]:.4f}, {row[2]:.4f}]")
    return "\n".join(lines) + "\n"


def apply_calibration(robot: RobotParams, cal: Calibration) -> RobotParams:
    """The robot with its servo zeros moved by the calibration: with ``servo = direction *
    joint + zero``, a joint that is really ``reported + c`` needs ``zero - direction * c``."""
    import dataclasses

    if cal.offsets_rad.shape != (len(robot.legs), 3):
        raise ParamsError(cal.path, "joint_zero_offset_deg", f"expected {len(robot.legs)} legs")
    names = robot.leg_names
    servos = tuple(
        dataclasses.replace(s, zero_offset_rad=s.zero_offset_rad - s.direction * cal.offset(names.index(s.leg), s.joint))
        if s.joint in LEG_JOINTS else s for s in robot.servos)
    return dataclasses.replace(robot, servos=servos)


# ---------------------------------------------------------------------------------------------
# ArduPilot .parm files (flight-controller stub defaults)


def load_parm(path: str | os.PathLike[str] | None = None) -> dict[str, float]:
    """Read an ArduPilot ``.parm`` file: ``NAME VALUE`` (or ``NAME,VALUE``) lines, ``#`` comments.

    Raises:
        ParamsError: on a malformed line (with its line number), a bad name or a duplicate.
    """
    path = Path(path) if path else default_params_dir() / "fc_defaults.parm"
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ParamsError(path, None, "file not found") from None
    out: dict[str, float] = {}
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 2:
            raise ParamsError(path, f"line {n}", f"expected 'NAME VALUE', got {line!r}")
        name, value = parts
        if not (1 <= len(name) <= 16) or not all(c.isupper() or c.isdigit() or c == "_" for c in name):
            raise ParamsError(path, f"line {n}", f"bad parameter name {name!r} (A-Z, 0-9, _; at most 16)")
        try:
            val = float(value)
        except ValueError:
            raise ParamsError(path, f"line {n}", f"{name}: {value!r} is not a number") from None
        if not math.isfinite(val):
            raise ParamsError(path, f"line {n}", f"{name}: value must be finite")
        if name in out:
            raise ParamsError(path, f"line {n}", f"{name} set twice")
        out[name] = val
    return out


def with_overrides(obj, **changes):
    """A copy of a frozen params value with some fields replaced (``dataclasses.replace``)."""
    import dataclasses

    return dataclasses.replace(obj, **changes)


_GAIT_SCHEMA = {"common": _COMMON, "trot": _TROT, "canter": _CANTER, "gallop": _GALLOP}


def gait_with_overrides(gp: GaitParams, overrides: Mapping[str, Any], source: str | os.PathLike[str]) -> GaitParams:
    """``gp`` with some of ``gait.toml``'s keys replaced, each checked as the loader checks it.

    Args:
        overrides: ``{"section.key": value}`` with the file's key names and units
            (``"trot.cycle_s"``, ``"common.theta1_init_deg"``).
        source: what the overrides came from (a sweep spec), named in an error.

    Raises:
        ParamsError: naming ``source`` and the key: an unknown section or key, a wrong unit,
            a value out of range.
    """
    by_section: dict[str, dict[str, Any]] = {}
    for dotted, value in overrides.items():
        section, _, key = dotted.partition(".")
        if section not in _GAIT_SCHEMA or not key:
            raise ParamsError(source, f"gait.{dotted}", f"unknown gait.toml section (allowed: {', '.join(_GAIT_SCHEMA)})")
        vals = _section(source, f"gait.{section}", {key: value}, {key: _GAIT_SCHEMA[section][key]}) \
            if key in _GAIT_SCHEMA[section] else _section(source, f"gait.{section}", {key: value}, _GAIT_SCHEMA[section])
        by_section.setdefault(section, {}).update(vals)
    out = gp
    for section, vals in by_section.items():
        out = with_overrides(out, **{section: with_overrides(getattr(out, section), **vals)})
    return out
