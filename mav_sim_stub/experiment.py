"""The paper's walking experiments (MorphoGear, section V), run in the lockstep simulator.

Protocol (as the paper): the robot stands with theta1_init = 30 deg, walks open loop, and a
100 Hz mocap records the body's path; the error is the cross-track distance from the reference
line. ``straight``: 1 m forward. ``right-angle``: 4 trot steps forward, then 4 to the right
without turning (a step = ``step_length_m`` of body travel, 0.21 m in the paper). Seven trials
per gait.

Metrics, as the paper computes them: per trial the RMSE of the cross-track error over all
mocap samples of the trial and its maximum; overall, the RMSE over the pooled samples of all
trials and the maximum over all. A trial that falls, refuses or blows up has no metrics: it is
listed with its reason and left out of the overall figures (and counted).

What varies between trials, and why: the robot is the same one in every trial (its joint zero
errors and backlash are drawn once from ``seed``, as one physical robot has one calibration);
each trial draws its placement on the floor (position sigma 3 mm, heading sigma 0.5 deg, the
paper reports <= 0.48 cm initial spread), where in its play each joint starts, the floor's
friction under the feet (0.7-0.9) and the mocap noise.
"""

from __future__ import annotations

import collections
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from foundation.errors import MorphoGearError
from foundation.params import GaitParams, RobotParams, load_gait, load_robot, with_overrides
from modes.walk.follow import CORRECTION_WINDOWS, INTEGRAL_GAINS, CycleCorrectionLaw  # noqa: F401 (re-exported)

GAITS = ("trot", "canter", "gallop")
# Gait variants the experiment runs beside a gait: (variant, the gait whose seeds it shares).
# The straight-body canter walks only with rotor assist, so only in an --assist sweep.
ASSIST_VARIANTS = {"canter": ("canter_assisted",)}
VARIANT_OF = {v: g for g, vs in ASSIST_VARIANTS.items() for v in vs}
PLAN_LABEL = {"canter": "paper's canter plan (zig-zag body)", "canter_assisted": "straight-body canter plan"}
PATHS = ("straight", "right-angle")
POSE_SOURCES = ("mocap", "estimator", "odometry")
# "cycles": per-cycle corrections (GaitEngine.correct); "ticks": those plus the within-cycle body
# trim (GaitEngine.trim) at the pose rate; "steps": every step a command re-aimed from the pose
CLOSED_LOOP_MODES = ("cycles", "ticks", "steps")
LOOP_LABELS = {"cycles": "closed loop (per-cycle corrections)",
               "ticks": "closed loop (per-cycle corrections + body trim at the pose rate)",
               "steps": "closed loop (re-aimed each step)"}

# The paper's Tables I-IV: per-trial (RMSE cm, max cm) and overall.
PAPER = {
    ("straight", "trot"): {"table": "I", "trials": [(1.9, 6.7), (1.9, 8.2), (1.4, 4.3), (2.6, 5.5), (1.8, 4.0), (2.1, 4.4), (1.8, 5.4)], "overall": (1.9, 8.2)},
    ("straight", "canter"): {"table": "II", "trials": [(5.1, 11.3), (5.9, 15.7), (8.2, 21.1), (7.2, 18.6), (6.9, 17.9), (5.1, 11.2), (4.9, 10.9)], "overall": (6.2, 21.1)},
    ("straight", "gallop"): {"table": "III", "trials": [(1.6, 5.1), (2.7, 6.0), (1.0, 3.1), (3.5, 11.1), (2.9, 6.9), (2.3, 6.3), (2.3, 9.7)], "overall": (2.3, 11.1)},
    ("right-angle", "trot"): {"table": "IV", "trials": [(5.0, 11.3), (6.9, 14.6), (10.2, 19.6), (8.0, 16.8), (6.8, 20.7), (6.7, 14.8), (5.4, 11.9)], "overall": (7.0, 20.7)},
}


class ExperimentError(MorphoGearError, ValueError):
    """A bad experiment configuration (unknown gait or path, non-positive counts)."""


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
    hip_yaw_zero_sigma_deg: float = 1.0
    pitch_knee_zero_sigma_deg: float = 0.5
    backlash_deg: float = 0.5
    backlash_joints: tuple[str, ...] = ("hip_yaw",)
    placement_sigma_m: float = 0.003
    placement_yaw_sigma_deg: float = 0.5
    friction_range: tuple[float, float] = (0.7, 0.9)
    settle_s: float = 0.5
    hip_yaw_servo: str | None = None        # what-if: another MX model on the hip yaws
    closed_loop: bool = False               # per-cycle corrections from the mocap (CycleCorrector)
    closed_loop_mode: str = "cycles"        # one of CLOSED_LOOP_MODES
    trim_gains: tuple[tuple[str, float], ...] = ()   # BodyTrimController gains for "ticks" (research)
    terrain: str = "plane"                  # or "bumps": seeded heightfield, flat start pad
    video: bool = False
    assist: tuple[float, ...] = ()          # rotor-assist weight fractions to sweep (0 = FC on, rotors off)
    # every trial of the plain protocol with the rotors carrying this share (a --compare variant
    # "<variant>-assist<F>"; 0.0 = the FC rides along disarmed, for the sway and energy figures);
    # None: no FC at all
    walk_assist: float | None = None
    # research override of params/assist.toml straight_canter_min_weight_fraction (None: the
    # params' value): the sweep that measured the minimum runs below it (bench/assisted_canter_min.py)
    straight_canter_min_override: float | None = None
    # research overrides of assist.toml's [fc] table, e.g. (("MOT_SPIN_MIN", 0.0),): with the
    # rotors' spin-min floor every armed level below 6 x MOT_SPIN_MIN x max thrust is the same
    fc_param_overrides: tuple[tuple[str, float], ...] = ()
    # joint zero corrections (4 x 3, rad; true joint = reported + c) from morphogear calibrate:
    # goals go out minus them, encoder angles come in plus them, as the companion's servo map does
    calibration_rad: tuple | None = None
    calibration_source: str = ""
    # what the closed loop steers by: "mocap" (the raw 100 Hz mocap), "estimator" (the ground
    # estimator fusing mocap, leg odometry and the IMU yaw) or "odometry" (the estimator on leg
    # odometry and the IMU yaw only: no external pose)
    pose_source: str = "mocap"
    # research: the closed loop sees its pose this much late (s), as the running companion does
    # (mocap or estimate over UDP, the line keeper's own period); see DelayedPose
    pose_delay_s: float = 0.0

    @property
    def straight_canter_min(self) -> float:
        if self.straight_canter_min_override is not None:
            return float(self.straight_canter_min_override)
        return self.assist_params.straight_canter_min_weight_fraction

    @property
    def assist_params(self):
        """params/assist.toml (validated), for rotor-assisted trials."""
        from foundation.assist_params import load_assist

        return load_assist()

    def fc_params(self):
        """The FC stub's params for an assist trial: defaults plus assist.toml's [fc] table."""
        from mav_sim_stub.fc.params_store import FcParams

        return FcParams.load(**{**self.assist_params.fc_params, **dict(self.fc_param_overrides)})

    def __post_init__(self):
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
        if self.closed_loop_mode not in CLOSED_LOOP_MODES:
            raise ExperimentError(f"closed_loop_mode must be one of {', '.join(CLOSED_LOOP_MODES)}, "
                                  f"got {self.closed_loop_mode!r}")
        if not (math.isfinite(self.pose_delay_s) and 0.0 <= self.pose_delay_s <= 0.5):
            raise ExperimentError(f"pose_delay_s must be in [0, 0.5] s, got {self.pose_delay_s!r}")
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
        if self.assist:
            # closed loop with assist is allowed: the follower steers through the same per-cycle
            # corrections (GaitEngine.correct) whatever carries the weight, and the FC's attitude
            # hold levels the body at the current yaw, so it never fights a heading correction
            if self.walk_assist is not None:
                raise ExperimentError("an assist sweep (assist) and a fixed walk_assist exclude each other")
        # the lockstep sim may sweep above the companion's max_weight_fraction (a what-if: the real
        # FC reads the robot as flying there), never to the lift-off cap
        cap = self.assist_params.lift_cap_weight_fraction
        for a in ([self.walk_assist] if self.walk_assist is not None else []) + list(self.assist or ()):
            if not (isinstance(a, (int, float)) and math.isfinite(a) and 0.0 <= a < cap):
                raise ExperimentError(f"assist fraction {a!r} outside [0, {cap:g}) "
                                      "(params/assist.toml lift_cap_weight_fraction)")
        lo, hi = self.friction_range
        if not (0 < lo <= hi):
            raise ExperimentError(f"friction range must satisfy 0 < lo <= hi, got {self.friction_range}")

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
                          play_rad=math.radians(self.backlash_deg), play_joints=tuple(self.backlash_joints))


# ---------------------------------------------------------------------------------------------
# Metrics


def reference_path(path: str, distance_m: float, leg_m: float) -> np.ndarray:
    """Reference polyline (K, 2) in (north, east) metres from the nominal start."""
    if path == "straight":
        return np.array([[0.0, 0.0], [distance_m, 0.0]])
    if path == "right-angle":
        return np.array([[0.0, 0.0], [leg_m, 0.0], [leg_m, leg_m]])
    raise ExperimentError(f"unknown path {path!r}")


