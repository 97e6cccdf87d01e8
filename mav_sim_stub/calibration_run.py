"""The calibration routine on the lockstep MuJoCo robot (``morphogear calibrate --sim``).

The robot is the experiments' robot: its joint zero errors and backlash are drawn from the
seed by the same error model (:meth:`mav_sim_stub.experiment.ExperimentConfig.error_model`),
so a calibration made with ``--seed N`` is for ``morphogear experiment --seed N``. The
routine (:data:`companion.calibration.ROUTINE_POSES`) is played through the calibration in use,
as the companion would play it: goals are the kinematics' joints minus the calibration, the
encoders' angles plus it. The estimator (:class:`companion.estimator.GroundEstimator`) runs on
the 100 Hz mocap, the leg odometry and the IMU's yaw, and every held pose is averaged into a
:class:`companion.calibration.Hold` for :func:`companion.calibration.identify_hip_yaw`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.calibration import Hold, HoldAverager, RoutinePlan, RoutineTiming
from companion.estimator import GroundEstimator
from companion.odometry import LegOdometry
from foundation.estimator_params import EstimatorParams, load_estimator

from .physics.lockstep import ControlOutput


class RoutineController:
    """Lockstep controller that plays a :class:`companion.calibration.RoutinePlan` through the
    calibration ``cal_rad`` (4, 3): the simulated servos are raw, so goals are the plan's true
    joints minus the calibration."""

    def __init__(self, plan: RoutinePlan, grippers_rad, cal_rad):
        self.plan = plan
        self.cal = np.asarray(cal_rad, dtype=float)
        self.grips = np.asarray(grippers_rad, dtype=float)

    def tick(self, time_s: float) -> ControlOutput:
        done = time_s >= self.plan.duration_s - 1e-9
        return ControlOutput(self.plan.joints_at(time_s) - self.cal, self.grips, done=done)


@dataclass
class RoutineResult:
    holds: list[Hold]
    status: str
    reason: str
    sim_time_s: float
    true_offsets_rad: np.ndarray      # the simulated robot's errors (the sim knows; a robot does not)
    estimator_counters: dict


def run_routine(seed: int, cal_rad: np.ndarray, *, robot=None, gait_params=None,
                estimator_params: EstimatorParams | None = None, timing: RoutineTiming | None = None,
                friction: float = 0.8) -> RoutineResult:
    """Play the routine on the simulated robot of ``seed`` with calibration ``cal_rad`` (4, 3)."""
    from foundation.params import load_robot
    from mav_sim_stub.experiment import ExperimentConfig, experiment_gait_params
    from mav_sim_stub.physics import LockstepRunner, MujocoVehicle, StartPose, Terrain
    from mav_sim_stub.physics.frames import euler_frd
    from modes.walk.engine import GaitEngine

    cfg = ExperimentConfig(seed=seed)
    robot = robot or load_robot()
    gp = experiment_gait_params(cfg.theta1_init_deg, gait_params)
    ep = estimator_params or load_estimator()
    timing = timing or RoutineTiming()
    errors = cfg.error_model().draw(cfg.seed)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xCA1]))
    vehicle = MujocoVehicle(robot, StartPose.standing(robot, gp.common.theta1_init_rad),
                            terrain=Terrain(friction=friction), errors=errors,
                            play_seed=int(rng.integers(0, 2**31)), live_grippers=False)
    engine = GaitEngine(robot, gp)
    cal = np.asarray(cal_rad, dtype=float)
    plan = RoutinePlan(engine.kin, engine.standing_feet(), timing)
    ctl = RoutineController(plan, np.full(4, robot.gripper.closed_rad), cal)
    runner = LockstepRunner(vehicle, mocap_seed=int(rng.integers(0, 2**31)))
    odo = LegOdometry(engine.kin, ep.odometry)
    p0, q0 = vehicle.pose_ned()
    est = GroundEstimator(ep, vehicle.time_s, p0[0], p0[1], euler_frd(q0)[2])
    att_sigma = 0.002                        # the FC stub's SIM_ATT_NOISE, rad
    acc = HoldAverager(plan.windows)
    last_mocap = [-1.0]
    contacts = np.ones(4, dtype=bool)

    def on_tick(k, v):
        t = v.time_s
        _, q = v.pose_ned()
        roll, pitch, yaw = (a + rng.normal(0.0, att_sigma) for a in euler_frd(q))
        legs = v.joint_positions()[0] + cal
        for inc in odo.update(t, legs, contacts, roll, pitch):
            est.update_odometry(inc)
        if k % 10 == 0:
            est.update_yaw(t, yaw)
        m = runner.last_mocap
        if m is not None and m.time_s > last_mocap[0]:
            last_mocap[0] = m.time_s
            est.update_external_pose(m.time_s, m.position_ned_m[0], m.position_ned_m[1], m.yaw_rad)
        if k % 2:
            return
        if any(a <= t <= b for a, b in acc.windows):
            est.predict_to(t)
            e = est.estimate
            acc.add(t, legs, e.north_m, e.east_m, e.yaw_rad, roll, pitch)

    log = runner.run(ctl, plan.duration_s + 2.0, on_tick=on_tick)
    holds: list[Hold] = acc.holds()
    return RoutineResult(holds, log.status, log.reason, log.sim_time_s, errors.zero_offset_rad.copy(),
                         est.counters)
