"""Leg odometry against the real kinematics and the real gait engine.

The engine's stance feet are exactly world-fixed, so integrating the odometry of its planned
joints must reproduce its planned body displacement; joint noise and a hip-yaw calibration
bias then make the error grow the way the geometry says.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.odometry import LegOdometry, OdometryError, fit_stance_motion, level_rotation
from foundation.estimator_params import load_estimator
from foundation.params import load_gait, load_robot
from modes.walk.engine import GaitEngine, TurnCommand, WalkCommand
from modes.walk.kinematics import LegKinematics

DT_S = 0.005


@functools.cache
def _setup():
    robot, gait = load_robot(), load_gait()
    return robot, gait, LegKinematics.from_params(robot), load_estimator().odometry


@functools.cache
def _plan(cmd):
    """Joints (K, 4, 3), contacts (K, 4), planned displacement (K, 2) and yaw (K,) per tick."""
    robot, gait, _, _ = _setup()
    eng = GaitEngine(robot, gait)
    eng.command(cmd)
    outs = [eng.tick()]
    while outs[-1].state != "standing":
        outs.append(eng.tick())
    return (np.array([o.joints_rad for o in outs]), np.array([o.contacts for o in outs]),
            np.array([o.body_displacement_m for o in outs]), np.array([o.body_yaw_rad for o in outs]))


def _compose(pose, inc):
    x, y, psi = pose
    c, s = math.cos(psi), math.sin(psi)
    return (x + c * inc.dx_m - s * inc.dy_m, y + s * inc.dx_m + c * inc.dy_m, psi + inc.dyaw_rad)


def _integrate(q, contacts, noise, interval_s):
    """Integrate LegOdometry over the samples: the ticks at which increments ended, the
    integrated pose (n, 3) at those ticks, and the odometry counters."""
    kin = _setup()[2]
    odo = LegOdometry(kin, dataclasses.replace(noise, interval_s=interval_s))
    pose = (0.0, 0.0, 0.0)
    ticks, track = [0], [pose]
    for k in range(len(q)):
        for inc in odo.update(k * DT_S, q[k], contacts[k]):
            pose = _compose(pose, inc)
            ticks.append(round(inc.t1_s / DT_S))
            track.append(pose)
    return np.array(ticks), np.array(track), odo.counters


COMMANDS = [WalkCommand(g, d, 0.42) for g in ("trot", "canter", "gallop")
            for d in (0.0, math.radians(50.0), -2.0)] + [TurnCommand(math.radians(40.0))]


@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: f"{getattr(c, 'gait', 'turn')}")
def test_tick_by_tick_fit_reproduces_the_planned_body_motion(cmd):
    _, _, kin, noise = _setup()
    q, contacts, disp, yaw = _plan(cmd)
    feet = kin.fk(q)
    pose = (0.0, 0.0, 0.0)
    worst_m = worst_rad = 0.0
    for k in range(1, len(q)):
        inc = fit_stance_motion(feet[k - 1], feet[k], contacts[k - 1] & contacts[k], noise)
        assert inc is not None, f"tick {k}: the engine always keeps two feet down"
        pose = _compose(pose, inc)
        worst_m = max(worst_m, math.hypot(pose[0] - disp[k, 0], pose[1] - disp[k, 1]))
        worst_rad = max(worst_rad, abs(pose[2] - yaw[k]))
    assert worst_m < 1e-3
    assert worst_rad < 1e-5
    # and the plan really moved (the comparison is not trivially 0 = 0)
    assert np.linalg.norm(disp[-1]) + abs(yaw[-1]) > 0.4


@pytest.mark.parametrize("gait", ["trot", "canter", "gallop"])
def test_windowed_odometry_matches_the_plan_and_emits_at_the_interval(gait):
    noise = _setup()[3]
    q, contacts, disp, _ = _plan(WalkCommand(gait, 0.3, 0.42))
    ticks, track, counts = _integrate(q, contacts, noise, interval_s=0.02)
    assert np.max(np.hypot(*(track[:, :2] - disp[ticks]).T)) < 1e-3
    assert ticks[-1] >= len(q) - 4
    duration_s = (len(q) - 1) * DT_S
    assert counts.increments == pytest.approx(duration_s / 0.02, rel=0.05)
    assert counts.invalid_samples == 0 and counts.slipped_feet == 0


def test_hip_yaw_bias_gives_the_sideways_drift_of_the_paper():
    """A common hip-yaw calibration error b turns every foot's track about its hip: the body
    seems to walk at an angle b off its true direction, so the error is sideways, D sin(b)."""
    noise = _setup()[3]
    for dist_m in (0.42, 0.84):
        q, contacts, disp, _ = _plan(WalkCommand("trot", 0.0, dist_m))
        for bias_deg in (0.5, 1.0):
            qb = q.copy()
            qb[:, :, 0] += math.radians(bias_deg)
            _, track, _ = _integrate(qb, contacts, noise, 0.02)
            err = track[-1, :2] - disp[-1]
            expected = dist_m * math.sin(math.radians(bias_deg))
            assert abs(err[1]) == pytest.approx(expected, rel=0.02)
            assert abs(err[0]) < 0.05 * abs(err[1])


def test_joint_noise_error_grows_linearly_and_stays_small():
    """White joint noise: the foot noise of one stance phase telescopes, so the error after
    0.42 m is a few foot sigmas, and it scales with the joint noise."""
    noise = _setup()[3]
    q, contacts, disp, _ = _plan(WalkCommand("trot", 0.0, 0.42))
    rng = np.random.default_rng(7)
    rms = {}
    for sigma_deg in (0.05, 0.1):
        errs = []
        for _ in range(5):
            qn = q + rng.normal(0.0, math.radians(sigma_deg), q.shape)
            _, track, _ = _integrate(qn, contacts, noise, 0.02)
            errs.append(math.hypot(*(track[-1, :2] - disp[-1])))
        rms[sigma_deg] = math.sqrt(np.mean(np.square(errs)))
    assert 1.4 < rms[0.1] / rms[0.05] < 2.8
    assert 2e-4 < rms[0.1] < 5e-3


# ---- the fit on synthetic feet ------------------------------------------------------------------

def _feet_square():
    return np.array([[0.4, 0.0, 0.4], [0.0, 0.4, 0.4], [-0.4, 0.0, 0.4], [0.0, -0.4, 0.4]])


def _moved(feet, dx, dy, dyaw):
    """Feet of ``feet`` (old body frame) seen from a body moved by (dx, dy, dyaw)."""
    c, s = math.cos(dyaw), math.sin(dyaw)
    R = np.array([[c, -s], [s, c]])
    out = feet.copy()
    out[:, :2] = (feet[:, :2] - [dx, dy]) @ R       # R^T (p - d), row-wise
    return out


def test_fit_recovers_a_known_motion_and_its_covariance_is_consistent():
    noise = dataclasses.replace(_setup()[3], xy_sigma_m_per_rt_m=0.0, yaw_sigma_rad_per_rt_m=0.0,
                                slip_gate_sigma=100.0)
    rng = np.random.default_rng(3)
    f0 = _feet_square()
    truth = np.array([0.012, -0.007, math.radians(1.5)])
    f1 = _moved(f0, *truth)
    exact = fit_stance_motion(f0, f1, np.ones(4, bool), noise)
    assert np.allclose([exact.dx_m, exact.dy_m, exact.dyaw_rad], truth, atol=1e-12)
    nees = []
    for _ in range(400):
        a = f0 + rng.normal(0.0, noise.foot_sigma_m, f0.shape)
        b = f1 + rng.normal(0.0, noise.foot_sigma_m, f1.shape)
        inc = fit_stance_motion(a, b, np.ones(4, bool), noise)
        e = np.array([inc.dx_m, inc.dy_m, inc.dyaw_rad]) - truth
        nees.append(e @ np.linalg.solve(inc.covariance, e))
    # the covariance is the least-squares one, raised to the residual when that is larger:
    # consistent or a little conservative, never optimistic
    assert 2.0 < np.mean(nees) < 3.3


def test_covariance_grows_with_the_residual_and_the_distance():
    noise = dataclasses.replace(_setup()[3], slip_gate_sigma=100.0)
    f0 = _feet_square()
    f1 = _moved(f0, 0.01, 0.0, 0.0)
    feet_only = dataclasses.replace(noise, xy_sigma_m_per_rt_m=0.0, yaw_sigma_rad_per_rt_m=0.0)
    bent = f1.copy()
    bent[0, 1] += 0.01                # the feet disagree by 1 cm
    tidy = fit_stance_motion(f0, f1, np.ones(4, bool), feet_only)
    messy = fit_stance_motion(f0, bent, np.ones(4, bool), feet_only)
    assert messy.residual_rms_m > 3e-3 > tidy.residual_rms_m
    assert np.trace(messy.covariance) > 2.0 * np.trace(tidy.covariance)
    clean = fit_stance_motion(f0, f1, np.ones(4, bool), noise)
    far = fit_stance_motion(f0, _moved(f0, 0.1, 0.0, 0.0), np.ones(4, bool), noise)
    # the distance term: a random walk, variance linear in the distance (0.1 m vs 0.01 m)
    grown = far.covariance[0, 0] - clean.covariance[0, 0]
    assert grown == pytest.approx(noise.xy_sigma_m_per_rt_m ** 2 * (0.1 - 0.01), rel=0.01)


def test_a_slipping_foot_is_dropped_when_three_others_agree():
    noise = _setup()[3]
    f0 = _feet_square()
    f1 = _moved(f0, 0.01, 0.004, 0.01)
    f1[2, :2] += [0.02, -0.01]        # leg 2 slides 2 cm
    inc = fit_stance_motion(f0, f1, np.ones(4, bool), noise)
    assert inc.slipped_feet == (2,)
    assert inc.stance == (True, True, False, True)
    assert np.allclose([inc.dx_m, inc.dy_m, inc.dyaw_rad], [0.01, 0.004, 0.01], atol=1e-9)
    # with only two feet there is nothing to vote with: no foot is dropped
    two = fit_stance_motion(f0, f1, np.array([True, False, True, False]), noise)
    assert two.slipped_feet == ()


def test_too_few_or_too_close_feet_give_no_measurement():
    noise = _setup()[3]
    f0 = _feet_square()
    f1 = _moved(f0, 0.01, 0.0, 0.0)
    assert fit_stance_motion(f0, f1, np.array([True, False, False, False]), noise) is None
    assert fit_stance_motion(f0, f1, np.zeros(4, bool), noise) is None
    huddle = np.repeat(f0[:1], 4, axis=0)
    assert fit_stance_motion(huddle, huddle, np.ones(4, bool), noise) is None
    three = dataclasses.replace(noise, min_stance_feet=3)
    assert fit_stance_motion(f0, f1, np.array([True, False, True, False]), three) is None


def test_bad_input_raises_a_typed_error():
    noise = _setup()[3]
    f0 = _feet_square()
    bad = f0.copy()
    bad[1, 0] = math.nan
    with pytest.raises(OdometryError, match="non-finite"):
        fit_stance_motion(f0, bad, np.ones(4, bool), noise)
    with pytest.raises(OdometryError, match="shape"):
        fit_stance_motion(f0, f0[:3], np.ones(4, bool), noise)
    with pytest.raises(OdometryError, match="booleans"):
        fit_stance_motion(f0, f0, np.ones(4), noise)


def test_leg_odometry_rejects_and_counts_bad_samples_and_restarts_its_window():
    _, _, kin, noise = _setup()
    odo = LegOdometry(kin, dataclasses.replace(noise, interval_s=0.0))
    q, contacts, _, _ = _plan(WalkCommand("trot", 0.0, 0.42))
    k0 = len(q) // 2
    assert odo.update(0.0, q[k0], contacts[k0]) == []
    assert len(odo.update(DT_S, q[k0 + 1], contacts[k0 + 1])) == 1
    nan = q[k0 + 2].copy()
    nan[3, 1] = math.nan
    assert odo.update(2 * DT_S, nan, contacts[k0 + 2]) == []
    assert odo.counters.invalid_samples == 1
    assert odo.update(3 * DT_S, q[k0 + 3], contacts[k0 + 3]) == []      # window restarted
    assert odo.update(3 * DT_S, q[k0 + 4], contacts[k0 + 4]) == []      # time did not advance
    assert odo.counters.invalid_samples == 2
    assert odo.counters.samples == 5 and odo.counters.increments == 1
    with pytest.raises(OdometryError, match="legs_rad"):
        odo.update(1.0, q[0][:3], contacts[0])
    with pytest.raises(OdometryError, match="contacts"):
        odo.update(1.0, q[0], contacts[0].astype(int))


def test_leg_odometry_cuts_a_window_when_the_stance_set_changes():
    """Feet that lift inside a window are never used: the window closes before the change."""
    _, _, kin, noise = _setup()
    q0 = kin.standing_joints(math.radians(25.0))
    odo = LegOdometry(kin, dataclasses.replace(noise, interval_s=1.0))
    diag_a = np.array([True, False, True, False])
    diag_b = np.array([False, True, False, True])
    assert odo.update(0.0, q0, diag_a) == []
    assert odo.update(0.1, q0, diag_a) == []                 # window still open (1 s)
    out = odo.update(0.2, q0, diag_b)                         # no common foot: cut at 0.1 s
    assert len(out) == 1 and (out[0].t0_s, out[0].t1_s) == (0.0, 0.1)
    assert out[0].stance == (True, False, True, False)
    assert out[0].dx_m == pytest.approx(0.0, abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(dx=st.floats(-0.05, 0.05), dy=st.floats(-0.05, 0.05), dyaw=st.floats(-0.3, 0.3),
       legs=st.lists(st.booleans(), min_size=4, max_size=4).filter(lambda v: sum(v) >= 2))
def test_any_rigid_motion_of_any_stance_set_is_recovered_exactly(dx, dy, dyaw, legs):
    noise = _setup()[3]
    f0 = _feet_square()
    inc = fit_stance_motion(f0, _moved(f0, dx, dy, dyaw), np.array(legs), noise)
    assert np.allclose([inc.dx_m, inc.dy_m, inc.dyaw_rad], [dx, dy, dyaw], atol=1e-12)
    assert inc.slipped_feet == () and inc.stance == tuple(legs)
    assert np.all(np.linalg.eigvalsh(inc.covariance) > 0.0)


def test_levelling_by_roll_and_pitch_removes_the_rocking_of_the_body():
    """The body pitches 2 degrees and rolls 1 over its fixed feet without moving: in the body
    frame the feet slide about 1.4 cm, in the level frame they do not move."""
    _, _, kin, noise = _setup()
    level_feet = kin.fk(kin.standing_joints(math.radians(25.0)))
    tilts = [(0.0, 0.0), (math.radians(1.0), math.radians(2.0))]
    joints = [kin.ik(level_feet @ level_rotation(r, p)) for r, p in tilts]   # R^T, row-wise
    stance = np.ones(4, bool)
    plain = LegOdometry(kin, dataclasses.replace(noise, interval_s=0.0))
    level = LegOdometry(kin, dataclasses.replace(noise, interval_s=0.0))
    for k, ((r, p), q) in enumerate(zip(tilts, joints, strict=True)):
        moved = plain.update(k * DT_S, q, stance)
        still = level.update(k * DT_S, q, stance, roll_rad=r, pitch_rad=p)
    assert math.hypot(moved[0].dx_m, moved[0].dy_m) > 0.01
    assert math.hypot(still[0].dx_m, still[0].dy_m) < 1e-9
    assert abs(still[0].dyaw_rad) < 1e-9
    R = level_rotation(0.3, -0.2)
    assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
