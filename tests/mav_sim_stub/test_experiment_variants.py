"""Experiment variants: calibration applied to the goals, the estimator as the closed loop's
pose source (with and without mocap), and the side-by-side comparison report."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from mav_sim_stub.experiment import (
    ExperimentConfig,
    ExperimentError,
    _CalibratedGoals,
    run_comparison,
    variant_config,
)
from mav_sim_stub.physics.lockstep import ControlOutput


def test_calibrated_goals_go_out_minus_the_correction():
    cal = np.zeros((4, 3))
    cal[0, 0] = math.radians(0.7)

    class Inner:
        summaries = ["x"]

        def tick(self, t):
            return ControlOutput(np.ones((4, 3)), np.zeros(4), done=t > 1)

    wrapped = _CalibratedGoals(Inner(), cal)
    out = wrapped.tick(2.0)
    assert out.done and out.legs_rad[0, 0] == pytest.approx(1.0 - math.radians(0.7))
    assert np.all(out.legs_rad[1:] == 1.0) and wrapped.summaries == ["x"]


def test_variants_and_bad_configs():
    cfg = ExperimentConfig(gaits=("gallop",), trials=1)
    assert variant_config(cfg, "closed-odometry").pose_source == "odometry"
    with pytest.raises(ExperimentError, match="needs a calibration"):
        variant_config(cfg, "calibrated")
    with pytest.raises(ExperimentError, match="unknown variant"):
        variant_config(cfg, "sideways")
    with pytest.raises(ExperimentError, match="pose_source"):
        ExperimentConfig(pose_source="gps")
    with pytest.raises(ExperimentError, match="calibration_rad"):
        ExperimentConfig(calibration_rad=((0.0,) * 3,) * 3)


def test_comparison_same_seeds_side_by_side(tmp_path):
    cfg = ExperimentConfig(gaits=("gallop",), trials=1, seed=4, distance_m=0.42)
    cal = ((math.radians(0.5), 0.0, 0.0),) + ((0.0, 0.0, 0.0),) * 3
    comp = run_comparison(cfg, tmp_path, ("open", "closed-odometry", "calibrated"), calibration_rad=cal,
                          calibration_source="test", log=lambda s: None)
    md = (tmp_path / "results.md").read_text()
    for row in ("paper (Table III", "target (issue 7) | <= 0.8", "| open loop |",
                "| closed loop, leg odometry + IMU only |", "| calibrated, open loop |"):
        assert row in md
    runs = {r["variant"]: r["runs"][0] for r in comp["variants"]}
    # the estimator ran in the odometry-only variant and its error against the truth is reported
    pe = runs["closed-odometry"]["pose_error_cm"]
    assert pe is not None and 0.0 < pe["rms"] < 20.0
    assert runs["open"]["pose_error_cm"] is None
    # same seed, same placement: open and calibrated start the same, the goals differ
    a = json.loads((tmp_path / "open" / "results.json").read_text())["runs"][0]["trials"][0]
    b = json.loads((tmp_path / "calibrated" / "results.json").read_text())["runs"][0]["trials"][0]
    assert a["start_ne_m"] == b["start_ne_m"] and a["friction"] == b["friction"]
    assert a["trajectory_ne_m"] != b["trajectory_ne_m"]


def test_command_line_calibrated_needs_this_seeds_calibration(tmp_path, capsys):
    from foundation.params import calibration_toml, load_robot
    from morphogear.commands import experiment_cmd

    p = argparse.ArgumentParser()
    experiment_cmd.register(p.add_subparsers())
    f = tmp_path / "cal.toml"
    f.write_text(calibration_toml(np.zeros((4, 3)), load_robot().leg_names, source="sim seed 3",
                                  created_utc="", method="", hip_yaw_sigma_rad=0.01))
    args = p.parse_args(["experiment", "--gait", "trot", "--trials", "1", "--seed", "5", "--out",
                         str(tmp_path / "o"), "--calibrated", str(f)])
    assert args.func(args) == 2
    assert "'sim seed 3'" in capsys.readouterr().err
    args = p.parse_args(["experiment", "--gait", "trot", "--trials", "1", "--seed", "5", "--out",
                         str(tmp_path / "o"), "--calibrated", str(tmp_path / "missing.toml")])
    assert args.func(args) == 2
    assert "morphogear calibrate --sim --seed 5" in capsys.readouterr().err


def test_trot_corrections_use_the_settled_late_part_of_the_cycle():
    from types import SimpleNamespace

    from mav_sim_stub.experiment import CORRECTION_WINDOWS, CycleCorrector, reference_path

    pose = {"t": 0.0, "e": 0.0}
    c = CycleCorrector(polyline=reference_path("straight", 1.0, 0.0), integral_gain=0.0,
                       pose_fn=lambda: SimpleNamespace(time_s=pose["t"], position_ned_m=np.array([0.3, pose["e"], 0.0]),
                                                       yaw_rad=0.0))
    got = []
    engine = SimpleNamespace(max_lateral_m=0.03, max_heading_rad=math.radians(3.0),
                             correct=lambda lateral_m, heading_rad: got.append((lateral_m, heading_rad)))
    lo, hi = CORRECTION_WINDOWS["trot"]
    for k in range(100):
        phase = k / 100
        pose["t"], pose["e"] = k * 0.01, (0.05 if phase < lo else 0.01)    # early sway 5 cm, settled 1 cm
        c(engine, SimpleNamespace(state="walking", cycle=0, phase=phase, gait="trot"))
    assert len(got) == 1 and got[0][0] == pytest.approx(-0.01)
    got.clear()
    c2 = CycleCorrector(polyline=c.polyline, pose_fn=c.pose_fn, integral_gain=0.0)
    for k in range(100):                                        # the gallop averages the whole cycle
        phase = k / 100
        pose["t"], pose["e"] = 10 + k * 0.01, (0.05 if phase < 0.4 else 0.01)
        c2(engine, SimpleNamespace(state="walking", cycle=0, phase=phase, gait="gallop"))
    assert len(got) == 1 and -0.04 < got[0][0] < -0.02


def test_calibrated_goals_get_the_calibrated_servo_limits():
    """A joint planned at its limit goes out as limit - c through a calibration c; the servo
    limits a calibrated driver writes move with it (they refused 6 of 7 calibrated right-angle
    trials at 30.01 deg before)."""
    from foundation.params import load_gait, load_robot
    from mav_sim_stub.physics import MujocoVehicle, StartPose
    from mav_sim_stub.physics.world import VehicleInputError

    robot = load_robot()
    v = MujocoVehicle(robot, StartPose.standing(robot, load_gait().common.theta1_init_rad), live_grippers=False)
    grips = np.full(4, robot.gripper.closed_rad)
    legs = StartPose.standing(robot, load_gait().common.theta1_init_rad).legs_rad.copy()
    legs[1, 0] = v.kin.upper_rad[0] + math.radians(0.5)
    with pytest.raises(VehicleInputError, match="right_hind.hip_yaw"):
        v.set_joint_targets(legs, grips)
    v.goal_limit_shift_rad = np.zeros((4, 3))
    v.goal_limit_shift_rad[1, 0] = math.radians(0.7)
    v.set_joint_targets(legs, grips)                       # inside the shifted limit
    legs[1, 0] += math.radians(0.3)
    with pytest.raises(VehicleInputError, match=r"outside \[-29.3, 30.7\]"):
        v.set_joint_targets(legs, grips)


def test_the_integral_term_removes_a_steady_offset_and_restarts_with_each_command():
    from types import SimpleNamespace

    from mav_sim_stub.experiment import CycleCorrector, reference_path

    pose = {"t": 0.0}
    c = CycleCorrector(polyline=reference_path("straight", 1.0, 0.0), integral_gain=0.5,
                       pose_fn=lambda: SimpleNamespace(time_s=pose["t"], position_ned_m=np.array([0.3, 0.01, 0.0]),
                                                       yaw_rad=0.0))
    got = []
    engine = SimpleNamespace(max_lateral_m=0.03, max_heading_rad=math.radians(3.0),
                             correct=lambda lateral_m, heading_rad: got.append(lateral_m))
    for cycle in range(3):
        for k in range(100):
            pose["t"] += 0.01
            c(engine, SimpleNamespace(state="walking", cycle=cycle, phase=k / 100, gait="gallop"))
    assert got == pytest.approx([-0.015, -0.02, -0.025])      # 1 cm offset: P 1 cm + 0.5 x the sum
    c(engine, SimpleNamespace(state="standing", cycle=0, phase=0.0, gait=None))
    for k in range(100):
        pose["t"] += 0.01
        c(engine, SimpleNamespace(state="walking", cycle=0, phase=k / 100, gait="gallop"))
    assert got[-1] == pytest.approx(-0.015)                    # a new command starts the sum again
