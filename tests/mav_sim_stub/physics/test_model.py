"""The MJCF follows params, matches the kinematics' frames, and stands/falls as it should."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import mujoco
import numpy as np
import pytest

from foundation.params import default_params_dir, load_robot
from mav_sim_stub.fc.vehicle import Vehicle
from mav_sim_stub.physics.model import build_mjcf
from mav_sim_stub.physics.servo import ErrorModel, JointErrors
from mav_sim_stub.physics.terrain import Terrain
from mav_sim_stub.physics.world import MujocoVehicle, StartPose

THETA1 = math.radians(30.0)


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def test_model_compiles_with_total_mass_from_params(robot):
    spec = build_mjcf(robot, timestep_s=1 / 1200, errors=ErrorModel().draw(3))
    m = mujoco.MjModel.from_xml_string(spec.xml)
    assert m.body_mass.sum() == pytest.approx(robot.body.mass_kg, rel=1e-6)
    assert m.nu == robot.rotors.count + 4 * 3 + 4 * 2
    assert spec.backlash


def test_foot_sites_are_where_kinematics_says(robot):
    v = MujocoVehicle(robot, StartPose.standing(robot, THETA1))
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = rng.uniform(v.kin.lower_rad, v.kin.upper_rad, (4, 3))
        v.set_joint_state(q)
        np.testing.assert_allclose(v.foot_positions_body_frd(), v.kin.fk(q), atol=1e-9)


def test_model_follows_a_changed_link_length(tmp_path, robot):
    d = tmp_path / "params"
    shutil.copytree(default_params_dir(), d)
    text = (d / "robot.toml").read_text()
    assert "tibia_m = 0.275" in text
    (d / "robot.toml").write_text(text.replace("tibia_m = 0.275", "tibia_m = 0.320"))
    longer = load_robot(d / "robot.toml")
    v = MujocoVehicle(longer, StartPose.standing(longer, THETA1))
    q = v.kin.standing_joints(THETA1)
    v.set_joint_state(q)
    feet = v.foot_positions_body_frd()
    np.testing.assert_allclose(feet, v.kin.fk(q), atol=1e-9)
    # tibia vertical: the foot is (l_F sin theta1 + l_T) below the hip
    assert feet[0, 2] - robot.legs[0].hip_height_m == pytest.approx(0.155 * math.sin(THETA1) + 0.320, abs=1e-9)
    base = MujocoVehicle(robot, StartPose.standing(robot, THETA1))
    assert -v.pose_ned()[0][2] - (-base.pose_ned()[0][2]) == pytest.approx(0.045, abs=1e-3)


def test_vehicle_implements_the_protocol(robot):
    v = MujocoVehicle(robot, StartPose.standing(robot, THETA1))
    assert isinstance(v, Vehicle)


def test_stands_without_drifting(robot):
    errs = ErrorModel().draw(11)
    v = MujocoVehicle(robot, StartPose.standing(robot, THETA1), errors=errs, play_seed=5)
    q0 = v.kin.standing_joints(THETA1)
    for _ in range(100):                 # settle 0.5 s
        v.set_joint_targets(q0, np.full(4, robot.gripper.closed_rad))
        v.step(0.005)
    p0 = v.pose_ned()[0]
    for _ in range(400):                 # then 2 s more
        v.step(0.005)
    s = v.state()
    assert np.linalg.norm(s.position_ned_m - p0) < 1e-3
    assert all(s.feet_in_contact) and not s.body_in_contact
    assert v.tilt_rad() < math.radians(1.0)
    # standing height close to the kinematic one (servos sag a little under 10.4 kg)
    h_kin = v.kin.standing_height_m(THETA1) + robot.legs[0].hip_height_m   # hip is below the origin (FRD)
    assert 0.0 < h_kin - (-s.position_ned_m[2]) < 0.015
    np.testing.assert_allclose(s.specific_force_frd_m_s2, [0, 0, -9.81], atol=0.05)


def test_falls_when_torque_is_off(robot):
    v = MujocoVehicle(robot, StartPose.standing(robot, THETA1))
    h0 = -v.pose_ned()[0][2]
    v.set_torque(False)
    for _ in range(400):
        v.step(0.005)
    h = -v.pose_ned()[0][2]
    assert h < 0.5 * h0, f"body only sank from {h0:.3f} to {h:.3f} m"
    legs, _ = v.joint_positions()
    assert np.max(np.abs(legs - v.kin.standing_joints(THETA1))) > math.radians(20)   # the legs gave way


def test_calibration_offset_moves_the_joint_but_not_the_reading(robot):
    off = np.zeros((4, 3))
    off[0, 0] = math.radians(2.0)
    errs = JointErrors(zero_offset_rad=off, play_rad=np.zeros((4, 3)))
    v = MujocoVehicle(robot, StartPose.standing(robot, THETA1), errors=errs)
    q0 = v.kin.standing_joints(THETA1)
    for _ in range(200):
        v.set_joint_targets(q0, np.full(4, robot.gripper.closed_rad))
        v.step(0.005)
    legs, _ = v.joint_positions()
    assert abs(legs[0, 0] - q0[0, 0]) < math.radians(0.3)           # the servo thinks it is there
    true_yaw = v.data.qpos[v._ix.servo_q[0, 0]]
    assert true_yaw == pytest.approx(math.radians(2.0), abs=math.radians(0.3))


def test_backlash_lets_the_link_move_within_its_play(robot):
    play = np.full((4, 3), math.radians(2.0))
    v = MujocoVehicle(robot, StartPose.landing_gear(robot, on_ground=False, altitude_m=1.0),
                      errors=JointErrors(np.zeros((4, 3)), play))
    v.model.opt.gravity[:] = 0.0
    ix = v._ix
    dof = v.model.jnt_dofadr[v.model.joint("right_front_hip_yaw_play").id]
    v.data.xfrc_applied[:] = 0.0
    for sign in (+1, -1):
        v.data.qfrc_applied[:] = 0.0
        v.data.qfrc_applied[dof] = sign * 0.5     # push the link about its yaw axis
        for _ in range(100):
            v.step(0.005)
        play_pos = v.data.qpos[ix.play_q[0, 0]]
        assert play_pos == pytest.approx(sign * math.radians(1.0), abs=math.radians(0.1))
        assert abs(v.joint_positions()[0][0, 0]) < math.radians(0.2)   # the encoder saw nothing


def test_bad_goals_raise_with_a_reason(robot):
    from mav_sim_stub.physics.world import VehicleInputError

    v = MujocoVehicle(robot, StartPose.standing(robot, THETA1))
    q = v.kin.standing_joints(THETA1)
    bad = q.copy()
    bad[2, 0] = math.radians(45.0)
    with pytest.raises(VehicleInputError, match="left_hind.hip_yaw"):
        v.set_joint_targets(bad, np.zeros(4))
    with pytest.raises(VehicleInputError, match="finite"):
        v.set_joint_targets(np.full((4, 3), np.nan), np.zeros(4))
    for bad_throttle in (1.2, -0.01, math.nan, math.inf):
        t = np.full(6, 0.5)
        t[3] = bad_throttle
        with pytest.raises(VehicleInputError, match="0..1"):
            v.set_motor_throttle(t)
    assert np.all(v.data.ctrl[v._ix.rotor_act] == 0.0)     # nothing of a refused demand reached the rotors
    with pytest.raises(ValueError, match="does not divide"):
        v.step(0.0013)


def test_nan_ends_in_simulation_diverged(robot, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)          # MuJoCo writes MUJOCO_LOG.TXT into the working folder
    from mav_sim_stub.physics.world import SimulationDiverged

    v = MujocoVehicle(robot, StartPose.standing(robot, THETA1))
    v.data.qvel[7] = np.nan
    with pytest.raises(SimulationDiverged, match="non-finite or huge velocity"):
        v.step(0.005)


def test_bumpy_terrain_compiles_and_the_robot_stands_on_its_pad(robot):
    terrain = Terrain(kind="bumps", seed=2, size_m=2.0, bump_count=20)
    h = terrain.heights_m()
    assert h.max() > 0.5 * terrain.bump_height_m
    assert terrain.height_at_m(0.0, 0.0) < 1e-4
    v = MujocoVehicle(robot, StartPose.standing(robot, THETA1), terrain=terrain)
    for _ in range(200):
        v.step(0.005)
    s = v.state()
    assert all(s.feet_in_contact) and not s.body_in_contact


def test_physics_is_deterministic(robot):
    def run():
        v = MujocoVehicle(robot, StartPose.standing(robot, THETA1), errors=ErrorModel().draw(4), play_seed=9)
        q = v.kin.standing_joints(THETA1)
        for k in range(200):
            q2 = q.copy()
            q2[:, 0] = 0.2 * math.sin(k * 0.05)
            v.set_joint_targets(q2, np.full(4, robot.gripper.closed_rad))
            v.step(0.005)
        return v.data.qpos.copy()

    np.testing.assert_array_equal(run(), run())


def test_params_dir_exists():
    assert (Path(default_params_dir()) / "robot.toml").exists()


def test_grippers_close_when_live_and_refuse_to_move_when_welded(robot):
    from mav_sim_stub.physics.world import VehicleInputError

    start = StartPose.landing_gear(robot)                    # grippers open
    live = MujocoVehicle(robot, start)
    q = live.kin.standing_joints(0.0)
    closed = np.full(4, robot.gripper.closed_rad)
    for _ in range(200):
        live.set_joint_targets(q, closed)
        live.step(0.005)
    _, grips = live.joint_positions()
    np.testing.assert_allclose(grips, closed, atol=np.radians(3.0))
    welded = MujocoVehicle(robot, start, live_grippers=False)
    assert welded.model.nv == live.model.nv - 8
    np.testing.assert_allclose(welded.joint_positions()[1], start.grippers_rad)
    with pytest.raises(VehicleInputError, match="welded"):
        welded.set_joint_targets(q, closed)


def test_servo_speed_is_limited_to_the_no_load_speed(robot):
    v = MujocoVehicle(robot, StartPose.landing_gear(robot, on_ground=False, altitude_m=2.0))
    v.model.opt.gravity[:] = 0.0
    q = v.kin.standing_joints(0.0)
    q[:, 0] = robot.leg_geometry.hip_yaw_max_rad          # a 30 deg step on every hip yaw
    dof = v._ix.servo_v[0, 0]
    peak = 0.0
    for _ in range(60):
        v.set_joint_targets(q, np.full(4, robot.gripper.open_rad))
        v.step(0.005)
        peak = max(peak, abs(v.data.qvel[dof]))
    w0 = robot.servo_models[robot.servo(robot.legs[0].name, "hip_yaw").model].max_speed_rad_s
    assert 0.85 * w0 < peak < 1.05 * w0
    assert abs(v.joint_positions()[0][0, 0] - q[0, 0]) < math.radians(1.0)   # and it gets there


@pytest.mark.parametrize("load_fraction, holds", [(0.8, True), (1.2, False)])
def test_servo_holds_below_stall_torque_and_gives_way_above(robot, load_fraction, holds):
    v = MujocoVehicle(robot, StartPose.landing_gear(robot, on_ground=False, altitude_m=2.0))
    v.model.opt.gravity[:] = 0.0
    q = v.kin.standing_joints(0.0)
    stall = robot.servo_models[robot.servo(robot.legs[0].name, "hip_yaw").model].stall_torque_nm
    dof = v._ix.servo_v[0, 0]
    for _ in range(100):
        v.data.qfrc_applied[dof] = load_fraction * stall
        v.set_joint_targets(q, np.full(4, robot.gripper.open_rad))
        v.step(0.005)
    err = abs(v.joint_positions()[0][0, 0] - q[0, 0])
    if holds:
        assert err < math.radians(4.0)
    else:
        assert err > math.radians(20.0)
