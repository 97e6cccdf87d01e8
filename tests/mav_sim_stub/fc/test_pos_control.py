"""The position controller's kinematic target on its own: limits kept, arrival without passing
the destination, the stopping point reached without turning back."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mav_sim_stub.fc.pos_control import PosControl, sqrt_controller, stopping_distance

DT = 1.0 / 400.0
SPEED, CLIMB, DESCENT, ACCEL_XY, ACCEL_Z = 5.0, 1.5, 1.0, 2.0, 2.5


def _pc(pos=(0.0, 0.0, -3.0), vel=None):
    pc = PosControl(np.array(pos), SPEED, CLIMB, DESCENT, ACCEL_XY, ACCEL_Z)
    if vel is not None:
        pc.reset(np.array(pos), np.array(vel))
    return pc


def _run(pc, target, seconds):
    out = []
    for _ in range(int(round(seconds / DT))):
        p, v, a = pc.input_pos(target, DT)
        out.append(np.concatenate([p, v, a]))
    return np.array(out)


@pytest.mark.parametrize("distance_m", [0.3, 5.0, 20.0])
def test_a_step_arrives_within_its_limits_without_passing_the_destination(distance_m):
    tr = _run(_pc(), np.array([distance_m, 0.0, -3.0]), 20.0)
    north, speed, accel = tr[:, 0], tr[:, 3], tr[:, 6]
    assert north.max() - distance_m < 0.02 * max(1.0, distance_m / 5.0), north.max()
    assert abs(north[-1] - distance_m) < 1e-3
    assert speed.max() <= SPEED + 1e-6 and np.abs(accel).max() <= ACCEL_XY + 1e-6
    jerk = np.abs(np.diff(accel)) / DT
    assert jerk.max() <= 5.0 + 1e-6
    assert np.abs(tr[:, 1]).max() < 1e-9 and np.abs(tr[:, 2] + 3.0).max() < 1e-6   # straight line


def test_a_climb_keeps_the_vertical_limits():
    tr = _run(_pc(pos=(0.0, 0.0, 0.0)), np.array([0.0, 0.0, -3.0]), 10.0)
    down, vdown = tr[:, 2], tr[:, 5]
    assert down.min() > -3.0 - 0.02 and abs(down[-1] + 3.0) < 1e-3
    assert (-vdown).max() <= CLIMB + 1e-6


@pytest.mark.parametrize("speed_m_s", [0.3, 1.0, 3.6])
def test_from_speed_the_stopping_point_is_reached_without_turning_back(speed_m_s):
    pc = _pc(vel=(speed_m_s, 0.0, 0.0))
    stop = pc.stopping_point(np.array([0.0, 0.0, -3.0]), np.array([speed_m_s, 0.0, 0.0]))
    tr = _run(pc, stop, 15.0)
    assert np.all(np.diff(tr[:, 0]) >= -1e-9), "the target turned back"
    assert abs(tr[-1, 0] - stop[0]) < 1e-3


def test_braking_to_zero_velocity_stops_short_of_the_stopping_point_and_stays():
    pc = _pc(vel=(3.6, 0.0, 0.0))
    stop = pc.stopping_point(np.array([0.0, 0.0, -3.0]), np.array([3.6, 0.0, 0.0]))
    north = []
    for _ in range(int(10.0 / DT)):
        pc.input_vel_xy(0.0, 0.0, DT)
        north.append(pc.pos[0])
    north = np.array(north)
    assert np.all(np.diff(north) >= -1e-9)
    assert 0.5 * stop[0] < north[-1] <= stop[0] and abs(pc.vel[0]) < 1e-6


def test_stopping_distance_inverts_the_square_root_controller():
    for speed in (0.2, 1.0, 2.0, 3.6, 8.0):
        d = stopping_distance(speed, 1.0, ACCEL_XY)
        assert math.isclose(sqrt_controller(d, 1.0, ACCEL_XY, 0.0), speed, rel_tol=1e-9)
    assert sqrt_controller(0.01, 1.0, ACCEL_XY, DT) == pytest.approx(0.01)       # linear near zero
    assert sqrt_controller(10.0, 1.0, ACCEL_XY, 1.0) == pytest.approx(math.sqrt(2 * ACCEL_XY * (10.0 - 1.0)))
    assert sqrt_controller(1e-6, 1000.0, ACCEL_XY, DT) == pytest.approx(1e-6 / DT)  # never past it in one step


def test_limits_must_be_positive():
    with pytest.raises(ValueError, match="accel_xy_m_s2 must be positive"):
        PosControl(np.zeros(3), SPEED, CLIMB, DESCENT, 0.0, ACCEL_Z)
    with pytest.raises(ValueError, match="speed_xy_m_s must be positive"):
        PosControl(np.zeros(3), float("nan"), CLIMB, DESCENT, ACCEL_XY, ACCEL_Z)
