"""One trial of an experiment: the companion's program walks the simulated robot, a client script
on the simulated clock tells it what to do, and the world's truth is recorded.

:func:`run_trial` places the experiment's robot on the floor (its joint errors drawn once from
the seed; the trial's placement, floor friction, play and mocap noise from the trial's own
seed), starts the lockstep runner (:class:`mav_sim_stub.lockstep.LockstepSim`: the companion's
:class:`companion.program.CompanionProgram` against the FC stub and the MuJoCo world) and plays
the protocol as a mission script would: wait for the FC, ``ROTOR_ASSIST`` if the trial is
assisted, then ``WALK`` (or ``WALK_TO`` each corner), each to its final ack; an assisted trial
also waits for the spin-down and the disarm. Observers record what the metrics need (the
mocap, the body's sway, the battery's energy, the estimator's error, the feet's contacts) and
nothing they do reaches the program.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.program import CompanionParams
from foundation import protocol as P
from foundation.errors import MorphoGearError
from foundation.estimator_params import load_estimator
from foundation.params import (
    Calibration,
    GaitParams,
    RobotParams,
    apply_calibration,
    default_params_dir,
)
from foundation.quat import euler_frd
from foundation.units import GRAVITY_M_S2

from .config import (
    GAITS,
    MOCAP_HZ,
    MOCAP_TO_COMPANION_HZ,
    PATHS,
    VARIANT_OF,
    ExperimentConfig,
    experiment_gait_params,
    reference_path,
)
from .metrics import path_errors

SPIN_DOWN_WAIT_S = 10.0          # an assisted trial waits this long at most for the disarm


@dataclass
class TrialResult:
    path: str
    gait: str
    trial: int
    status: str                   # completed | fell | diverged | refused | failed | timeout | error
    reason: str
    fell: bool
    rmse_cm: float | None
    max_error_cm: float | None
    mean_lateral_cm: float | None
    end_north_m: float
    end_east_m: float
    progress_m: float             # along the path from its start to where the walk ended
    sim_time_s: float
    wall_time_s: float
    real_time_factor: float
    samples: int
    max_tilt_deg: float
    friction: float
    start_ne_m: tuple[float, float]
    start_yaw_deg: float
    commanded_m: float = 0.0      # the path's length: what the commands asked for
    short: bool = False           # completed, but it walked less than SHORT_FRACTION of commanded_m
    swing_foot_contact_fraction: float = 0.0
    max_tracking_error_deg: dict = field(default_factory=dict)
    corrections: int = 0                    # line keeping: cycle corrections handed to the engine
    corrections_saturated: int = 0
    trims: int = 0                          # line keeping "ticks": body trims set
    trims_saturated: int = 0                # ... of them at the engine's trim bounds
    trims_refused: int = 0                  # ... tries the engine refused (less was asked instead)
    pose_error_cm: dict = field(default_factory=dict)   # the companion's estimate against the truth
    assist_fraction: float | None = None     # rotor assist runs: weight share carried by the rotors
    sway: dict = field(default_factory=dict)
    energy: dict = field(default_factory=dict)
    trajectory_ne_m: list = field(default_factory=list, repr=False)
    cross_track_m: list = field(default_factory=list, repr=False)


# a trial that ends short of this share of the commanded distance is marked short: its error is
# over a shorter path than the table's heading says (the tables show the distance walked)
SHORT_FRACTION = 0.9


def run_trial(cfg: ExperimentConfig, gait: str, trial: int, *, robot: RobotParams | None = None,
              gait_params: GaitParams | None = None, video_path: Path | None = None,
              log: Callable[[str], None] | None = None, assist: float | None = None,
              calibration: Calibration | None = None, observe: list[Callable] | None = None) -> TrialResult:
    """Run one trial of ``gait`` on ``cfg.path``; never raises for what happens in the world.

    ``assist``: the share of the weight the rotors carry during the walk (ROTOR_ASSIST before
    it; None or 0: the rotors stay off, the FC stays disarmed). ``calibration``: the joint zero
    corrections the companion runs with (its servo map), default ``cfg.calibration_rad``.
    ``observe``: more observers ``(sim) -> None`` called after every control period (research
    benches); like the trial's own, they must only read.
    """
    from mav_sim_stub.lockstep import LockstepCommandError, LockstepSim, MocapConfig, RunEnded
    from mav_sim_stub.physics import MujocoVehicle, StartPose, Terrain

    t_wall = time.perf_counter()
    robot = cfg.robot(robot)
    gp = experiment_gait_params(cfg.theta1_init_deg, gait_params)
    errors = cfg.error_model().draw(cfg.seed)          # one robot for the whole experiment
    # a variant (the straight-body canter) shares its gait's seeds: the same robot, placements, floors
    ss = np.random.SeedSequence([int(cfg.seed), GAITS.index(VARIANT_OF.get(gait, gait)), PATHS.index(cfg.path), int(trial)])
    rng = np.random.default_rng(ss)
    n0, e0 = rng.normal(0.0, cfg.placement_sigma_m, 2)
    # the robot is placed so that the gait's walking direction (cfg.walk_axis) is the path's
    heading = cfg.walk_direction_rad(gait)
    yaw0 = math.radians(rng.normal(0.0, cfg.placement_yaw_sigma_deg)) - heading
    friction = float(rng.uniform(*cfg.friction_range))
    play_seed, mocap_seed = (int(x) for x in rng.integers(0, 2**31, 2))
    patch_seed = int(rng.integers(0, 2**31))     # drawn last: the draws above keep their values

    step_m = gp.common.step_length_m
    leg_m = cfg.right_angle_steps * step_m
    ref = reference_path(cfg.path, cfg.distance_m, leg_m)
    ra = float(assist or 0.0)
    if calibration is None and cfg.calibration_rad is not None:
        calibration = Calibration(path="", source=cfg.calibration_source, created_utc="", method="experiment",
                                  hip_yaw_sigma_rad=math.radians(0.1),
                                  offsets_rad=np.asarray(cfg.calibration_rad, dtype=float))
    params = CompanionParams(robot=apply_calibration(robot, calibration) if calibration is not None else robot,
                             gait=gp, assist=cfg.assist_params, estimator=load_estimator(),
                             calibration=calibration, params_dir=default_params_dir())
    # the grippers are welded open (the companion's standing pose; 8 DoF fewer, faster physics),
    # at the angle their servos' ticks give, so the companion's gripper goals land on it exactly
    grip = _tick_angle(robot, robot.gripper.open_rad)
    stand = StartPose.standing(robot, gp.common.theta1_init_rad, north_m=n0, east_m=e0, yaw_rad=yaw0)
    vehicle = MujocoVehicle(robot, StartPose(legs_rad=stand.legs_rad, grippers_rad=np.full(4, grip),
                                             north_m=n0, east_m=e0, yaw_rad=yaw0),
                            rates=cfg.rates(),
                            terrain=Terrain(kind=cfg.terrain, friction=friction, seed=cfg.seed, size_m=2.5,
                                            clear_radius_m=0.45, friction_patch_sigma=cfg.friction_patch_sigma,
                                            friction_patch_seed=patch_seed),
                            errors=errors, play_seed=play_seed, live_grippers=False)
    if calibration is not None:
        vehicle.goal_limit_shift_rad = calibrated_goal_limit_shift_rad(calibration)
    mocap = MocapConfig(rate_hz=MOCAP_HZ, position_sigma_m=cfg.mocap_position_sigma_m,
                        to_companion=cfg.pose_source != "odometry",
                        send_rate_hz=MOCAP_TO_COMPANION_HZ, delay_s=cfg.pose_delay_s, seed=mocap_seed)
    requests = _requests(cfg, gait, ref, leg_m, ra, heading)
    budget = _budget(cfg, requests, robot, gp, gait)
    status, reason = "completed", ""
    walk = _WalkWindow()
    recorder = None
    sim = None
    try:
        sim = LockstepSim(params, cfg.program_config(), vehicle, world_robot=robot, fc_params=cfg.fc_params(),
                          mocap=mocap)
        sim.observers.append(walk)
        diag = _Diagnostics()
        sway = _Sway(walk)
        truth = _EstimateError(walk)
        sim.observers += [diag, truth, *([sway] if assist is not None else []), *(observe or ())]
        meter = _EnergyMeter(walk)
        if assist is not None:           # the energy figures come with an assist level (0 included)
            sim.fc_hooks.append(meter)
        if video_path is not None:
            recorder = _video(vehicle, video_path, log)
            if recorder is not None:
                sim.observers.append(lambda s: recorder.on_tick(s.ticks, s.vehicle))
        client = sim.client
        client.wait_for_fc()
        sim.run_for(cfg.settle_s)
        if ra > 0.0:
            client.send(P.RotorAssistRequest(ra, True), timeout_s=5.0)
        for req in requests:
            client.send(req, timeout_s=budget)
        if ra > 0.0:
            assist_ctl = sim.program.body.assist
            sim.run_until(lambda: assist_ctl.state == "off" and not sim.fc.armed, SPIN_DOWN_WAIT_S)
    except LockstepCommandError as exc:
        if exc.result is None:
            status = "timeout"
        else:
            status = "refused" if exc.result in (P.MavResult.DENIED, P.MavResult.UNSUPPORTED) else "failed"
        reason = str(exc)
    except RunEnded as exc:
        status, reason = exc.status, exc.reason
    except MorphoGearError as exc:      # the program refused at start-up (a plan it cannot walk)
        status, reason = "refused", str(exc)
    if recorder is not None:
        written = recorder.close()
        if log:
            log(f"  video written: {written}")
    wall = time.perf_counter() - t_wall
    if sim is None:
        return _no_run(cfg, gait, trial, status, reason, friction, (n0, e0), yaw0, wall)
    t0, t1 = walk.start_s, walk.end_s
    if t0 is None:
        t0 = t1 = sim.time_s
    times, pos = sim.mocap_track(t0, t1 if t1 is not None else math.inf)
    ne = pos[:, :2]
    end = ne[-1] if len(ne) else vehicle.pose_ned()[0][:2]
    progress = ref.along_m(float(end[0]), float(end[1])) if len(ne) else 0.0
    ok = status == "completed" and len(ne) > 1
    err = path_errors(ne, ref) if ok else {"rmse_cm": None, "max_error_cm": None, "mean_lateral_cm": None,
                                           "cross_track_m": ref.cross_track_m(ne) if len(ne) else np.zeros(0)}
    body = sim.program.body
    keeper = sim.program.keeper
    res = TrialResult(
        path=cfg.path, gait=gait, trial=trial, status=status, reason=reason, fell=status == "fell",
        rmse_cm=err["rmse_cm"], max_error_cm=err["max_error_cm"], mean_lateral_cm=err["mean_lateral_cm"],
        end_north_m=float(end[0]), end_east_m=float(end[1]), progress_m=float(progress),
        sim_time_s=sim.time_s, wall_time_s=wall, real_time_factor=sim.time_s / wall if wall > 0 else math.inf,
        samples=int(len(ne)), max_tilt_deg=math.degrees(sim.max_tilt_rad), friction=friction,
        start_ne_m=(float(n0), float(e0)), start_yaw_deg=math.degrees(yaw0), commanded_m=ref.length_m,
        short=bool(status == "completed" and progress < SHORT_FRACTION * ref.length_m),
        swing_foot_contact_fraction=diag.swing_contact_fraction(), max_tracking_error_deg=diag.max_error_deg(),
        corrections=keeper.corrections if keeper is not None else 0,
        corrections_saturated=keeper.saturated if keeper is not None else 0,
        trims=body.stats.trims, trims_saturated=body.stats.trims_saturated, trims_refused=body.stats.trims_refused,
        pose_error_cm=truth.summary(), trajectory_ne_m=ne.tolist(), cross_track_m=list(err["cross_track_m"]))
    if assist is not None:
        res.assist_fraction = float(assist)
        res.sway = sway.summary()
        walked = max(progress, 1e-6)
        mass = robot.body.mass_kg * GRAVITY_M_S2
        res.energy = {"walk_wh": meter.walk_wh, "total_wh": meter.total_wh, "walk_s": meter.walk_s,
                      "wh_per_m": meter.walk_wh / walked if ok else None,
                      "mean_power_w": meter.walk_wh * 3600.0 / meter.walk_s if meter.walk_s else None,
                      "peak_thrust_weight_fraction": meter.peak_thrust_n / mass,
                      "mean_thrust_weight_fraction": meter.walk_thrust_ns / meter.walk_s / mass if meter.walk_s else None,
                      "attitude_targets_sent": body.assist.sent_targets if body.assist is not None else 0,
                      "fc_armed_at_end": bool(sim.fc.armed),
                      "fc_landed_throughout": bool(meter.landed_throughout)}
    sim.close()
    return res


def _tick_angle(robot: RobotParams, joint_rad: float) -> float:
    """``joint_rad`` as a gripper servo's whole ticks give it back."""
    from companion.servo.joint_map import build_joint_map

    js = next(j for j in build_joint_map(robot, robot.bus.protocol) if j.joint_index == 3)
    return js.to_joint_rad(js.to_ticks(joint_rad))


