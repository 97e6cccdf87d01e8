"""The hip-yaw calibration of the experiments' robot, by the companion itself on the simulated clock.

The robot is the experiments' robot of ``seed`` (its joint zero errors and backlash drawn by
:meth:`ExperimentConfig.error_model`), so a calibration made here is for ``morphogear
experiment --seed N``. The companion's own CALIBRATE (:mod:`companion.onboard_calibration`)
plays the routine, averages the holds from its estimator (the mocap stand-in at 50 Hz, leg
odometry, the FC's yaw), fits and, unless it is a dry run, writes the file it is told to
(``ProgramConfig.calibration_path``): exactly what it does on the robot, started by a
CALIBRATE command from the experiment's client.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.program import CompanionParams, ProgramConfig
from foundation import protocol as P
from foundation.estimator_params import EstimatorParams, load_estimator
from foundation.params import (
    Calibration,
    GaitParams,
    RobotParams,
    apply_calibration,
    default_params_dir,
)
from foundation.sim_robot_params import SimRobotParams

from .config import MOCAP_HZ, MOCAP_TO_COMPANION_HZ, ExperimentConfig, experiment_gait_params

CALIBRATE_TIMEOUT_S = 120.0


@dataclass
class SimCalibration:
    """What the companion reported (its ``calibration:`` lines), its result, and the truth."""

    ok: bool
    reason: str                      # why not, when not ok (the companion's FAILED/DENIED reason)
    lines: list[str]                 # the companion's STATUSTEXT lines, without the prefix
    result: dict | None              # ``OnboardCalibration.last_result``
    true_offsets_rad: np.ndarray     # the simulated robot's zero errors (4, 3)
    sim_time_s: float
    estimator_counters: dict


def run_calibration(seed: int, calibration: Calibration | None, *, save_to: Path | None, source: str,
                    robot: RobotParams | None = None, gait_params: GaitParams | None = None,
                    estimator_params: EstimatorParams | None = None, hold_s: float = 0.8, move_s: float = 1.2,
                    max_sigma_deg: float = 0.5, friction: float = 0.8,
                    sim_robot: SimRobotParams | None = None) -> SimCalibration:
    """CALIBRATE on the simulated robot of ``seed``, the companion running with ``calibration``
    (None: none); with ``save_to`` it writes that file (``source`` in it), else a dry run.
    ``sim_robot``: the simulated robot whose spreads the seed draws from (None: the bundled
    ``sim_robot.toml``, the experiments' default)."""
    from foundation.params import load_robot
    from mav_sim_stub.fc.params_store import FcParams
    from mav_sim_stub.lockstep import LockstepCommandError, LockstepSim, MocapConfig, RunEnded
    from mav_sim_stub.physics import MujocoVehicle, StartPose, Terrain

    from .trial import _tick_angle

    cfg = ExperimentConfig.for_sim_robot(sim_robot, seed=seed) if sim_robot else ExperimentConfig(seed=seed)
    robot = robot or load_robot()
    gp = experiment_gait_params(cfg.theta1_init_deg, gait_params)
    errors = cfg.error_model().draw(cfg.seed)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xCA1]))
    grip = _tick_angle(robot, robot.gripper.open_rad)
    stand = StartPose.standing(robot, gp.common.theta1_init_rad)
    vehicle = MujocoVehicle(robot, StartPose(legs_rad=stand.legs_rad, grippers_rad=np.full(4, grip)),
                            terrain=Terrain(friction=friction), errors=errors,
                            play_seed=int(rng.integers(0, 2**31)), live_grippers=False)
    params = CompanionParams(robot=apply_calibration(robot, calibration) if calibration is not None else robot,
                             gait=gp, assist=cfg.assist_params, estimator=estimator_params or load_estimator(),
                             calibration=calibration, params_dir=default_params_dir())
    config = ProgramConfig(body_trim_hz=0.0, calibration_path=save_to, calibration_source=source)
    mocap = MocapConfig(rate_hz=MOCAP_HZ, send_rate_hz=MOCAP_TO_COMPANION_HZ, seed=int(rng.integers(0, 2**31)))
    with LockstepSim(params, config, vehicle, world_robot=robot, fc_params=FcParams.load(), mocap=mocap) as sim:
        ok, reason = True, ""
        try:
            sim.client.wait_for_fc()
            sim.run_for(cfg.settle_s)
            t0 = sim.time_s
            sim.client.send(P.CalibrateRequest(save=save_to is not None, hold_s=hold_s, move_s=move_s,
                                               max_sigma_deg=max_sigma_deg), timeout_s=CALIBRATE_TIMEOUT_S)
        except LockstepCommandError as exc:
            ok, reason = False, exc.reason or str(exc)
            t0 = 0.0
        except RunEnded as exc:
            ok, reason = False, str(exc)
            t0 = 0.0
        sim.run_for(0.1)            # the result lines trail the final ack by a router pass
        est = sim.program.nav.estimator
        return SimCalibration(ok=ok, reason=reason, lines=sim.client.texts_since(t0, P.CALIBRATION_TEXT),
                              result=sim.program.calibrator.last_result,
                              true_offsets_rad=np.asarray(errors.zero_offset_rad, dtype=float).copy(),
                              sim_time_s=sim.time_s,
                              estimator_counters=est.counters if est is not None else {})


def hip_yaw_error_deg(true_offsets_rad: np.ndarray, hip_yaw_zero_deg) -> float:
    """RMS over the legs of the hip-yaw zero error left (deg), truth against a calibration."""
    return math.degrees(float(np.sqrt(np.mean((true_offsets_rad[:, 0] - np.radians(hip_yaw_zero_deg)) ** 2))))
