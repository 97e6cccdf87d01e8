"""Declared rates divide; mocap noise is sub-millimetre and seeded; rotors lag and lift."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foundation import rates
from foundation.params import load_robot
from mav_sim_stub.physics.frames import euler_frd
from mav_sim_stub.physics.mocap import MocapSource, vehicle_pose_fn
from mav_sim_stub.physics.world import MujocoVehicle, StartPose


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def test_declared_rates_divide():
    r = rates.Rates.checked()
    assert r.steps_per(rates.CONTROL_HZ) * rates.CONTROL_HZ == pytest.approx(rates.PHYSICS_HZ)
    rates.check_rates()


@pytest.mark.parametrize("kw, culprit", [
    (dict(physics_hz=1000.0), "FC loop"),          # 1000 / 400 = 2.5
    (dict(control_hz=180.0), "control"),          # 1200 / 180 = 6.67
    (dict(mocap_hz=0.0), "mocap"),
])
def test_rates_that_do_not_divide_raise(kw, culprit):
    with pytest.raises(ValueError, match=culprit):
        rates.Rates.checked(**kw)


def test_telemetry_must_divide_fc_loop():
    with pytest.raises(ValueError, match="telemetry ATTITUDE"):
        rates.check_rates(rates.Rates(), {"ATTITUDE": 30.0})


def test_mocap_noise_is_sub_millimetre_and_seeded(robot):
    v = MujocoVehicle(robot, StartPose.standing(robot, math.radians(30), yaw_rad=0.3))
    truth = v.pose_ned()[0]
    a = MocapSource(vehicle_pose_fn(v), seed=4)
    b = MocapSource(vehicle_pose_fn(v), seed=4)
    sa = [a.sample() for _ in range(500)]
    sb = [b.sample() for _ in range(500)]
    err = np.array([s.position_ned_m - truth for s in sa])
    assert 0.1e-3 < err.std() < 1e-3
    assert np.abs(err.mean(axis=0)).max() < 1e-4
    assert np.array_equal(err, np.array([s.position_ned_m - truth for s in sb]))
    assert sa[0].yaw_rad == pytest.approx(0.3, abs=math.radians(0.3))


def test_rotor_thrust_lags_with_the_motor_time_constant(robot):
    v = MujocoVehicle(robot, StartPose.landing_gear(robot, on_ground=False, altitude_m=5.0))
    tau = robot.rotors.motor_time_constant_s
    v.set_motor_throttle(np.full(6, 0.5))
    n = round(tau / 0.005)
    for _ in range(n):
        v.step(0.005)
    frac = v.rotor_thrust_n() / (0.5 * robot.rotors.max_thrust_n)
    np.testing.assert_allclose(frac, 1 - math.exp(-1), atol=0.05)
    # read once per physics step: the same values until the next step, then the new ones
    before = v.rotor_thrust_n()
    assert v.rotor_thrust_n() is before and not before.flags.writeable
    v.step(0.005)
    assert np.all(v.rotor_thrust_n() > before)          # still spinning up


def test_full_throttle_lifts_the_robot_and_spin_makes_yaw(robot):
    # 6 x 42 N = 252 N against 102 N of weight: it climbs.
    v = MujocoVehicle(robot, StartPose.landing_gear(robot))
    z0 = v.pose_ned()[0][2]
    v.set_motor_throttle(np.full(6, 0.8))
    for _ in range(100):
        v.step(0.005)
    s = v.state()
    assert s.position_ned_m[2] < z0 - 0.2
    assert not any(s.feet_in_contact)
    # only the CCW-spinning (+1) rotors: their reaction turns the body clockwise (+yaw, NED)
    v2 = MujocoVehicle(robot, StartPose.landing_gear(robot, on_ground=False, altitude_m=5.0))
    ccw = np.array([0.5 if s == 1 else 0.0 for s in robot.rotors.spin])
    v2.set_motor_throttle(ccw)
    for _ in range(60):
        v2.step(0.005)
    assert v2.state().angular_velocity_frd_rad_s[2] > 0.05
    assert euler_frd(v2.state().quaternion_wxyz)[2] > 0.0


def test_imu_truth_in_free_fall_and_at_rest(robot):
    v = MujocoVehicle(robot, StartPose.landing_gear(robot, on_ground=False, altitude_m=5.0))
    for _ in range(20):                       # 0.1 s of free fall
        v.step(0.005)
    s = v.state()
    np.testing.assert_allclose(s.specific_force_frd_m_s2, 0.0, atol=0.05)   # accelerometer reads ~0
    assert s.velocity_ned_m_s[2] == pytest.approx(9.81 * 0.1, rel=0.02)     # falling = +down
    assert not any(s.feet_in_contact)