def _requests(cfg: ExperimentConfig, gait: str, ref, leg_m: float, assist: float, heading: float = 0.0) -> list:
    """The commands the protocol sends, in order (body frame: 0 forward, 90 deg right; the first
    leg of the path ``heading`` right of forward, the robot placed turned left by as much)."""
    plan = P.PLAN_AS_ASKED
    if cfg.path == "straight":
        return [P.WalkRequest(cfg.distance_m, heading, gait, 1.0, P.FRAME_BODY, plan)]
    if cfg.closed_loop and cfg.closed_loop_mode == "walk-to":
        return [P.WalkToRequest(float(n), float(e), gait, 1.0, P.WALK_TO_ACCEPT_M, plan) for n, e in ref.points[1:]]
    return [P.WalkRequest(leg_m, heading, gait, 1.0, P.FRAME_BODY, plan),
            P.WalkRequest(leg_m, heading + math.pi / 2, gait, 1.0, P.FRAME_BODY, plan)]


def _budget(cfg: ExperimentConfig, requests: list, robot, gp, gait: str) -> float:
    """Simulated time a command may take: its plan's duration, twice over, plus transitions."""
    from modes.walk.engine import GaitEngine, WalkCommand

    worst = 0.0
    for req in requests:
        dist = req.distance_m if isinstance(req, P.WalkRequest) else cfg.right_angle_steps * gp.common.step_length_m
        try:
            engine = GaitEngine(robot, gp, min_assist_fraction=cfg.straight_canter_min if gait in VARIANT_OF else None)
            s = engine.command(WalkCommand(gait=gait, direction_rad=0.0, distance_m=dist,
                                           rotor_assist=0.99 if gait in VARIANT_OF else 0.0))
            worst = max(worst, float(s.get("duration_s", 30.0)))
        except ValueError:
            worst = max(worst, 30.0)      # the companion refuses it: the trial ends refused with its reason
    legs = P.WALK_TO_MAX_LEGS if cfg.closed_loop_mode == "walk-to" and cfg.closed_loop else 1
    return legs * (2.0 * worst + 5.0) + 10.0


