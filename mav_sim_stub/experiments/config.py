"""The paper's walking experiments: what one experiment is (its configuration and variants).

Protocol (as the paper, section V): the robot stands with theta1_init = 30 deg and walks; a
100 Hz mocap records the body's path; the error is the body's distance across the reference
path (:meth:`modes.walk.path.Polyline.cross_track_m`). ``straight``: 1 m forward.
``right-angle``: 4 trot steps forward, then 4 to the right without turning (a step =
``step_length_m`` of body travel, 0.21 m in the paper). Seven trials per gait.

Every trial runs the companion's own program (:mod:`mav_sim_stub.lockstep`): the experiment is
a client script that sends it WALK, WALK_TO and ROTOR_ASSIST commands on the simulated clock,
as a mission script would on the robot. What the configuration changes is what a user of the
robot changes: the companion's options (line keeping, its mode), its params (the calibration,
the rotor-assist table), what reaches it (the mocap, how late), and the world (the robot's
joint errors, the floor, the placement).

What varies between trials, and why: the robot is the same one in every trial (its joint zero
errors and backlash are drawn once from ``seed``, as one physical robot has one calibration);
each trial draws its placement on the floor (position sigma 3 mm, heading sigma 0.5 deg, the
paper reports <= 0.48 cm initial spread), where in its play each joint starts, the floor's
friction under the feet and the mocap noise.

The simulated robot's uncertain physics (the spreads its joint errors are drawn from, the
servos' stiffness and damping, the frame's mass split and centre of mass, the floor's friction range, the mocap's
noise) default to ``params_data/sim_robot.toml`` (:func:`default_sim_robot`), which
``morphogear identify`` fits to the paper's tables; a field given explicitly overrides the
file, and :meth:`ExperimentConfig.sim_robot_label` says which robot a configuration simulates.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from foundation import protocol as P
from foundation.errors import MorphoGearError
from foundation.params import (
    LEG_JOINTS,
    GaitParams,
    ParamsError,
    RobotParams,
    default_params_dir,
    load_gait,
    load_robot,
    with_overrides,
)
from foundation.sim_robot_params import (
    COM_OFFSET_MAX_M,
    FRICTION_PATCH_SIGMA_MAX,
    PLACEMENT_YAW_SIGMA_MAX_DEG,
    SIM_ROBOT_FILE,
    SimRobotParams,
    load_sim_robot,
)
from modes.walk.path import Polyline

# Gait variants the experiment runs beside a gait: (variant, the gait whose seeds it shares).
# The straight-body canter walks only with rotor assist, so only in an --assist sweep.
ASSIST_VARIANTS = {"canter": ("canter_assisted",)}
VARIANT_OF = {v: g for g, vs in ASSIST_VARIANTS.items() for v in vs}
GAITS = tuple(g for g in P.GAITS if g not in VARIANT_OF)      # the paper's: trot, canter, gallop
PLAN_LABEL = {"canter": "paper's canter plan (zig-zag body)", "canter_assisted": "straight-body canter plan"}
PATHS = ("straight", "right-angle")
# What reaches the companion: "mocap" (the mocap stand-in's ATT_POS_MOCAP, which its estimator
# fuses with leg odometry and the FC's yaw; "estimator" says the same), or "odometry" (nothing:
# its estimate is leg odometry and the FC's yaw alone)
POSE_SOURCES = ("mocap", "estimator", "odometry")
# the companion's line keeping: "cycles" (per-cycle corrections, GaitEngine.correct), "ticks"
# (those plus the within-cycle body trim, GaitEngine.trim); "walk-to": every leg of the path a
# WALK_TO (the companion keeps the line and walks on until it is there)
CLOSED_LOOP_MODES = ("cycles", "ticks", "walk-to")
# Which way a gait walks in the body frame (ExperimentConfig.walk_axis):
#   "paper" (the default): the trot and the gallop along a leg's axis (45 deg, the right front
#            leg's), the canter between the legs. The paper's trot moves the body by sweeping the
#            support pair's hip yaws about its fixed feet (eq. 1), which carries the body straight
#            across the support pair's axis, with "the limbs located in front and behind" raised;
#            the gallop is that trot with the front and rear limbs cantering; the canter's limbs
#            are front left, front right and hind;
#   "between-legs": every gait forward, between the legs (direction 0).
WALK_AXES = ("paper", "between-legs")
ALONG_LEG_GAITS = ("trot", "gallop")
ALONG_LEG_RAD = math.pi / 4
# what the reports say of a run with walk_axis "paper"
WALK_AXIS_PAPER_TEXT = ("The trot and the gallop walk along a leg's axis (the robot placed turned 45 deg left), "
                        "the canter between the legs (`--walk-axis paper`).")
WALK_AXIS_BETWEEN_TEXT = "Every gait walks forward between the legs (`--walk-axis between-legs`)."


def walk_axis_text(walk_axis) -> str:
    """What a report says of its walking direction (a report made before the key existed walked
    between the legs)."""
    return WALK_AXIS_PAPER_TEXT if walk_axis == "paper" else WALK_AXIS_BETWEEN_TEXT

LOOP_LABELS = {"cycles": "closed loop (line keeping: per-cycle corrections)",
               "ticks": "closed loop (line keeping: per-cycle corrections + body trim)",
               "walk-to": "closed loop (WALK_TO each leg)"}
LINE_KEEPING_HZ = 50.0           # the companion's default (morphogear companion --body-trim-hz)
MOCAP_HZ = 100.0                 # the paper's Vicon: what the metrics are computed from
MOCAP_TO_COMPANION_HZ = 50.0     # what reaches the companion (morphogear sim --mocap-hz default)

# The paper's Tables I-IV: per-trial (RMSE cm, max cm) and overall.
PAPER = {
    ("straight", "trot"): {"table": "I", "trials": [(1.9, 6.7), (1.9, 8.2), (1.4, 4.3), (2.6, 5.5), (1.8, 4.0), (2.1, 4.4), (1.8, 5.4)], "overall": (1.9, 8.2)},
    ("straight", "canter"): {"table": "II", "trials": [(5.1, 11.3), (5.9, 15.7), (8.2, 21.1), (7.2, 18.6), (6.9, 17.9), (5.1, 11.2), (4.9, 10.9)], "overall": (6.2, 21.1)},
    ("straight", "gallop"): {"table": "III", "trials": [(1.6, 5.1), (2.7, 6.0), (1.0, 3.1), (3.5, 11.1), (2.9, 6.9), (2.3, 6.3), (2.3, 9.7)], "overall": (2.3, 11.1)},
    ("right-angle", "trot"): {"table": "IV", "trials": [(5.0, 11.3), (6.9, 14.6), (10.2, 19.6), (8.0, 16.8), (6.8, 20.7), (6.7, 14.8), (5.4, 11.9)], "overall": (7.0, 20.7)},
}


class ExperimentError(MorphoGearError, ValueError):
    """A bad experiment configuration (unknown gait or path, non-positive counts)."""


def check_walk_axis(value) -> None:
    """Raises ExperimentError unless ``value`` is one of :data:`WALK_AXES`."""
    if value not in WALK_AXES:
        raise ExperimentError(f"walk_axis must be one of {', '.join(WALK_AXES)}, got {value!r}")


@functools.lru_cache(maxsize=16)
def _load_sim_robot_cached(path: str, mtime_ns: int) -> SimRobotParams:
    return load_sim_robot(path)


def sim_robot_at(path) -> SimRobotParams:
    """``load_sim_robot(path)``, read again only when the file changes.

    Raises:
        foundation.params.ParamsError: the file is missing or invalid (naming the file and key).
    """
    from pathlib import Path

    p = Path(path)
    try:
        mtime = p.stat().st_mtime_ns
    except OSError:
        mtime = -1
    return _load_sim_robot_cached(str(p), mtime)


def default_sim_robot() -> SimRobotParams:
    """The experiments' default robot: ``sim_robot.toml`` of the params folder
    (``$MORPHOGEAR_PARAMS``, else the bundled params).

    Raises:
        foundation.params.ParamsError: the file is missing or invalid.
    """
    return sim_robot_at(default_params_dir() / SIM_ROBOT_FILE)


# ExperimentConfig's fields that sim_robot.toml gives, as the config spells them (degrees)
SIM_ROBOT_FIELDS = ("hip_yaw_zero_sigma_deg", "pitch_knee_zero_sigma_deg", "backlash_deg", "backlash_spread",
                    "backlash_joints", "servo_saturation_error_deg", "servo_damping_ratio", "frame_mass_share",
                    "com_offset_m", "friction_range", "friction_patch_sigma", "mocap_position_sigma_m",
                    "placement_yaw_sigma_deg")


def sim_robot_fields(sr: SimRobotParams) -> dict:
    """The values of :data:`SIM_ROBOT_FIELDS` that ``sr`` gives (degrees, as the config has them)."""
    def deg(rad: float) -> float:
        return round(math.degrees(rad), 9)

    return {"hip_yaw_zero_sigma_deg": deg(sr.hip_yaw_zero_sigma_rad),
            "pitch_knee_zero_sigma_deg": deg(sr.pitch_knee_zero_sigma_rad),
            "backlash_deg": deg(sr.backlash_rad), "backlash_spread": sr.backlash_spread,
            "backlash_joints": tuple(sr.backlash_joints),
            "servo_saturation_error_deg": deg(sr.servo_saturation_error_rad),
            "servo_damping_ratio": sr.servo_damping_ratio, "frame_mass_share": tuple(sr.frame_mass_share),
            "com_offset_m": tuple(sr.com_offset_m), "friction_range": (sr.friction_min, sr.friction_max),
            "friction_patch_sigma": sr.friction_patch_sigma,
            "mocap_position_sigma_m": sr.mocap_position_sigma_m,
            "placement_yaw_sigma_deg": deg(sr.placement_yaw_sigma_rad)}


def _sim(name: str):
    return field(default_factory=lambda: sim_robot_fields(default_sim_robot())[name])


@dataclass(frozen=True)
class ExperimentConfig:
    """One experiment: which gaits on which path, how many trials, the seed and the models."""

    gaits: tuple[str, ...] = GAITS
    path: str = "straight"
    trials: int = 7
    seed: int = 0
    distance_m: float = 1.0                 # straight line length
    right_angle_steps: int = 4              # per leg of the right angle
    theta1_init_deg: float = 30.0
    # the simulated robot (SIM_ROBOT_FIELDS): by default params_data/sim_robot.toml's values
    hip_yaw_zero_sigma_deg: float = _sim("hip_yaw_zero_sigma_deg")
    pitch_knee_zero_sigma_deg: float = _sim("pitch_knee_zero_sigma_deg")
    backlash_deg: float = _sim("backlash_deg")
    backlash_spread: float = _sim("backlash_spread")      # each joint's play in backlash * [1 -+ spread]
    backlash_joints: tuple[str, ...] = _sim("backlash_joints")
    # the servos' stiffness: the position error at which their torque saturates (kp = stall / it)
    servo_saturation_error_deg: float = _sim("servo_saturation_error_deg")
    servo_damping_ratio: float = _sim("servo_damping_ratio")
    # (motors, arms, battery) shares of the frame's mass (the body less the legs); the plate the rest
    frame_mass_share: tuple[float, float, float] = _sim("frame_mass_share")
    # the robot's centre of mass off the hips' centre, (forward, right), m (the battery carries it)
    com_offset_m: tuple[float, float] = _sim("com_offset_m")
    friction_range: tuple[float, float] = _sim("friction_range")
    # the grip's log-normal spread from one floor tile to the next (0: one grip per trial)
    friction_patch_sigma: float = _sim("friction_patch_sigma")
    mocap_position_sigma_m: float = _sim("mocap_position_sigma_m")
    # the sim_robot.toml the defaults above came from (a label: the values are the fields')
    sim_robot_path: str = field(default_factory=lambda: default_sim_robot().path)
    placement_sigma_m: float = 0.003
    # the spread of each trial's starting heading (the robot set down by hand)
    placement_yaw_sigma_deg: float = _sim("placement_yaw_sigma_deg")
    settle_s: float = 0.5
    hip_yaw_servo: str | None = None        # what-if: another MX model on the hip yaws
    closed_loop: bool = False               # the companion keeps the line (its LineKeeper) or WALK_TOs
    closed_loop_mode: str = "cycles"        # one of CLOSED_LOOP_MODES
    walk_axis: str = WALK_AXES[0]           # one of WALK_AXES (the first, "paper", by default)
    # research overrides of the line keeper's gains ("gain", "integral_gain" of the per-cycle
    # law; BodyTrimController's "k_cross", "k_rate", "k_heading")
    trim_gains: tuple[tuple[str, float], ...] = ()
    terrain: str = "plane"                  # or "bumps": seeded heightfield, flat start pad
    video: bool = False
    assist: tuple[float, ...] = ()          # rotor-assist weight fractions to sweep (0 = FC on, rotors off)
    # every trial of the plain protocol with the rotors carrying this share (a --compare variant
    # "<variant>-assist<F>": ROTOR_ASSIST before the walk); None or 0: the rotors stay off (the FC
    # is always there, disarmed, as on the robot; the sway and energy figures come with a number)
    walk_assist: float | None = None
    # research override of params_data/assist.toml straight_canter_min_weight_fraction (None: the
    # params' value): the sweep that measured the minimum runs below it (bench/assisted_canter_min.py)
    straight_canter_min_override: float | None = None
    # research overrides of assist.toml's [fc] table, e.g. (("MOT_SPIN_MIN", 0.0),): the values the
    # companion sets on the FC for an assisted walk (with the rotors' spin-min floor every armed
    # level below 6 x MOT_SPIN_MIN x max thrust is the same)
    fc_param_overrides: tuple[tuple[str, float], ...] = ()
    # joint zero corrections (4 x 3, rad; true joint = reported + c) from morphogear calibrate:
    # goals go out minus them, encoder angles come in plus them, as the companion's servo map does
    calibration_rad: tuple | None = None
    calibration_source: str = ""
    # what reaches the companion (POSE_SOURCES): the mocap, or nothing (leg odometry + FC yaw)
    pose_source: str = "mocap"
    # the mocap reaches the companion this much after it was taken (s): a mocap system's and a
    # network's latency (0: at the next FC step)
    pose_delay_s: float = 0.0
    # the world's physics rate (Hz; foundation.rates.PHYSICS_HZ by default); it must be a whole
    # multiple of the FC loop (400 Hz)
    physics_hz: float | None = None

    def walk_direction_rad(self, gait: str) -> float:
        """The body-frame direction ``gait`` walks the path's first leg in (:data:`WALK_AXES`):
        0 between the legs, or along the right front leg's axis."""
        along = self.walk_axis == "paper" and VARIANT_OF.get(gait, gait) in ALONG_LEG_GAITS
        return ALONG_LEG_RAD if along else 0.0

    @property
    def straight_canter_min(self) -> float:
        return self.assist_params.straight_canter_min_weight_fraction

    @property
    def assist_params(self):
        """The companion's params_data/assist.toml (validated), with the research overrides."""
        import dataclasses

        from foundation.assist_params import load_assist

        a = load_assist()
        over = {}
        if self.straight_canter_min_override is not None:
            over["straight_canter_min_weight_fraction"] = float(self.straight_canter_min_override)
        if self.fc_param_overrides:
            over["fc"] = tuple({**a.fc_params, **dict(self.fc_param_overrides)}.items())
        return dataclasses.replace(a, **over) if over else a

    def fc_params(self):
        """The FC stub's params: its defaults (params_data/fc_defaults.parm); an assisted walk's values
        are set on it by the companion (PARAM_SET), as on the robot."""
        from mav_sim_stub.fc.params_store import FcParams

        return FcParams.load()

    def rates(self):
        from foundation.rates import Rates

        return Rates.checked() if self.physics_hz is None else Rates.checked(physics_hz=float(self.physics_hz))

    def program_config(self, assist: float | None = None):
        """The companion's options for this experiment (what ``morphogear companion`` takes)."""
        from companion.program import ProgramConfig

        keep = self.closed_loop
        return ProgramConfig(body_trim_hz=LINE_KEEPING_HZ if keep else 0.0,
                             line_keeping="ticks" if keep and self.closed_loop_mode == "ticks" else "cycles",
                             line_keeping_overrides=tuple(self.trim_gains))

    @classmethod
    def for_sim_robot(cls, sim_robot: SimRobotParams, **kw) -> ExperimentConfig:
        """A configuration whose robot is ``sim_robot`` (another params folder's, a fit's)."""
        return cls(**{**sim_robot_fields(sim_robot), "sim_robot_path": sim_robot.path, **kw})

    def sim_robot_label(self) -> str:
        """Which robot this simulates: the sim_robot.toml its values come from and where that
        file's values came from, and every value set here that differs from the file's."""
        try:
            sr = sim_robot_at(self.sim_robot_path)
        except ParamsError:
            return f"a simulated robot of explicit values ({self.sim_robot_path} not readable)"
        diffs = [f"{k} {_plain(getattr(self, k))} (file: {_plain(v)})" for k, v in sim_robot_fields(sr).items()
                 if _plain(getattr(self, k)) != _plain(v)]
        return sr.source + ("; changed here: " + ", ".join(diffs) if diffs else "")

    def __post_init__(self):
        for name in ("backlash_joints", "friction_range", "frame_mass_share", "com_offset_m", "gaits"):
            v = getattr(self, name)
            if isinstance(v, list):            # a spec file's list: the frozen value keeps a tuple
                object.__setattr__(self, name, tuple(v))
        for g in self.gaits:
            if g not in GAITS:
                raise ExperimentError(f"unknown gait {g!r} (choose from {', '.join(GAITS)})")
        if not self.gaits:
            raise ExperimentError("no gait chosen")
        if self.path not in PATHS:
            raise ExperimentError(f"unknown path {self.path!r} (choose from {', '.join(PATHS)})")
        if self.path == "right-angle" and self.gaits != ("trot",):
            raise ExperimentError("the paper's right-angle path is walked with the trot only (--gait trot)")
        if not (isinstance(self.trials, int) and self.trials >= 1):
            raise ExperimentError(f"trials must be a whole number >= 1, got {self.trials!r}")
        if not (math.isfinite(self.distance_m) and self.distance_m > 0):
            raise ExperimentError(f"distance must be positive, got {self.distance_m!r}")
        if self.right_angle_steps < 1:
            raise ExperimentError(f"right_angle_steps must be >= 1, got {self.right_angle_steps}")
        for name in ("hip_yaw_zero_sigma_deg", "pitch_knee_zero_sigma_deg", "backlash_deg",
                     "placement_sigma_m", "placement_yaw_sigma_deg", "settle_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ExperimentError(f"{name} must be >= 0, got {v!r}")
        if self.placement_yaw_sigma_deg > PLACEMENT_YAW_SIGMA_MAX_DEG:
            raise ExperimentError(f"placement_yaw_sigma_deg must be in [0, {PLACEMENT_YAW_SIGMA_MAX_DEG:g}], "
                                  f"got {self.placement_yaw_sigma_deg!r}")
        if self.closed_loop_mode not in CLOSED_LOOP_MODES:
            raise ExperimentError(f"closed_loop_mode must be one of {', '.join(CLOSED_LOOP_MODES)}, "
                                  f"got {self.closed_loop_mode!r}")
        if not (math.isfinite(self.pose_delay_s) and 0.0 <= self.pose_delay_s <= 0.5):
            raise ExperimentError(f"pose_delay_s must be in [0, 0.5] s, got {self.pose_delay_s!r}")
        check_walk_axis(self.walk_axis)
        if self.pose_source not in POSE_SOURCES:
            raise ExperimentError(f"pose_source must be one of {', '.join(POSE_SOURCES)}, got {self.pose_source!r}")
        if self.calibration_rad is not None:
            c = np.asarray(self.calibration_rad, dtype=float)
            if c.shape != (4, 3) or not np.all(np.isfinite(c)):
                raise ExperimentError(f"calibration_rad must be finite (4, 3), got shape {c.shape}")
        if self.terrain not in ("plane", "bumps"):
            raise ExperimentError(f"terrain must be 'plane' or 'bumps', got {self.terrain!r}")
        smo = self.straight_canter_min_override
        if smo is not None and not (isinstance(smo, (int, float)) and math.isfinite(smo) and 0.0 <= smo < 1.0):
            raise ExperimentError(f"straight_canter_min_override must be in [0, 1), got {smo!r}")
        if self.hip_yaw_servo not in (None, "MX-28", "MX-64", "MX-106"):
            raise ExperimentError(f"hip_yaw_servo must be MX-28, MX-64 or MX-106, got {self.hip_yaw_servo!r}")
        if self.assist and self.walk_assist is not None:
            raise ExperimentError("an assist sweep (assist) and a fixed walk_assist exclude each other")
        # ROTOR_ASSIST above the companion's max_weight_fraction is refused by the companion (the
        # FC would take the walking robot for flying): such a level's trials end refused, with
        # its reason; a level that is not a fraction at all is a configuration error
        for a in ([self.walk_assist] if self.walk_assist is not None else []) + list(self.assist or ()):
            if not (isinstance(a, (int, float)) and math.isfinite(a) and 0.0 <= a < 1.0):
                raise ExperimentError(f"assist fraction {a!r} outside [0, 1)")
        if self.physics_hz is not None:
            try:
                self.rates()
            except ValueError as exc:
                raise ExperimentError(f"physics_hz: {exc}") from None
        if self.path == "right-angle" and self.closed_loop_mode == "walk-to" and not self.closed_loop:
            raise ExperimentError("closed_loop_mode walk-to needs closed_loop")
        if len(self.friction_range) != 2:
            raise ExperimentError(f"friction_range must be (lo, hi), got {self.friction_range!r}")
        lo, hi = self.friction_range
        if not (0 < lo <= hi):
            raise ExperimentError(f"friction range must satisfy 0 < lo <= hi, got {self.friction_range}")
        if not (isinstance(self.friction_patch_sigma, (int, float)) and math.isfinite(self.friction_patch_sigma)
                and 0.0 <= self.friction_patch_sigma <= FRICTION_PATCH_SIGMA_MAX):
            raise ExperimentError(f"friction_patch_sigma must be in [0, {FRICTION_PATCH_SIGMA_MAX:g}], "
                                  f"got {self.friction_patch_sigma!r}")
        bad = [j for j in self.backlash_joints if j not in LEG_JOINTS]
        if bad or not self.backlash_joints:
            raise ExperimentError(f"backlash_joints must be leg joints from {', '.join(LEG_JOINTS)}, "
                                  f"got {self.backlash_joints!r}")
        if not (math.isfinite(self.backlash_spread) and 0.0 <= self.backlash_spread < 1.0):
            raise ExperimentError(f"backlash_spread must be in [0, 1), got {self.backlash_spread!r}")
        for name in ("servo_saturation_error_deg", "servo_damping_ratio"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ExperimentError(f"{name} must be > 0, got {v!r}")
        if not (math.isfinite(self.mocap_position_sigma_m) and self.mocap_position_sigma_m >= 0):
            raise ExperimentError(f"mocap_position_sigma_m must be >= 0, got {self.mocap_position_sigma_m!r}")
        fms = self.frame_mass_share
        if not (len(fms) == 3 and all(isinstance(x, (int, float)) and math.isfinite(x) and x >= 0 for x in fms)
                and sum(fms) < 1.0):
            raise ExperimentError(f"frame_mass_share (motors, arms, battery) must be 3 shares >= 0 summing "
                                  f"below 1 (the plate gets the rest), got {fms!r}")
        com = self.com_offset_m
        if not (len(com) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                                      and abs(x) <= COM_OFFSET_MAX_M for x in com)):
            raise ExperimentError(f"com_offset_m (forward, right) must be 2 numbers within +-{COM_OFFSET_MAX_M:g} m, "
                                  f"got {com!r}")
        if any(com) and fms[2] <= 0:
            raise ExperimentError(f"com_offset_m {com!r} needs a battery to carry it (frame_mass_share's battery is 0)")

    def robot(self, base: RobotParams | None = None) -> RobotParams:
        """The robot of the experiment: params as loaded, with the hip-yaw servo swapped if asked."""
        import dataclasses

        robot = base or load_robot()
        if self.hip_yaw_servo is None:
            return robot
        servos = tuple(dataclasses.replace(s, model=self.hip_yaw_servo) if s.joint == "hip_yaw" else s
                       for s in robot.servos)
        return dataclasses.replace(robot, servos=servos)

    def error_model(self):
        from mav_sim_stub.physics.servo import ErrorModel

        return ErrorModel(zero_sigma_rad=(math.radians(self.hip_yaw_zero_sigma_deg),
                                          math.radians(self.pitch_knee_zero_sigma_deg),
                                          math.radians(self.pitch_knee_zero_sigma_deg)),
                          play_rad=math.radians(self.backlash_deg), play_spread=float(self.backlash_spread),
                          play_joints=tuple(self.backlash_joints),
                          saturation_error_rad=math.radians(self.servo_saturation_error_deg),
                          damping_ratio=float(self.servo_damping_ratio),
                          frame_mass_share=tuple(float(x) for x in self.frame_mass_share),
                          com_offset_m=tuple(float(x) for x in self.com_offset_m))


def _plain(v):
    """A field's value as it compares and prints (tuples of floats rounded, lists as tuples)."""
    if isinstance(v, (list, tuple)):
        return tuple(_plain(x) for x in v)
    if isinstance(v, float):
        return round(v, 9)
    return v


def reference_path(path: str, distance_m: float, leg_m: float) -> Polyline:
    """The reference path from the nominal start, (north, east) m: the straight line, or the
    right angle (forward, then right)."""
    if path == "straight":
        return Polyline([[0.0, 0.0], [distance_m, 0.0]])
    if path == "right-angle":
        return Polyline([[0.0, 0.0], [leg_m, 0.0], [leg_m, leg_m]])
    raise ExperimentError(f"unknown path {path!r}")


def experiment_gait_params(theta1_init_deg: float, base: GaitParams | None = None) -> GaitParams:
    gp = base or load_gait()
    return with_overrides(gp, common=with_overrides(gp.common, theta1_init_rad=math.radians(theta1_init_deg)))


TARGETS = {("straight", "trot"): (0.5, 1.5), ("straight", "gallop"): (0.8, None), ("right-angle", "trot"): (1.5, None)}
VARIANTS = {
    "open": ("open loop", {}),
    "closed": ("closed loop, mocap", {"closed_loop": True}),
    "closed-estimator": ("closed loop, mocap (its estimator fuses mocap + leg odometry + FC yaw)",
                         {"closed_loop": True, "pose_source": "estimator"}),
    "closed-odometry": ("closed loop, leg odometry + IMU only", {"closed_loop": True, "pose_source": "odometry"}),
    "closed-ticks": ("closed loop, mocap, + body trim within cycles", {"closed_loop": True, "closed_loop_mode": "ticks"}),
    "closed-ticks-odometry": ("closed loop, leg odometry + IMU only, + body trim within cycles",
                              {"closed_loop": True, "closed_loop_mode": "ticks", "pose_source": "odometry"}),
    "calibrated": ("calibrated, open loop", {"_cal": True}),
    "calibrated-closed": ("calibrated, closed loop, mocap", {"_cal": True, "closed_loop": True}),
    "calibrated-closed-odometry": ("calibrated, closed loop, leg odometry + IMU only",
                                   {"_cal": True, "closed_loop": True, "pose_source": "odometry"}),
}
DEFAULT_VARIANTS = ("open", "closed", "calibrated", "calibrated-closed", "calibrated-closed-odometry")


ASSIST_SUFFIX = "-assist"


def split_variant(name: str) -> tuple[str, float | None]:
    """``"closed-assist0.4"`` -> ``("closed", 0.4)``: a variant of :data:`VARIANTS` walked with the
    rotors carrying that share of the weight (the FC holding the body level); no suffix: None."""
    base, sep, frac = name.rpartition(ASSIST_SUFFIX)
    if not sep or base not in VARIANTS:
        return name, None
    try:
        a = float(frac)
    except ValueError:
        raise ExperimentError(f"variant {name!r}: expected {base}{ASSIST_SUFFIX}<weight fraction>") from None
    return base, a


def variant_label(name: str) -> str:
    base, a = split_variant(name)
    return VARIANTS[base][0] + ("" if a is None else f", rotor assist {a:g}")


def variant_config(cfg: ExperimentConfig, name: str, calibration_rad=None, calibration_source: str = "") -> ExperimentConfig:
    """``cfg`` as variant ``name`` of :data:`VARIANTS` (optionally ``<name>-assist<F>``: with the
    rotors carrying F of the weight); calibrated ones need the calibration."""
    import dataclasses

    name, walk_assist = split_variant(name)
    if name not in VARIANTS:
        raise ExperimentError(f"unknown variant {name!r} (one of {', '.join(VARIANTS)}, "
                              f"each also as <variant>{ASSIST_SUFFIX}<weight fraction>)")
    over = dict(VARIANTS[name][1])
    cal = over.pop("_cal", False)
    if cal and calibration_rad is None:
        raise ExperimentError(f"variant {name} needs a calibration (morphogear calibrate --seed {cfg.seed})")
    return dataclasses.replace(cfg, closed_loop=over.get("closed_loop", False), walk_assist=walk_assist,
                               closed_loop_mode=over.get("closed_loop_mode", "cycles"),
                               pose_source=over.get("pose_source", "mocap"),
                               calibration_rad=calibration_rad if cal else None,
                               calibration_source=calibration_source if cal else "")