def _t_bounds(n_segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-segment bounds of the projection parameter: the path's open ends extend (behind the
    start, past the end), its corners do not."""
    lo, hi = np.zeros(n_segments), np.ones(n_segments)
    lo[0], hi[-1] = -np.inf, np.inf
    return lo, hi


def cross_track_m(points_ne: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance (N,) of each point across the path (m, >= 0): to the nearest segment of the
    polyline, with the first segment extended behind the start and the last past the end.

    The paper's measure is the deviation to the side of the trajectory; a body that rocks back
    behind the start line or stops past the end is not off the path. (Until 2026-12-13 the
    segments were clipped at the ends too, which counted that along-track rocking: the closed-loop
    trot's RMSE was 1.42 cm across and 1.75 cm with it, seed 0.)
    """
    p = np.asarray(points_ne, dtype=float)[:, None, :]
    a = polyline[:-1][None]
    b = polyline[1:][None]
    ab = b - a
    lo, hi = _t_bounds(len(polyline) - 1)
    t = np.clip(np.sum((p - a) * ab, axis=-1) / np.sum(ab * ab, axis=-1), lo, hi)
    nearest = a + t[..., None] * ab
    return np.min(np.linalg.norm(p - nearest, axis=-1), axis=1)


def signed_lateral_m(points_ne: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Signed offset across the path (as :func:`cross_track_m`): positive to the right of the
    direction of travel."""
    p = np.asarray(points_ne, dtype=float)
    a, b = polyline[:-1], polyline[1:]
    lo, hi = _t_bounds(len(a))
    best = np.zeros(len(p))
    dist = np.full(len(p), np.inf)
    for i in range(len(a)):
        ab = b[i] - a[i]
        t = np.clip(((p - a[i]) @ ab) / (ab @ ab), lo[i], hi[i])
        rel = p - (a[i] + t[:, None] * ab)
        di = np.linalg.norm(rel, axis=1)
        cross = ab[0] * rel[:, 1] - ab[1] * rel[:, 0]     # (north, east): + = right of travel
        take = di < dist
        dist[take] = di[take]
        best[take] = np.sign(cross[take]) * di[take]
    return best


# ---------------------------------------------------------------------------------------------
# Closed loop: re-aim every step from the mocap (what the paper's open-loop runs lacked)


def _arc_position(p: np.ndarray, polyline: np.ndarray) -> tuple[float, float]:
    """(arc length of the nearest point of the polyline to p, total length), metres."""
    best_d, best_s, s0 = np.inf, 0.0, 0.0
    for a, b in zip(polyline[:-1], polyline[1:], strict=True):
        ab = b - a
        n2 = float(ab @ ab)
        t = min(1.0, max(0.0, float((p - a) @ ab) / n2))
        d = float(np.linalg.norm(p - (a + t * ab)))
        if d < best_d:
            best_d, best_s = d, s0 + t * math.sqrt(n2)
        s0 += math.sqrt(n2)
    return best_s, s0


def _point_at(polyline: np.ndarray, s: float) -> np.ndarray:
    for a, b in zip(polyline[:-1], polyline[1:], strict=True):
        n = float(np.linalg.norm(b - a))
        if s <= n:
            return a + (b - a) * (s / n)
        s -= n
    return polyline[-1].copy()


@dataclass
class PathFollower:
    """Closed-loop walking along a reference polyline: one gait cycle per command, each aimed
    from the latest mocap pose at a point one step ahead on the line; a heading error beyond
    ``max_yaw_error_rad`` is turned out first (the body walks without turning otherwise).

    ``__call__`` returns the next command or None when the end of the line is less than half a
    step away (shorter steps barely move the body: the feet slide instead) or after
    ``max_commands``. The paper's authors ran a step-length MPC on Vicon poses in a
    separate node; this is the simplest member of that family.
    """

    gait: str
    polyline: np.ndarray
    step_m: float
    pose_fn: Callable
    max_yaw_error_rad: float = math.radians(3.0)
    max_commands: int = 15
    rotor_assist: float = 0.0       # the share the rotors carry, declared with every step
    issued: int = 0
    gave_up: str = ""

    def __call__(self):
        from modes.walk.engine import TurnCommand, WalkCommand

        pose = self.pose_fn()
        if pose is None:
            self.gave_up = "no mocap pose"
            return None
        if self.issued >= self.max_commands:
            s, total = _arc_position(np.asarray(pose.position_ned_m[:2], dtype=float), self.polyline)
            self.gave_up = (f"gave up after {self.issued} commands {total - s:.2f} m short of the end "
                            "(the steps do not move the body far enough)")
            return None
        p = np.asarray(pose.position_ned_m[:2], dtype=float)
        yaw = pose.yaw_rad
        self.issued += 1
        if abs(yaw) > self.max_yaw_error_rad:
            return TurnCommand(yaw_rad=-yaw)
        s, total = _arc_position(p, self.polyline)
        if total - s < 0.5 * self.step_m:
            return None
        target = _point_at(self.polyline, min(total, s + self.step_m))
        d = target - p
        dist = float(np.linalg.norm(d))
        direction_world = math.atan2(d[1], d[0])          # from north, clockwise (NED)
        return WalkCommand(gait=self.gait, direction_rad=direction_world - yaw,
                           distance_m=min(dist, self.step_m), rotor_assist=self.rotor_assist)


@dataclass
class CycleCorrector:
    """Closed loop through the gait engine's per-cycle corrections (``GaitEngine.correct``):
    :class:`modes.walk.follow.CycleCorrectionLaw` fed at every tick with the pose's signed
    cross-track offset against the reference polyline and its heading (the path's bearing is 0
    here: the trials start facing along it). Corrections saturate at the engine's declared
    bounds (3 cm, 3 deg per cycle), as any actuator does; ``saturated`` counts how often. (5 cm
    / 5 deg bounds gained 0.1 cm on the straight line and made 4 of 7 right-angle trials fail.)
    """

    polyline: np.ndarray
    pose_fn: Callable
    gain: float = 1.0
    integral_gain: float | None = None       # None: INTEGRAL_GAINS of the gait
    windows: dict = field(default_factory=lambda: dict(CORRECTION_WINDOWS))
    corrections: int = 0
    saturated: int = 0
    _law: CycleCorrectionLaw | None = None

    def __call__(self, engine, out) -> None:
        if self._law is None:
            self._law = CycleCorrectionLaw(self.gain, self.integral_gain, self.windows)
        pose = self.pose_fn() if out.state == "walking" else None
        cross = heading = t = None
        if pose is not None:
            cross = float(signed_lateral_m(np.asarray(pose.position_ned_m[None, :2]), self.polyline)[0])
            heading, t = pose.yaw_rad, pose.time_s
        c = self._law.update(out.state, out.cycle, out.phase, out.gait, cross, heading, t,
                             engine.max_lateral_m, engine.max_heading_rad)
        if c is None:
            return
        self.saturated += int(c.saturated)
        engine.correct(lateral_m=c.lateral_m, heading_rad=c.heading_rad)
        self.corrections += 1


# BodyTrimController gains per gait for --closed-loop ticks (7 trials, seed 0, straight line,
# mocap): the cross-track rate term is what helps (trot k_rate 0 -> 0.2 -> 0.3: RMSE 2.3 -> 1.9
# -> 1.7 cm; 0.4 gave 1.6 on 2 trials with more saturation); the gallop is best at 0.2 (1.3 cm;
# 0.3: 1.5). Faster trim rates than the engine's 0.1 m/s made the trot worse (0.2 m/s: 3.9 cm).
TRIM_GAINS = {"trot": {"k_cross": 1.0, "k_rate": 0.3}, "canter": {"k_cross": 1.0, "k_rate": 0.2},
              "gallop": {"k_cross": 1.0, "k_rate": 0.2}}


class DelayedPose:
    """A pose source (a callable returning an object with ``time_s``, or None) seen ``delay_s``
    late: each call polls the source and returns the newest pose at least ``delay_s`` older than
    the newest one seen (None until there is one). What the running companion's line keeper
    steers by is late like this (the mocap or the estimate over UDP, its own 50 Hz period); the
    lockstep closed loop is otherwise synchronous."""

    def __init__(self, source: Callable, delay_s: float):
        if not (math.isfinite(delay_s) and delay_s >= 0.0):
            raise ValueError(f"delay must be finite and >= 0, got {delay_s!r}")
        self.source, self.delay_s = source, float(delay_s)
        self._buf: collections.deque = collections.deque()

    def __call__(self):
        p = self.source()
        if p is not None and (not self._buf or p.time_s > self._buf[-1].time_s):
            self._buf.append(p)
        if not self._buf:
            return None
        cutoff = self._buf[-1].time_s - self.delay_s + 1e-9
        while len(self._buf) > 1 and self._buf[1].time_s <= cutoff:
            self._buf.popleft()
        return self._buf[0] if self._buf[0].time_s <= cutoff else None


@dataclass
class TickCorrector:
    """Closed loop within each cycle: at every new pose (100 Hz mocap, or the estimator's
    estimate) a :class:`modes.walk.follow.BodyTrimController` sets the gait engine's body trim
    (``GaitEngine.trim``) from the signed cross-track offset and the heading; the per-cycle
    corrections (``cycles``, a :class:`CycleCorrector`) keep running beside it, for the drift
    the trim hands over at each cycle boundary. ``saturated`` counts trims beyond the engine's
    bounds; ``refused`` the trims the engine refused (the rest of the cycle cannot take them: less
    of the step toward it is tried, then without its yaw, then the present target kept)."""

    polyline: np.ndarray
    pose_fn: Callable
    cycles: CycleCorrector | None = None
    gains: dict = field(default_factory=dict)
    controller: object = None
    trims: int = 0
    saturated: int = 0
    refused: int = 0
    _last_t: float = -1.0
    _walking: bool = False

    def __call__(self, engine, out) -> None:
        from modes.walk.engine import GaitError
        from modes.walk.follow import BodyTrimController

        if self.cycles is not None:
            self.cycles(engine, out)
        if self.controller is None:
            self.controller = BodyTrimController(max_lateral_m=engine.max_trim_lateral_m,
                                                 max_yaw_rad=engine.max_trim_yaw_rad, **self.gains)
        if out.state != "walking":
            if self._walking:
                self.controller.reset()
            self._walking = False
            return
        self._walking = True
        pose = self.pose_fn()
        if pose is None or pose.time_s == self._last_t:
            return
        self._last_t = pose.time_s
        st = engine.trim_status
        if not st.available:
            return
        e = float(signed_lateral_m(np.asarray(pose.position_ned_m[None, :2]), self.polyline)[0])
        self.controller.max_lateral_m, self.controller.max_yaw_rad = st.max_lateral_m, st.max_yaw_rad
        c = self.controller.update(pose.time_s, e, pose.yaw_rad, st.handed_lateral_m, st.handed_yaw_rad)
        # a trim the rest of the cycle cannot take is refused (GaitReachError): try less of the
        # step from the present trim toward it, then the lateral step without the yaw step (the
        # yaw trim costs the trot's hip yaws most of their reach), then keep the present target.
        # (Without the last two the right angle's maximum was 13.2 cm, with them 9.3.)
        for share, yaw_share in ((1.0, 1.0), (0.5, 0.5), (0.25, 0.25), (1.0, 0.0), (0.5, 0.0)):
            lat = st.lateral_m + share * (c.lateral_m - st.lateral_m)
            yaw = st.yaw_rad + yaw_share * (c.yaw_rad - st.yaw_rad)
            try:
                engine.trim(lat, yaw)
            except GaitError:
                self.refused += 1
                continue
            self.trims += 1
            self.saturated += int(c.saturated)
            return


# ---------------------------------------------------------------------------------------------
# One trial


@dataclass
class TrialResult:
    path: str
    gait: str
    trial: int
    status: str
    reason: str
    fell: bool
    rmse_cm: float | None
    max_error_cm: float | None
    mean_lateral_cm: float | None
    end_north_m: float
    end_east_m: float
    progress_m: float
    sim_time_s: float
    wall_time_s: float
    real_time_factor: float
    samples: int
    max_tilt_deg: float
    friction: float
    start_ne_m: tuple[float, float]
    start_yaw_deg: float
    swing_foot_contact_fraction: float = 0.0
    max_tracking_error_deg: dict = field(default_factory=dict)
    corrections: int = 0                    # closed loop: cycle corrections / re-aimed commands
    corrections_saturated: int = 0
    trims: int = 0                          # closed loop "ticks": body trims set (pose rate)
    trims_saturated: int = 0                # ... of them at the engine's trim bounds
    trims_refused: int = 0                  # ... the engine refused (GaitError)
    pose_error_cm: dict = field(default_factory=dict)   # estimator runs: its error against the truth
    assist_fraction: float | None = None     # rotor assist runs: weight share carried by the rotors
    sway: dict = field(default_factory=dict)
    energy: dict = field(default_factory=dict)
    trajectory_ne_m: list = field(default_factory=list, repr=False)
    cross_track_m: list = field(default_factory=list, repr=False)


def experiment_gait_params(theta1_init_deg: float, base: GaitParams | None = None) -> GaitParams:
    gp = base or load_gait()
    return with_overrides(gp, common=with_overrides(gp.common, theta1_init_rad=math.radians(theta1_init_deg)))


def run_trial(cfg: ExperimentConfig, gait: str, trial: int, *, robot: RobotParams | None = None,
              gait_params: GaitParams | None = None, video_path: Path | None = None,
              log: Callable[[str], None] | None = None, assist: float | None = None) -> TrialResult:
    """Run one trial of ``gait`` on ``cfg.path``; never raises for what happens in the world.

    ``assist``: None runs the paper's protocol (no FC at all). A number (0 included) runs the
    FC stub on the same world (:mod:`mav_sim_stub.assist`): with a fraction > 0 the rotors
    carry that share of the weight during the walk while the FC holds the body level; the
    trial then also reports body sway and battery energy. The seeds, the robot's errors, the
    placement and the friction are the same as without assist.
    """
    from mav_sim_stub.physics import LockstepRunner, MujocoVehicle, StartPose, Terrain
    from mav_sim_stub.physics.gait_driver import GaitDriver
    from modes.walk.engine import GaitEngine, WalkCommand

    robot = cfg.robot(robot)
    gp = experiment_gait_params(cfg.theta1_init_deg, gait_params)
    errors = cfg.error_model().draw(cfg.seed)          # one robot for the whole experiment
    # a variant (the straight-body canter) shares its gait's seeds: the same robot, placements, floors
    ss = np.random.SeedSequence([int(cfg.seed), GAITS.index(VARIANT_OF.get(gait, gait)), PATHS.index(cfg.path), int(trial)])
    rng = np.random.default_rng(ss)
    n0, e0 = rng.normal(0.0, cfg.placement_sigma_m, 2)
    yaw0 = math.radians(rng.normal(0.0, cfg.placement_yaw_sigma_deg))
    friction = float(rng.uniform(*cfg.friction_range))
    play_seed, mocap_seed = (int(x) for x in rng.integers(0, 2**31, 2))

    step_m = gp.common.step_length_m
    leg_m = cfg.right_angle_steps * step_m
    ra = float(assist or 0.0)      # the assist the walk declares to the gait engine
    if cfg.path == "straight":
        commands = [WalkCommand(gait=gait, direction_rad=0.0, distance_m=cfg.distance_m, rotor_assist=ra)]
    else:
        commands = [WalkCommand(gait=gait, direction_rad=0.0, distance_m=leg_m, rotor_assist=ra),
                    WalkCommand(gait=gait, direction_rad=math.pi / 2, distance_m=leg_m, rotor_assist=ra)]
    ref = reference_path(cfg.path, cfg.distance_m, leg_m)

    vehicle = MujocoVehicle(robot, StartPose.standing(robot, gp.common.theta1_init_rad, north_m=n0,
                                                      east_m=e0, yaw_rad=yaw0),
                            terrain=Terrain(kind=cfg.terrain, friction=friction, seed=cfg.seed, size_m=2.5,
                                            clear_radius_m=0.45),
                            errors=errors, play_seed=play_seed,
                            live_grippers=False)     # closed throughout: welded, ~17 % faster
    min_assist = cfg.straight_canter_min if gait in VARIANT_OF else None
    engine = GaitEngine(robot, gp, min_assist_fraction=min_assist)
    # Budget of simulated time: the plans' own durations, twice over, plus transitions.
    budget = cfg.settle_s + 10.0
    for c in commands:
        try:
            budget += 2.0 * GaitEngine(robot, gp, min_assist_fraction=min_assist).command(c).get("duration_s", 30.0) + 5.0
        except ValueError:      # the engine refuses it: the trial will end 'refused' with its reason
            budget += 5.0
    fc = meter = None
    if assist is not None:
        from mav_sim_stub.assist import EnergyMeter
        from mav_sim_stub.fc.firmware import FlightController

        fc = FlightController(vehicle, cfg.fc_params(), robot=robot, telemetry_hz={})
        meter = EnergyMeter(lambda: assist_box[0] is not None and assist_box[0].walking)
    runner = LockstepRunner(vehicle, mocap_seed=mocap_seed, fc=fc, fc_hooks=[meter] if meter else None)
    cal = np.zeros((4, 3)) if cfg.calibration_rad is None else np.asarray(cfg.calibration_rad, dtype=float)
    vehicle.goal_limit_shift_rad = -cal      # the calibrated driver's servo limits
    nav = None
    pose_fn = lambda: runner.last_mocap        # noqa: E731
    if cfg.closed_loop and cfg.pose_source != "mocap":
        nav = _TrialEstimator(engine, vehicle, runner, cal, use_mocap=cfg.pose_source == "estimator",
                              seed=int(rng.integers(0, 2**31)))
        pose_fn = nav.pose
    if cfg.closed_loop and cfg.pose_delay_s > 0.0:
        pose_fn = DelayedPose(pose_fn, cfg.pose_delay_s)
    follower = None
    corrector = None
    if cfg.closed_loop and cfg.closed_loop_mode == "cycles":
        corrector = CycleCorrector(polyline=ref, pose_fn=pose_fn)
        source = commands
    elif cfg.closed_loop and cfg.closed_loop_mode == "ticks":
        gains = {**TRIM_GAINS.get(VARIANT_OF.get(gait, gait), {}), **dict(cfg.trim_gains)}
        cyc_kw = {k: gains.pop(k) for k in ("gain", "integral_gain") if k in gains}
        corrector = TickCorrector(polyline=ref, pose_fn=pose_fn,
                                  cycles=CycleCorrector(polyline=ref, pose_fn=pose_fn, **cyc_kw), gains=gains)
        source = commands
    elif cfg.closed_loop:
        n_cmd = int(math.ceil(float(np.sum(np.linalg.norm(np.diff(ref, axis=0), axis=1))) / step_m))
        follower = PathFollower(gait=gait, polyline=ref, step_m=step_m, pose_fn=pose_fn,
                                max_commands=3 * n_cmd + 2, rotor_assist=ra)
        from modes.walk.schedule import GAITS as GAIT_SPECS

        cycle_s = getattr(gp, GAIT_SPECS[gait].params_name).cycle_s     # canter_assisted: the canter's
        # every step starts and stops from standing: budget each command generously
        budget = cfg.settle_s + 10.0 + follower.max_commands * (3.0 * cycle_s + 6.0)
        source = follower
    else:
        source = commands
    driver = GaitDriver(engine, source, np.full(4, robot.gripper.closed_rad), settle_s=cfg.settle_s,
                        after_tick=corrector)
    assist_box: list = [None]
    controller = driver if cfg.calibration_rad is None else _CalibratedGoals(driver, cal)
    if assist is not None:
        from mav_sim_stub.assist import AssistDriver

        a = cfg.assist_params
        controller = AssistDriver(controller, fc, assist, max_weight_fraction=a.lift_cap_weight_fraction,
                                  spin_up_s=a.spin_up_s, spin_down_s=a.spin_down_s,
                                  stream_rate_hz=a.stream_rate_hz)
        assist_box[0] = controller
        budget += a.spin_up_s + a.spin_down_s + 2.0
    recorder = None
    if video_path is not None:
        from mav_sim_stub.physics.video import VideoRecorder

        try:
            recorder = VideoRecorder(vehicle, video_path, control_hz=vehicle.rates.control_hz)
        except RuntimeError as exc:
            if log:
                log(f"  video skipped: {exc}")
    diag = _Diagnostics(driver, cal)
    sway = _Sway(controller) if assist is not None else None

    def on_tick(k, v):
        if nav is not None:
            nav.on_tick(k, v)
        diag.on_tick(k, v)
        if sway is not None:
            sway.on_tick(k, v)
        if recorder is not None:
            recorder.on_tick(k, v)

    runlog = runner.run(controller, budget, on_tick=on_tick)
    status, reason = runlog.status, runlog.reason
    if follower is not None and follower.gave_up and status == "completed":
        status, reason = "incomplete", follower.gave_up
    if recorder is not None:
        written = recorder.close()
        if log:
            log(f"  video written: {written}")

    ticker = corrector if isinstance(corrector, TickCorrector) else None
    cyc = ticker.cycles if ticker else corrector
    t = runlog.mocap_time_s
    keep = t >= cfg.settle_s - 1e-9          # the walk, from the first command on
    if assist is not None:
        # the walk window: first gait command (after the spin-up) to standing again (before
        # the spin-down), the same span the unassisted metrics cover
        t0 = controller.walk_start_s if controller.walk_start_s is not None else cfg.settle_s
        t1 = controller.walk_end_s if controller.walk_end_s is not None else np.inf
        keep = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
    ne = runlog.mocap_ned_m[keep][:, :2]
    xt = cross_track_m(ne, ref) if len(ne) else np.zeros(0)
    lat = signed_lateral_m(ne, ref) if len(ne) else np.zeros(0)
    ok = status == "completed" and len(ne) > 1
    end = runlog.mocap_ned_m[keep][-1] if (assist is not None and keep.any()) else runlog.mocap_ned_m[-1]
    if cfg.path == "straight":
        progress = float(end[0])
    else:
        progress = float(end[0] + end[1])       # along the two legs, if it got round the corner
    res = TrialResult(
        path=cfg.path, gait=gait, trial=trial, status=status, reason=reason,
        fell=runlog.status == "fell",
        rmse_cm=float(np.sqrt(np.mean(xt ** 2)) * 100) if ok else None,
        max_error_cm=float(np.max(xt) * 100) if ok else None,
        mean_lateral_cm=float(np.mean(lat) * 100) if ok else None,
        end_north_m=float(end[0]), end_east_m=float(end[1]), progress_m=progress,
        sim_time_s=runlog.sim_time_s, wall_time_s=runlog.wall_time_s,
        real_time_factor=runlog.real_time_factor, samples=int(len(ne)),
        max_tilt_deg=math.degrees(runlog.max_tilt_rad), friction=friction,
        start_ne_m=(float(n0), float(e0)), start_yaw_deg=math.degrees(yaw0),
        swing_foot_contact_fraction=diag.swing_contact_fraction(),
        corrections=(cyc.corrections if cyc else follower.issued if follower else 0),
        corrections_saturated=cyc.saturated if cyc else 0,
        trims=ticker.trims if ticker else 0, trims_saturated=ticker.saturated if ticker else 0,
        trims_refused=ticker.refused if ticker else 0,
        pose_error_cm=nav.error_summary() if nav is not None else {},
        max_tracking_error_deg=diag.max_error_deg(),
        trajectory_ne_m=ne.tolist(), cross_track_m=xt.tolist())
    if assist is not None:
        res.assist_fraction = float(assist)
        sw = sway.summary()
        res.sway = sw
        walked = max(progress, 1e-6)
        res.energy = {"walk_wh": meter.walk_wh, "total_wh": meter.total_wh, "walk_s": meter.walk_s,
                      "wh_per_m": meter.walk_wh / walked if ok else None,
                      "mean_power_w": meter.walk_wh * 3600.0 / meter.walk_s if meter.walk_s else None,
                      "peak_thrust_weight_fraction": meter.peak_thrust_n / (robot.body.mass_kg * 9.80665),
                      "mean_thrust_weight_fraction": (meter.walk_thrust_ns / meter.walk_s / (robot.body.mass_kg * 9.80665)
                                                      if meter.walk_s else None),
                      "attitude_targets_sent": controller.sent, "fc_armed_at_end": bool(fc.armed),
                      "fc_landed_throughout": bool(meter.landed_throughout)}
    return res


class _Sway:
    """Body roll and pitch (truth) at 100 Hz over the walk window of an AssistDriver.

    Sway = RMS of each angle about its own mean over the walk (a steady lean is not sway) and
    its peak-to-peak range; ``rms_deg`` combines both axes, sqrt(rms_roll^2 + rms_pitch^2)."""

    def __init__(self, controller):
        self.c = controller
        self.rp: list[tuple[float, float]] = []

    @property
    def walking(self) -> bool:
        return self.c.walk_start_s is not None and self.c.walk_end_s is None

    def on_tick(self, k, v) -> None:
        if k % 2 or not self.walking:
            return
        from mav_sim_stub.assist import roll_pitch_rad

        self.rp.append(roll_pitch_rad(v.pose_ned()[1]))

    def summary(self) -> dict:
        if len(self.rp) < 2:
            return {"roll_rms_deg": None, "pitch_rms_deg": None, "rms_deg": None,
                    "roll_p2p_deg": None, "pitch_p2p_deg": None, "samples": len(self.rp)}
        a = np.degrees(np.array(self.rp))
        rms = np.sqrt(np.mean((a - a.mean(axis=0)) ** 2, axis=0))
        p2p = a.max(axis=0) - a.min(axis=0)
        return {"roll_rms_deg": float(rms[0]), "pitch_rms_deg": float(rms[1]),
                "rms_deg": float(np.hypot(rms[0], rms[1])),
                "roll_p2p_deg": float(p2p[0]), "pitch_p2p_deg": float(p2p[1]), "samples": len(self.rp)}


class _CalibratedGoals:
    """The calibration in use on the goals: the kinematics' joints minus the zero corrections
    are what the servos are told (``true = reported + c``), as the companion's servo map does."""

    def __init__(self, inner, cal_rad: np.ndarray):
        self.inner, self.cal = inner, np.asarray(cal_rad, dtype=float)

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def tick(self, time_s: float):
        from mav_sim_stub.physics.lockstep import ControlOutput

        out = self.inner.tick(time_s)
        return ControlOutput(out.legs_rad - self.cal, out.grippers_rad, out.done)


@dataclass(frozen=True)
class _EstimatedPose:
    time_s: float
    position_ned_m: np.ndarray
    yaw_rad: float


class _TrialEstimator:
    """The companion's ground estimator in a trial: leg odometry from the encoders (plus the
    calibration in use) and the planned contacts, levelled by the IMU's roll and pitch, the IMU's
    yaw at 20 Hz (the FC stub's attitude noise), and the 100 Hz mocap only if ``use_mocap``.
    Starts from the mocap's first pose (where the robot was put down, as the companion starts
    from the FC's position at touchdown). Records its error against the truth at 100 Hz."""

    ATT_SIGMA_RAD = 0.002       # SIM_ATT_NOISE of params/fc_defaults.parm

    def __init__(self, engine, vehicle, runner, cal_rad, *, use_mocap: bool, seed: int):
        from companion.estimator import GroundEstimator
        from companion.odometry import LegOdometry
        from foundation.estimator_params import load_estimator
        from mav_sim_stub.physics.frames import euler_frd

        self.engine, self.runner, self.cal, self.use_mocap = engine, runner, cal_rad, use_mocap
        self.params = load_estimator()
        self.odo = LegOdometry(engine.kin, self.params.odometry)
        p, q = vehicle.pose_ned()
        self.est = GroundEstimator(self.params, vehicle.time_s, p[0], p[1], euler_frd(q)[2],
                                   xy_sigma_m=0.003, yaw_sigma_rad=math.radians(0.5))
        self.rng = np.random.default_rng(seed)
        self._last_mocap = -1.0
        self.err: list[float] = []
        self._euler = euler_frd

    def on_tick(self, k, v) -> None:
        t = v.time_s
        p, q = v.pose_ned()
        roll, pitch, yaw = (a + self.rng.normal(0.0, self.ATT_SIGMA_RAD) for a in self._euler(q))
        legs = v.joint_positions()[0] + self.cal
        for inc in self.odo.update(t, legs, self.engine.status.contacts, roll, pitch):
            self.est.update_odometry(inc)
        if k % 10 == 0:
            self.est.update_yaw(t, yaw)          # noise as the companion assumes (estimator.toml)
        m = self.runner.last_mocap
        if self.use_mocap and m is not None and m.time_s > self._last_mocap:
            self._last_mocap = m.time_s
            self.est.update_external_pose(m.time_s, m.position_ned_m[0], m.position_ned_m[1], m.yaw_rad)
        if k % 2 == 0:
            e = self.est.estimate
            self.err.append(math.hypot(e.north_m - p[0], e.east_m - p[1]))

    def pose(self):
        e = self.est.estimate
        return _EstimatedPose(e.time_s, np.array([e.north_m, e.east_m, 0.0]), e.yaw_rad)

    def error_summary(self) -> dict:
        if not self.err:
            return {}
        a = np.array(self.err) * 100
        return {"rms": float(np.sqrt(np.mean(a ** 2))), "max": float(a.max()), "end": float(a[-1])}


class _Diagnostics:
    """Where open-loop walking loses its way: feet planned in the air that touch the ground,
    and how far each joint type lags its goal (servo saturation)."""

    def __init__(self, driver, cal_rad=None):
        self.driver = driver
        self.cal = np.zeros((4, 3)) if cal_rad is None else np.asarray(cal_rad, dtype=float)
        self.swing_ticks = 0
        self.swing_touching = 0
        self.max_err = np.zeros(3)

    def on_tick(self, k, v) -> None:
        out = self.driver.last_output
        if k % 2 or out is None or out.state == "standing":      # sampled at 100 Hz
            return
        planned_swing = ~np.asarray(out.contacts, bool)
        if planned_swing.any():
            feet, _ = v.contacts()
            self.swing_ticks += int(planned_swing.sum())
            self.swing_touching += int((feet & planned_swing).sum())
        legs, _ = v.joint_positions()
        self.max_err = np.maximum(self.max_err, np.max(np.abs(legs + self.cal - out.joints_rad), axis=0))

    def swing_contact_fraction(self) -> float:
        return self.swing_touching / self.swing_ticks if self.swing_ticks else 0.0

    def max_error_deg(self) -> dict:
        return {j: round(float(np.degrees(e)), 2) for j, e in zip(("hip_yaw", "hip_pitch", "knee"), self.max_err, strict=True)}


# ---------------------------------------------------------------------------------------------
# A whole experiment


def overall(trials: list[TrialResult]) -> dict:
    """Pooled RMSE and max over the completed trials, as the paper reports 'Overall'."""
    done = [t for t in trials if t.rmse_cm is not None]
    if not done:
        return {"rmse_cm": None, "max_error_cm": None, "completed": 0, "fell": sum(t.fell for t in trials),
                "failed": len(trials)}
    xt = np.concatenate([np.asarray(t.cross_track_m) for t in done])
    return {"rmse_cm": float(np.sqrt(np.mean(xt ** 2)) * 100), "max_error_cm": float(np.max(xt) * 100),
            "mean_lateral_cm": float(np.mean([t.mean_lateral_cm for t in done])),
            "mean_progress_m": float(np.mean([t.progress_m for t in done])),
            "completed": len(done), "fell": sum(t.fell for t in trials), "failed": len(trials) - len(done)}


def run_experiment(cfg: ExperimentConfig, out_dir: str | Path, *, log: Callable[[str], None] = print,
                   robot: RobotParams | None = None) -> dict:
    """Run every trial, write results.json, results.md and the PNG plots; return the results."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    robot = cfg.robot(robot)
    gp = experiment_gait_params(cfg.theta1_init_deg)
    errors = cfg.error_model().draw(cfg.seed)
    servo_map = {j: robot.servo(robot.legs[0].name, j).model for j in ("hip_yaw", "hip_pitch", "knee")}
    log(f"servos: {servo_map}; errors: hip-yaw zero sigma {cfg.hip_yaw_zero_sigma_deg:g} deg, "
        f"pitch/knee {cfg.pitch_knee_zero_sigma_deg:g} deg, backlash {cfg.backlash_deg:g} deg on {', '.join(cfg.backlash_joints)}")
    results: dict = {"servos": servo_map, "config": _config_json(cfg), "robot_errors_deg": {
        "legs": list(robot.leg_names),
        "zero_offset": np.degrees(errors.zero_offset_rad).round(3).tolist(),
        "backlash": np.degrees(errors.play_rad).round(3).tolist()}, "runs": []}
    t_all = time.perf_counter()
    sim_all = 0.0
    if cfg.assist:
        return _run_assist(cfg, out, results, robot, gp, log, t_all)
    for gait in cfg.gaits:
        trials = []
        for k in range(1, cfg.trials + 1):
            video = out / f"video_{cfg.path}_{gait}.gif" if (cfg.video and k == 1) else None
            r = run_trial(cfg, gait, k, robot=robot, gait_params=gp, video_path=video, log=log,
                          assist=cfg.walk_assist)
            trials.append(r)
            sim_all += r.sim_time_s
            m = (f"RMSE {r.rmse_cm:5.1f} cm, max {r.max_error_cm:5.1f} cm, progress {r.progress_m:5.2f} m"
                 if r.rmse_cm is not None else f"NO METRICS: {r.reason}")
            if r.rmse_cm is not None and r.sway.get("rms_deg") is not None:
                m += f", sway {r.sway['rms_deg']:.2f} deg rms, {r.energy['wh_per_m']:.3f} Wh/m"
            log(f"[{cfg.path} {gait}] trial {k}/{cfg.trials}: {m}  "
                f"({r.sim_time_s:.1f} s simulated in {r.wall_time_s:.2f} s, {r.real_time_factor:.0f}x)")
        ov = overall(trials) if cfg.walk_assist is None else assist_summary(trials)
        log(f"[{cfg.path} {gait}] overall: " + (f"RMSE {ov['rmse_cm']:.1f} cm, max {ov['max_error_cm']:.1f} cm"
                                                 if ov["rmse_cm"] is not None else "no completed trial")
            + (f", sway {ov['sway_rms_deg']:.2f} deg rms, {ov['wh_per_m']:.3f} Wh/m" if ov.get("sway_rms_deg") is not None else "")
            + f"; {ov['completed']}/{len(trials)} completed, {ov['fell']} fell")
        plot = _plot(out, cfg, gait, trials, gp)
        results["runs"].append({"path": cfg.path, "gait": gait, "overall": ov,
                                "paper": PAPER.get((cfg.path, gait)),
                                "trials": [_trial_json(t) for t in trials], "plot": plot.name if plot else None})
    return _write_results(out, results, sim_all, t_all, log)


# ---------------------------------------------------------------------------------------------
# Variants side by side (same seeds, same robot, same errors)

TARGETS = {("straight", "trot"): (0.5, 1.5), ("straight", "gallop"): (0.8, None), ("right-angle", "trot"): (1.5, None)}
VARIANTS = {
    "open": ("open loop", {}),
    "closed": ("closed loop, mocap", {"closed_loop": True}),
    "closed-estimator": ("closed loop, estimator (mocap + leg odometry + IMU)",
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


def run_comparison(cfg: ExperimentConfig, out_dir: str | Path, variants=DEFAULT_VARIANTS, *,
                   calibration_rad=None, calibration_source: str = "",
                   log: Callable[[str], None] = print) -> dict:
    """Run every variant on the same seeds (each into ``out_dir/<variant>/``) and write one
    ``results.md`` / ``results.json`` with them side by side, the paper and the targets."""
    if cfg.assist:
        raise ExperimentError("--compare has no assist sweep: name the assisted variants in the list instead "
                              f"(e.g. closed{ASSIST_SUFFIX}0.4), or sweep one variant with --assist and "
                              "--closed-loop / --pose-source / --calibrated")
    import dataclasses

    out = Path(out_dir)
    cfgs = [(v, variant_config(cfg, v, calibration_rad, calibration_source)) for v in variants]
    if any(c.walk_assist is not None for _, c in cfgs):
        # the FC rides along disarmed in the others (sample for sample their plain trials) so
        # that every row has its sway and energy
        cfgs = [(v, c if c.walk_assist is not None else dataclasses.replace(c, walk_assist=0.0)) for v, c in cfgs]
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for v, c in cfgs:
        log(f"=== variant {v}: {variant_label(v)}")
        res = run_experiment(c, out / v, log=log)
        rows.append({"variant": v, "label": variant_label(v), "walk_assist": c.walk_assist, "runs": [
            {k: r[k] for k in ("path", "gait", "overall", "plot")} | {
                "pose_error_cm": _pooled_pose_error(r["trials"])} for r in res["runs"]]})
    comp = {"config": _config_json(cfg), "calibration_source": calibration_source,
            "calibration_deg": None if calibration_rad is None else np.degrees(np.asarray(calibration_rad)).round(4).tolist(),
            "variants": rows}
    (out / "results.json").write_text(json.dumps(comp, indent=2))
    (out / "results.md").write_text(comparison_markdown(comp))
    log(f"wrote {out / 'results.md'}")
    return comp


def _pooled_pose_error(trials: list[dict]) -> dict | None:
    errs = [t["pose_error_cm"] for t in trials if t.get("pose_error_cm")]
    if not errs:
        return None
    return {"rms": float(np.sqrt(np.mean([e["rms"] ** 2 for e in errs]))), "max": float(max(e["max"] for e in errs)),
            "end_mean": float(np.mean([e["end"] for e in errs]))}


def _fmt_pe(pe: dict | None) -> str:
    return "-" if not pe else f"{pe['rms']:.1f} / {pe['max']:.1f}"


def comparison_markdown(comp: dict) -> str:
    cfg = comp["config"]
    lines = ["# MorphoGear walking: open loop, closed loop, calibrated and the paper side by side", "",
             f"Seed {cfg['seed']}, {cfg['trials']} trials per gait and variant, the same robot (joint zero errors: hip "
             f"yaw sigma {cfg['hip_yaw_zero_sigma_deg']:g} deg, pitch/knee {cfg['pitch_knee_zero_sigma_deg']:g} deg; "
             f"backlash {cfg['backlash_deg']:g} deg on {', '.join(cfg['backlash_joints'])}), the same placements, "
             "floors and mocap noise in every variant. Closed loop: per-cycle corrections (CycleCorrector, "
             "GaitEngine.correct); '+ body trim within cycles' adds the body trim set at every pose (TickCorrector, "
             "GaitEngine.trim). Error: cross-track distance of the true body path (mocap) from the line.", ""]
    if any(row.get("walk_assist") is not None for row in comp["variants"]):
        lines += ["Rotor assist (variants '..., rotor assist F'): the FC stub rides along in GUIDED_NOGPS, spins up "
                  "before the gait and down after it stands, holds the body level while the rotors carry F of the "
                  "weight (params/assist.toml); in the other variants it rides along disarmed (their trials sample "
                  "for sample). Sway: RMS of roll and of pitch about their own mean over the walk, combined; "
                  "energy: the FC battery model's V x I over the walk per metre walked.", ""]
    if comp.get("calibration_source"):
        lines += [f"Calibration ({comp['calibration_source']}, morphogear calibrate), hip yaw, deg: "
                  f"`{[round(r[0], 3) for r in comp['calibration_deg']]}`", ""]
    keys = []
    for row in comp["variants"]:
        for r in row["runs"]:
            if (r["path"], r["gait"]) not in keys:
                keys.append((r["path"], r["gait"]))
    for path, gait in keys:
        paper = PAPER.get((path, gait))
        target = TARGETS.get((path, gait))
        assisted = any(row.get("walk_assist") is not None for row in comp["variants"])
        extra_h = " roll/pitch sway RMS, deg | energy, Wh/m |" if assisted else ""
        extra_s = "---|---|" if assisted else ""
        extra_e = " - | - |" if assisted else ""
        lines += [f"## {path}, {gait}", "",
                  "| variant | RMSE, cm | max, cm | distance, m | completed | estimator error vs truth, cm (RMS / max) |" + extra_h,
                  "|---|---|---|---|---|---|" + extra_s]
        if paper:
            lines.append(f"| paper (Table {paper['table']}, open loop) | {paper['overall'][0]:.1f} | {paper['overall'][1]:.1f} "
                         "| 1 | 7/7 | - |" + extra_e)
        if target:
            tmax = f"<= {target[1]:g}" if target[1] else "-"
            lines.append(f"| target (issue 7) | <= {target[0]:g} | {tmax} | | | |" + (" | |" if assisted else ""))
        for row in comp["variants"]:
            for r in row["runs"]:
                if (r["path"], r["gait"]) != (path, gait):
                    continue
                ov = r["overall"]
                pe = r.get("pose_error_cm")
                n = ov["completed"] + ov.get("failed", 0)
                dist = "-" if ov.get("mean_progress_m") is None else f"{ov['mean_progress_m']:.2f}"
                more = (f" {_fmt(ov.get('sway_rms_deg'), 2)} | {_fmt(ov.get('wh_per_m'), 3)} |" if assisted else "")
                lines.append(f"| {row['label']} | {_fmt(ov['rmse_cm'])} | {_fmt(ov['max_error_cm'])} | {dist} | "
                             f"{ov['completed']}/{n} | {_fmt_pe(pe)} |" + more)
        lines.append("")
    return "\n".join(lines) + "\n"


def assist_summary(trials: list[TrialResult]) -> dict:
    """One assist level over its trials: pooled errors (as ``overall``), mean sway, energy per
    metre (walk energy of all completed trials over their distance)."""
    ov = overall(trials)
    done = [t for t in trials if t.rmse_cm is not None and t.sway.get("rms_deg") is not None]
    if not done:
        return {**ov, "sway_rms_deg": None, "roll_p2p_deg": None, "pitch_p2p_deg": None, "wh_per_m": None}
    walked = sum(max(t.progress_m, 0.0) for t in done)
    return {**ov,
            "sway_rms_deg": float(np.mean([t.sway["rms_deg"] for t in done])),
            "roll_rms_deg": float(np.mean([t.sway["roll_rms_deg"] for t in done])),
            "pitch_rms_deg": float(np.mean([t.sway["pitch_rms_deg"] for t in done])),
            "roll_p2p_deg": float(np.mean([t.sway["roll_p2p_deg"] for t in done])),
            "pitch_p2p_deg": float(np.mean([t.sway["pitch_p2p_deg"] for t in done])),
            "wh_per_m": float(sum(t.energy["walk_wh"] for t in done) / walked) if walked > 0 else None,
            "mean_power_w": float(np.mean([t.energy["mean_power_w"] for t in done])),
            "mean_thrust_weight_fraction": float(np.mean([t.energy["mean_thrust_weight_fraction"] for t in done])),
            "peak_thrust_weight_fraction": float(max(t.energy["peak_thrust_weight_fraction"] for t in trials))}


def planned_path_error(gait: str, distance_m: float, robot: RobotParams, gp: GaitParams,
                       rotor_assist: float = 0.0, min_assist: float | None = None) -> dict:
    """Cross-track RMSE and max (cm) of the path the gait engine itself plans for a straight
    walk (its body displacement, no physics): the part of the error no stabilisation can take
    out, since the stance feet, not the rotors, set where the body goes."""
    from modes.walk.engine import GaitEngine, WalkCommand

    engine = GaitEngine(robot, gp, min_assist_fraction=min_assist)
    engine.command(WalkCommand(gait=gait, direction_rad=0.0, distance_m=distance_m, rotor_assist=rotor_assist))
    pts = []
    for _ in range(200_000):
        out = engine.tick()
        pts.append(out.body_displacement_m.copy())
        if out.state == "standing" and len(pts) > 1:
            break
    xt = cross_track_m(np.array(pts), reference_path("straight", distance_m, 0.0))
    return {"rmse_cm": float(np.sqrt(np.mean(xt ** 2)) * 100), "max_error_cm": float(np.max(xt) * 100)}


def _run_assist(cfg: ExperimentConfig, out: Path, results: dict, robot, gp, log, t_all: float) -> dict:
    """The rotor-assist sweep: every level of ``cfg.assist`` for every gait, the same trials
    (seeds, robot errors, placement, friction) at each level; 0 is the unassisted baseline (the
    FC rides along disarmed: the trial is the paper protocol's, bit for bit). A gait with an
    assisted variant (the canter: ``canter_assisted``, the straight-body plan) runs it too, on
    the same trials; below ``straight_canter_min_weight_fraction`` the gait engine refuses it
    and the row says so."""
    levels = sorted(set(cfg.assist) | {0.0})
    ap = cfg.assist_params
    results["assist_params"] = {"path": ap.path, "fc": {**ap.fc_params, **dict(cfg.fc_param_overrides)},
                                "spin_up_s": ap.spin_up_s, "spin_down_s": ap.spin_down_s,
                                "stream_rate_hz": ap.stream_rate_hz,
                                "straight_canter_min_weight_fraction": cfg.straight_canter_min}
    results["assist"] = []
    sim_all = 0.0
    for gait in cfg.gaits:
        runs = []
        for plan in (gait, *ASSIST_VARIANTS.get(gait, ())):
            rows = []
            for a in levels:
                trials = []
                for k in range(1, cfg.trials + 1):
                    r = run_trial(cfg, plan, k, robot=robot, gait_params=gp, log=log, assist=a)
                    trials.append(r)
                    sim_all += r.sim_time_s
                    m = (f"RMSE {r.rmse_cm:5.1f} cm, max {r.max_error_cm:5.1f} cm, sway {r.sway['rms_deg']:.2f} deg rms, "
                         f"{r.energy['wh_per_m']:.3f} Wh/m" if r.rmse_cm is not None and r.sway.get("rms_deg") is not None
                         else f"NO METRICS: {r.status}: {r.reason}")
                    log(f"[{plan} assist {a:.2f}] trial {k}/{cfg.trials}: {m}  "
                        f"({r.sim_time_s:.1f} s simulated in {r.wall_time_s:.2f} s)")
                summ = assist_summary(trials)
                summ["refused"] = sum(t.status == "refused" for t in trials)
                summ["refused_reason"] = next((t.reason for t in trials if t.status == "refused"), "")
                log(f"[{plan} assist {a:.2f}] overall: " + (
                    f"RMSE {summ['rmse_cm']:.1f} cm, max {summ['max_error_cm']:.1f} cm, sway {summ['sway_rms_deg']:.2f} deg rms, "
                    f"{summ['wh_per_m']:.3f} Wh/m" if summ.get("sway_rms_deg") is not None
                    else f"no completed trial ({summ['refused']} refused)"))
                rows.append({"assist": a, "summary": summ, "trials": [_trial_json(t) for t in trials]})
            try:
                planned = (planned_path_error(plan, cfg.distance_m, robot, gp, rotor_assist=max(levels),
                                              min_assist=cfg.straight_canter_min if plan in VARIANT_OF else None)
                           if cfg.path == "straight" else {"rmse_cm": None, "max_error_cm": None})
            except ValueError as exc:       # the engine refuses the plan at every swept level
                planned = {"rmse_cm": None, "max_error_cm": None, "refused": str(exc)}
            if planned.get("rmse_cm") is not None:
                log(f"[{plan}] the engine's own planned path: RMSE {planned['rmse_cm']:.1f} cm, "
                    f"max {planned['max_error_cm']:.1f} cm")
            runs.append({"gait": plan, "base_gait": gait, "plan": PLAN_LABEL.get(plan, plan), "path": cfg.path,
                         "paper": PAPER.get((cfg.path, gait)), "levels": rows, "planned": planned,
                         "target_issue7": TARGETS.get((cfg.path, gait)) if cfg.closed_loop else None})
        plot = _plot_assist(out, gait, runs, cfg)
        for run in runs:
            run["plot"] = plot.name
        results["assist"] += runs
    return _write_results(out, results, sim_all, t_all, log)


def _write_results(out: Path, results: dict, sim_all: float, t_all: float, log) -> dict:
    """Stamp the run's timing and write results.json and results.md; returns ``results``."""
    wall = time.perf_counter() - t_all
    results["timing"] = {"wall_s": wall, "simulated_s": sim_all, "real_time_factor": sim_all / wall if wall else None}
    (out / "results.json").write_text(json.dumps(results, indent=2))
    (out / "results.md").write_text(results_markdown(results))
    log(f"wrote {out / 'results.json'} and {out / 'results.md'} ({sim_all:.0f} s simulated in {wall:.1f} s)")
    return results


def _plot_assist(out: Path, gait: str, runs: list[dict], cfg: ExperimentConfig) -> Path:
    """Error, sway and energy against assist, every plan of ``gait`` on the same axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    styles = ("-", "--", ":")
    base = None
    for n, run in enumerate(runs):
        rows, ls, lab = run["levels"], styles[n % len(styles)], run["plan"]
        a = [r["assist"] for r in rows]

        def col(key, rows=rows):
            return [np.nan if r["summary"].get(key) is None else r["summary"][key] for r in rows]

        axes[0].plot(a, col("rmse_cm"), "o" + ls, color=f"C{n}", label=f"RMSE, {lab}")
        axes[0].plot(a, col("max_error_cm"), "s" + ls, color=f"C{n}", alpha=0.45, label=f"max, {lab}")
        pl = run.get("planned") or {}
        if pl.get("rmse_cm") is not None:
            axes[0].axhline(pl["rmse_cm"], color=f"C{n}", lw=0.8, ls="-.", label=f"planned path RMSE {pl['rmse_cm']:.1f}, {lab}")
        axes[1].plot(a, col("roll_rms_deg"), "o" + ls, color=f"C{n}", alpha=0.5, label=f"roll RMS, {lab}")
        axes[1].plot(a, col("pitch_rms_deg"), "s" + ls, color=f"C{n}", alpha=0.5, label=f"pitch RMS, {lab}")
        axes[1].plot(a, col("sway_rms_deg"), "^" + ls, color="k" if n == 0 else f"C{n}", label=f"combined, {lab}")
        axes[2].plot(a, col("wh_per_m"), "o" + ls, color=f"C{n}", label=lab)
        if n == 0:
            base = col("sway_rms_deg")[0]
    paper = PAPER.get((cfg.path, gait))
    if paper:
        axes[0].axhline(paper["overall"][0], color="gray", ls=":", label=f"paper RMSE {paper['overall'][0]} (unassisted)")
    if gait == "canter":
        axes[0].axhline(2.0, color="red", lw=0.8, ls=":", label="target RMSE 2 cm (issue 8)")
    t7 = TARGETS.get((cfg.path, gait)) if cfg.closed_loop else None
    if t7:
        axes[0].axhline(t7[0], color="red", lw=0.8, ls="--", label=f"target RMSE {t7[0]:g} cm (issue 7)")
    if base is not None and np.isfinite(base):
        axes[1].axhline(base / 3.0, color="red", lw=0.8, ls=":", label="target: combined / 3 of unassisted")
    if any(run["gait"] in VARIANT_OF for run in runs):
        for ax in axes:
            ax.axvline(cfg.straight_canter_min, color="C1", lw=0.8, ls=":",
                       label=f"straight plan refused below {cfg.straight_canter_min:g}")
    axes[0].set_ylabel("cross-track error, cm")
    axes[0].set_title("path error")
    axes[1].set_ylabel("sway, deg")
    axes[1].set_title("body sway")
    axes[2].set_ylabel("battery energy, Wh per m walked")
    axes[2].set_title("energy")
    for ax in axes:
        ax.set_xlabel("rotor assist, fraction of weight")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    where = f"straight {cfg.distance_m:g} m" if cfg.path == "straight" else f"right angle, {cfg.right_angle_steps} steps per leg"
    loop = ", " + LOOP_LABELS[cfg.closed_loop_mode] if cfg.closed_loop else ", open loop"
    fig.suptitle(f"rotor-assisted {gait}, {where}{loop}, {cfg.trials} trials per level (seed {cfg.seed})")
    fig.tight_layout()
    path = out / f"assist_{gait}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _assist_markdown(results: dict) -> list[str]:
    lines: list[str] = []
    runs = results.get("assist", [])
    # the unassisted baseline of each gait (its own plan at 0): sway reductions are against it
    baseline = {r["gait"]: r["levels"][0]["summary"] for r in runs if r["gait"] == r.get("base_gait", r["gait"])}
    for run in runs:
        paper = run["paper"]
        base = baseline.get(run.get("base_gait", run["gait"]), run["levels"][0]["summary"])
        where = {"straight": "straight line", "right-angle": "right angle"}[run.get("path", "straight")]
        loop = ", closed loop" if results["config"].get("closed_loop") else ""
        lines += [f"## Rotor-assisted {run['gait']} ({run.get('plan', run['gait'])}), {where}{loop}", "",
                  "Walk window: first gait command (after the spin-up) to standing again (before the spin-down). "
                  "Sway: RMS of roll and of pitch about their own mean over the walk (truth at 100 Hz); "
                  "peak-to-peak is the range; 'sway vs unassisted' is against the unassisted "
                  f"{run.get('base_gait', run['gait'])} (its own plan at 0). Energy: the FC battery model's V x I over the walk window, "
                  "per metre walked (idle avionics + servo current included; 0 = rotors off). "
                  "Thrust: mean and peak of all rotors over the walk, as a share of the weight.", "",
                  "| assist (weight fraction) | RMSE, cm | max, cm | distance, m | roll / pitch RMS, deg | "
                  "roll / pitch p2p, deg | sway vs unassisted | energy, Wh/m | mean power, W | thrust mean / peak, of weight | completed |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        if paper:
            lines.append(f"| paper (unassisted, Table {paper['table']}) | {paper['overall'][0]:.1f} | {paper['overall'][1]:.1f} "
                         "| 1 m | - | - | - | - | - | - | 7/7 |")
        t7 = run.get("target_issue7")
        if t7:
            lines.append(f"| target (issue 7) | <= {t7[0]:g} | {'-' if t7[1] is None else f'<= {t7[1]:g}'} "
                         "| | | | | | | | |")
        for row in run["levels"]:
            s = row["summary"]
            if s.get("sway_rms_deg") is None:
                why = f" (refused: {s['refused_reason']})" if s.get("refused") else ""
                lines.append(f"| {row['assist']:.2f} | - | - | - | - | - | - | - | - | - | "
                             f"{s['completed']}/{len(row['trials'])}{why} |")
                continue
            red = (base["sway_rms_deg"] / s["sway_rms_deg"]) if base.get("sway_rms_deg") else None
            is_base = row["assist"] == 0 and s is base
            label = f"{row['assist']:.2f}" + (" (unassisted)" if row["assist"] == 0 else "")
            mt = s.get("mean_thrust_weight_fraction")
            lines.append(
                f"| {label} | {_fmt(s['rmse_cm'])} | {_fmt(s['max_error_cm'])} | {s['mean_progress_m']:.2f} | "
                f"{s['roll_rms_deg']:.2f} / {s['pitch_rms_deg']:.2f} | {s['roll_p2p_deg']:.1f} / {s['pitch_p2p_deg']:.1f} | "
                f"{'-' if red is None else ('baseline' if is_base else f'{red:.1f}x lower')} | {s['wh_per_m']:.3f} | {s['mean_power_w']:.0f} | "
                f"{'-' if mt is None else f'{mt:.2f}'} / {s['peak_thrust_weight_fraction']:.2f} | {s['completed']}/{len(row['trials'])} |")
        pl = run.get("planned")
        if pl and pl.get("rmse_cm") is not None:
            lines.append(f"| gait engine's planned path (no physics) | {pl['rmse_cm']:.1f} | {pl['max_error_cm']:.1f} "
                         "| - | - | - | - | - | - | - | - |")
        lines += ["", f"![error, sway and energy against assist]({run['plot']})", ""]
    lines += _side_by_side(runs, baseline)
    return lines


def _side_by_side(runs: list[dict], baseline: dict) -> list[str]:
    """Per assist level, every plan of a gait in one row, against the issue's targets."""
    lines: list[str] = []
    by_gait: dict[str, list[dict]] = {}
    for r in runs:
        by_gait.setdefault(r.get("base_gait", r["gait"]), []).append(r)
    for gait, plans in by_gait.items():
        if len(plans) < 2:
            continue
        base = baseline.get(gait) or {}
        paper = plans[0]["paper"]
        head = "| assist | " + " | ".join(
            f"{p['gait']}: RMSE / max, cm | {p['gait']}: sway, deg (x lower) | {p['gait']}: Wh/m" for p in plans) + " |"
        lines += [f"## {gait}: the plans side by side", "",
                  "Targets (issue 8): RMSE <= 2 cm and sway at least 3x lower than the unassisted "
                  f"{gait} (combined roll/pitch RMS {_fmt(base.get('sway_rms_deg'), 2)} deg). "
                  + (f"Paper, unassisted: RMSE {paper['overall'][0]} cm, max {paper['overall'][1]} cm. " if paper else "")
                  + "A cell 'refused' is the gait engine refusing the plan at that assist.", "",
                  head, "|---|" + "---|---|---|" * len(plans)]
        for i, row0 in enumerate(plans[0]["levels"]):
            cells = [f"{row0['assist']:.2f}"]
            for p in plans:
                s = p["levels"][i]["summary"]
                if s.get("sway_rms_deg") is None:
                    cells += ["refused" if s.get("refused") else "-", "-", "-"]
                    continue
                red = base["sway_rms_deg"] / s["sway_rms_deg"] if base.get("sway_rms_deg") else None
                ok_r = "met" if s["rmse_cm"] <= 2.0 else "not met"
                ok_s = "" if red is None else (f" ({red:.1f}x, {'met' if red >= 3.0 else 'not met'})"
                                               if row0["assist"] > 0 else " (baseline)")
                cells += [f"{_fmt(s['rmse_cm'])} / {_fmt(s['max_error_cm'])} ({ok_r})",
                          f"{s['sway_rms_deg']:.2f}{ok_s}", f"{s['wh_per_m']:.3f}"]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _config_json(cfg: ExperimentConfig) -> dict:
    d = asdict(cfg)
    d["assist"] = list(cfg.assist)
    d["gaits"] = list(cfg.gaits)
    d["friction_range"] = list(cfg.friction_range)
    d["backlash_joints"] = list(cfg.backlash_joints)
    return d


def _trial_json(t: TrialResult) -> dict:
    d = asdict(t)
    d.pop("cross_track_m")
    d["trajectory_ne_m"] = [[round(a, 5), round(b, 5)] for a, b in t.trajectory_ne_m[::5]]
    return d


def _plot(out: Path, cfg: ExperimentConfig, gait: str, trials: list[TrialResult], gp: GaitParams) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ref = reference_path(cfg.path, cfg.distance_m, cfg.right_angle_steps * gp.common.step_length_m)
    fig, ax = plt.subplots(figsize=(7, 4.5) if cfg.path == "straight" else (6, 6))
    ax.plot(ref[:, 1] * 100 if cfg.path != "straight" else ref[:, 0] * 100,
            ref[:, 0] * 100 if cfg.path != "straight" else ref[:, 1] * 100,
            color="#7fd3ff", lw=4, label="reference")
    for t in trials:
        p = np.asarray(t.trajectory_ne_m)
        if not len(p):
            continue
        lbl = f"trial {t.trial}" + ("" if t.status == "completed" else f" ({t.status})")
        if cfg.path == "straight":
            ax.plot(p[:, 0] * 100, p[:, 1] * 100, lw=1.2, label=lbl)
        else:
            ax.plot(p[:, 1] * 100, p[:, 0] * 100, lw=1.2, label=lbl)
    if cfg.path == "straight":
        ax.set_xlabel("forward (north), cm")
        ax.set_ylabel("sideways (east, + = right), cm")
    else:
        ax.set_xlabel("east (right), cm")
        ax.set_ylabel("north (forward), cm")
        ax.set_aspect("equal")
    loop = LOOP_LABELS[cfg.closed_loop_mode] if cfg.closed_loop else "open loop"
    ax.set_title(f"{gait}, {cfg.path} path: simulated MorphoGear, {loop} (seed {cfg.seed})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    path = out / f"trajectories_{cfg.path}_{gait}.png"
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fmt(x, digits: int = 1) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def results_markdown(results: dict) -> str:
    """The results as tables laid out like the paper's Tables I-IV, the paper's figures beside."""
    cfg = results["config"]
    lines = ["# MorphoGear walking experiments (simulated)", "",
             f"Seed {cfg['seed']}, {cfg['trials']} trials per gait, theta1_init = {cfg['theta1_init_deg']:g} deg, "
             f"path `{cfg['path']}`"
             + (f" ({cfg['distance_m']:g} m)" if cfg["path"] == "straight" else f" ({cfg['right_angle_steps']} steps per leg)")
             + (" on bumpy ground (seeded heightfield, 2-4 cm bumps beyond a flat start pad)" if cfg.get("terrain") == "bumps" else "")
             + ({"cycles": ". Closed loop: each gait cycle corrected from the mocap (CycleCorrector, GaitEngine.correct).",
                 "ticks": ". Closed loop: each gait cycle corrected from the mocap (CycleCorrector, GaitEngine.correct) "
                          "and, within each cycle, a body trim set at every pose (TickCorrector: BodyTrimController, "
                          "GaitEngine.trim; the stance feet push the body back across the line, the trim reached is "
                          "handed over into the next cycle's plan at its boundary).",
                 "steps": ". Closed loop: every step re-aimed from the mocap (PathFollower)."}[cfg.get("closed_loop_mode", "cycles")]
                if cfg.get("closed_loop") else ". Open loop: the gait engine never sees the mocap."), "",
             "Servos: " + ", ".join(f"{j} {m}" for j, m in results.get("servos", {}).items())
             + (" (hip yaw swapped for this what-if run)" if cfg.get("hip_yaw_servo") else " (params/robot.toml)") + ".", "",
             "Model imperfections (one robot for all trials, drawn from the seed): hip-yaw zero error "
             f"sigma {cfg['hip_yaw_zero_sigma_deg']:g} deg, hip-pitch/knee {cfg['pitch_knee_zero_sigma_deg']:g} deg; "
             f"backlash {cfg['backlash_deg']:g} deg (+-40 %) on {', '.join(cfg['backlash_joints'])}. Why these magnitudes: the MX "
             "datasheets give 20 arcmin (0.33 deg) gear backlash, and the printed-PLA brackets and horn "
             "screws add a fraction of a degree; a horn on its spline can only be seated in 14.4 deg "
             "steps, so joint zeros are set by eye against the brackets, 1 deg being a careful job. "
             "Per trial: placement (3 mm, 0.5 deg), start within the play, floor friction "
             f"{cfg['friction_range'][0]:g}-{cfg['friction_range'][1]:g}, mocap noise 0.3 mm.", "",
             "Drawn zero offsets, deg (rows: " + ", ".join(results["robot_errors_deg"]["legs"])
             + "; columns hip yaw, hip pitch, knee): `" + json.dumps(results["robot_errors_deg"]["zero_offset"]) + "`", ""]
    lines += _assist_markdown(results)
    for run in results["runs"]:
        paper = run["paper"]
        title = {"straight": "Straight line", "right-angle": "Right angle"}[run["path"]]
        tab = f" (paper's Table {paper['table']})" if paper else ""
        lines += [f"## {title}, {run['gait']}{tab}", "",
                  "| | RMSE, cm (sim) | Max error, cm (sim) | RMSE, cm (paper) | Max error, cm (paper) | distance covered, m (sim) | outcome |",
                  "|---|---|---|---|---|---|---|"]
        for t in run["trials"]:
            p = paper["trials"][t["trial"] - 1] if paper and t["trial"] <= len(paper["trials"]) else (None, None)
            outcome = "completed" if t["status"] == "completed" else f"{t['status']}: {t['reason']}"
            lines.append(f"| Trial {t['trial']} | {_fmt(t['rmse_cm'])} | {_fmt(t['max_error_cm'])} | "
                         f"{_fmt(p[0])} | {_fmt(p[1])} | {t['progress_m']:.2f} | {outcome} |")
        ov = run["overall"]
        po = paper["overall"] if paper else (None, None)
        dist = "-" if ov.get("mean_progress_m") is None else f"{ov['mean_progress_m']:.2f} (mean)"
        lines.append(f"| Overall | {_fmt(ov['rmse_cm'])} | {_fmt(ov['max_error_cm'])} | {_fmt(po[0])} | {_fmt(po[1])} | "
                     f"{dist} | {ov['completed']}/{len(run['trials'])} completed, {ov['fell']} fell |")
        lines.append("")
        if ov.get("mean_progress_m") is not None:
            lines.append(f"Mean distance covered {ov['mean_progress_m']:.2f} m; mean sideways offset "
                         f"{ov['mean_lateral_cm']:+.1f} cm (+ = right of the line).")
        sw = [t["swing_foot_contact_fraction"] for t in run["trials"]]
        errs = [t["max_tracking_error_deg"] for t in run["trials"] if t["max_tracking_error_deg"]]
        if errs:
            worst = {j: max(e[j] for e in errs) for j in errs[0]}
            lines.append(f"Diagnostics: feet planned in swing were on the ground {100 * float(np.mean(sw)):.0f} % "
                         "of their swing time; worst servo tracking error, deg: "
                         + ", ".join(f"{j} {v:.1f}" for j, v in worst.items()) + ".")
        n_trim = sum(t.get("trims", 0) for t in run["trials"])
        if n_trim:
            lines.append(f"Body trim: {n_trim} trims set, {100 * sum(t['trims_saturated'] for t in run['trials']) / n_trim:.0f} % "
                         f"of them at the bounds the command was checked for; "
                         f"{sum(t['trims_refused'] for t in run['trials'])} refused by the engine (out of the rest of "
                         "the cycle's reach: less was asked instead).")
        if run.get("plot"):
            lines += ["", f"![{run['gait']} trajectories]({run['plot']})"]
        lines.append("")
    tm = results.get("timing", {})
    if tm.get("real_time_factor"):
        lines.append(f"Simulated {tm['simulated_s']:.0f} s in {tm['wall_s']:.1f} s of wall time "
                     f"({tm['real_time_factor']:.1f}x real time).")
    return "\n".join(lines) + "\n"