def calibrated_goal_limit_shift_rad(calibration: Calibration) -> np.ndarray:
    """Where the servos' position limits move, in the world's goal convention, when the
    companion drives through ``calibration`` (4 legs x 3 joints, rad): its driver writes the
    limits through the calibrated servo map (zero - direction * c), so a joint at its limit in
    the companion's frame is the world's goal limit - c. Without the shift the world refuses a
    goal the real servo takes (a calibrated walk near a hip-yaw limit failed as a servo fault)."""
    return -np.asarray(calibration.offsets_rad, dtype=float)


def _video(vehicle, path: Path, log):
    from mav_sim_stub.physics.video import VideoRecorder

    try:
        return VideoRecorder(vehicle, path, control_hz=vehicle.rates.control_hz)
    except RuntimeError as exc:
        if log:
            log(f"  video skipped: {exc}")
        return None


def _no_run(cfg, gait, trial, status, reason, friction, start_ne, yaw0, wall) -> TrialResult:
    return TrialResult(path=cfg.path, gait=gait, trial=trial, status=status, reason=reason, fell=False,
                       rmse_cm=None, max_error_cm=None, mean_lateral_cm=None, end_north_m=float(start_ne[0]),
                       end_east_m=float(start_ne[1]), progress_m=0.0, sim_time_s=0.0, wall_time_s=wall,
                       real_time_factor=0.0, samples=0, max_tilt_deg=0.0, friction=friction,
                       start_ne_m=(float(start_ne[0]), float(start_ne[1])), start_yaw_deg=math.degrees(yaw0))


# ---------------------------------------------------------------------------------------------
# Observers: what the metrics read from the world and the program; nothing here acts


class _WalkWindow:
    """The walk: from the first tick the gait engine leaves standing to the last tick it is
    back to standing (an assisted walk's spin-up and spin-down lie outside)."""

    def __init__(self):
        self.start_s: float | None = None
        self.end_s: float | None = None
        self.walking = False

    def __call__(self, sim) -> None:
        state = sim.program.body.engine.state
        moving = state not in ("standing", "moving")
        if moving and not self.walking:
            self.walking = True
            if self.start_s is None:
                self.start_s = sim.time_s
        elif not moving and self.walking:
            self.walking = False
            self.end_s = sim.time_s


class _Sway:
    """Body roll and pitch (truth) at 100 Hz over the walk. Sway = RMS of each angle about its
    own mean over the walk (a steady lean is not sway) and its peak-to-peak range; ``rms_deg``
    combines both axes, sqrt(rms_roll^2 + rms_pitch^2)."""

    def __init__(self, walk: _WalkWindow):
        self.walk = walk
        self.rp: list[tuple[float, float]] = []

    def __call__(self, sim) -> None:
        if sim.ticks % 2 or not self.walk.walking:
            return
        r, p, _ = euler_frd(sim.vehicle.pose_ned()[1])
        self.rp.append((r, p))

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


class _EnergyMeter:
    """Battery energy (Wh) from the FC battery model, integrated after each FC step; split into
    the walk and the rest; rotor thrust peak and walk mean; whether the FC's land detector ever
    saw a lift-off."""

    def __init__(self, walk: _WalkWindow):
        self.walk = walk
        self.walk_wh = self.total_wh = self.walk_s = 0.0
        self.peak_thrust_n = 0.0
        self.walk_thrust_ns = 0.0
        self.landed_throughout = True

    def __call__(self, fc, dt_s: float) -> None:
        r = fc.battery.reading()
        e = r.voltage_v * r.current_a * dt_s / 3600.0
        self.total_wh += e
        thrust = 0.0
        for t in fc.vehicle.rotor_thrust_n().tolist():      # six rotors: numpy's sum of six, in order
            thrust += t                                      # (not sum(): 3.12's compensates)
        if self.walk.walking:
            self.walk_wh += e
            self.walk_s += dt_s
            self.walk_thrust_ns += thrust * dt_s
        self.peak_thrust_n = max(self.peak_thrust_n, thrust)
        self.landed_throughout = self.landed_throughout and fc.land_complete


class _EstimateError:
    """The companion's ground estimate against the truth at 100 Hz over the walk (cm)."""

    def __init__(self, walk: _WalkWindow):
        self.walk = walk
        self.err: list[float] = []

    def __call__(self, sim) -> None:
        if sim.ticks % 2 or not self.walk.walking:
            return
        est = sim.program.nav.estimator
        if est is None:
            return
        e = est.estimate
        p = sim.vehicle.pose_ned()[0]
        self.err.append(math.hypot(e.north_m - p[0], e.east_m - p[1]))

    def summary(self) -> dict:
        if not self.err:
            return {}
        a = np.array(self.err) * 100
        return {"rms": float(np.sqrt(np.mean(a ** 2))), "max": float(a.max()), "end": float(a[-1])}


class _Diagnostics:
    """Where walking loses its way: feet planned in the air that touch the ground, and how far
    each joint type lags its goal (servo saturation), at 100 Hz while walking."""

    def __init__(self):
        self.swing_ticks = 0
        self.swing_touching = 0
        self.max_err = np.zeros(3)

    def __call__(self, sim) -> None:
        out = sim.program.body.engine.status
        if sim.ticks % 2 or out.state == "standing":
            return
        planned_swing = ~np.asarray(out.contacts, bool)
        if planned_swing.any():
            feet, _ = sim.vehicle.contacts()
            self.swing_ticks += int(planned_swing.sum())
            self.swing_touching += int((feet & planned_swing).sum())
        fb = sim.program.body.feedback
        if fb is not None:
            self.max_err = np.maximum(self.max_err, np.max(np.abs(fb.legs_rad - out.joints_rad), axis=0))

    def swing_contact_fraction(self) -> float:
        return self.swing_touching / self.swing_ticks if self.swing_ticks else 0.0

    def max_error_deg(self) -> dict:
        return {j: round(float(np.degrees(e)), 2) for j, e in zip(("hip_yaw", "hip_pitch", "knee"), self.max_err, strict=True)}
