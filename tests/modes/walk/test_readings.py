"""The paper's readings the engine can run: eq. 6's canter segment and eq. 4's hip yaw."""

import math

import numpy as np
import pytest

from foundation.params import with_overrides
from modes.errors import GaitError, GaitReachError, GaitSpeedError
from modes.walk.engine import GaitEngine, WalkCommand
from modes.walk.equations import canter_segment_start_m, trot_body_lift_m


def params(gait_params, theta_deg=30.0, ground_segment="centred", eq4_yaw="literal"):
    gp = gait_params
    return with_overrides(gp, common=with_overrides(gp.common, theta1_init_rad=math.radians(theta_deg)),
                          canter=with_overrides(gp.canter, ground_segment=ground_segment),
                          trot=with_overrides(gp.trot, eq4_yaw=eq4_yaw),
                          gallop=with_overrides(gp.gallop, eq4_yaw=eq4_yaw))


def run(eng, cmd):
    eng.command(cmd)
    outs = []
    for _ in range(20000):
        o = eng.tick()
        outs.append(o)
        if o.state == "standing":
            return outs
    raise AssertionError("never stood again")


# ---- eq. 6: the paper's canter segment ---------------------------------------------------------

@pytest.fixture
def paper_canter(robot, gait_params):
    return GaitEngine(robot, params(gait_params, ground_segment="paper"))


def test_paper_canter_stance_runs_along_the_leg_from_the_stretched_leg_to_under_the_hip(paper_canter):
    eng, kin = paper_canter, paper_canter.kin
    x0 = canter_segment_start_m(math.radians(30.0), kin.femur_m, kin.tibia_m)
    outs = run(eng, WalkCommand("canter", 0.0, 0.7))       # two whole steps between the legs
    walk = [o for o in outs if o.state == "walking" and o.cycle == 0]
    leg = kin.body_to_leg(np.array([o.feet_body_m for o in walk]))
    rho = np.hypot(leg[..., 0], leg[..., 1]) - kin.hip_offset_m      # along the leg from the pitch axis
    for i in range(4):
        down = np.array([o.contacts[i] for o in walk])
        assert np.abs(leg[down, i, 1]).max() < 1e-9                   # on the leg's own axis: no hip yaw
        assert rho[down, i].max() == pytest.approx(x0, abs=1e-9)      # from the fully stretched leg
        assert rho[down, i].min() == pytest.approx(0.0, abs=1e-9)     # to under the hip-pitch axis
        assert np.hypot(rho[down, i], leg[down, i, 2]).max() == pytest.approx(kin.femur_m + kin.tibia_m, abs=1e-9)


def test_paper_canter_whole_step_is_the_segment_and_the_walk_is_exact(paper_canter):
    eng, kin = paper_canter, paper_canter.kin
    x0 = canter_segment_start_m(math.radians(30.0), kin.femur_m, kin.tibia_m)
    s = eng.prepare(WalkCommand("canter", 0.0, 1.0)).summary
    # walking between the legs (45 deg to both axes) each axis' share of the step is x0
    assert s["step_m"] == pytest.approx(x0 / math.cos(math.radians(45.0)))
    assert s["full_steps"] == 2 and s["partial_step_m"] == pytest.approx(1.0 - 2 * s["step_m"])
    outs = run(eng, WalkCommand("canter", 0.0, 1.0))
    assert np.allclose(outs[-1].body_displacement_m, (1.0, 0.0), atol=1e-9)
    # the body at rest where every stance begins and ends (phase 0 and 0.5)
    walk = [o for o in outs if o.state == "walking"]
    disp = np.array([o.body_displacement_m for o in walk])
    speed = np.linalg.norm(np.diff(disp, axis=0), axis=1) / eng.dt_s
    ends = [k for k, o in enumerate(walk[1:]) if o.phase in (0.0, 0.5)]
    assert speed.max() > 0.3 and max(speed[k] for k in ends) < 0.01 * speed.max()


def test_paper_canter_refuses_a_step_longer_than_its_segment(paper_canter):
    with pytest.raises(GaitError, match="exceeds the paper's canter segment"):
        paper_canter.prepare(WalkCommand("canter", 0.0, 1.0, step_length_m=0.40))
    s = paper_canter.prepare(WalkCommand("canter", 0.0, 1.0, step_length_m=0.21)).summary
    assert s["step_m"] == pytest.approx(0.21) and s["full_steps"] == 4


def test_paper_canter_has_no_reach_left_for_corrections(paper_canter):
    eng = paper_canter
    s = eng.command(WalkCommand("canter", 0.0, 1.0))
    assert s["correction_bounds"] == (0.0, 0.0)
    while eng.tick().state != "walking":
        pass
    assert eng.max_lateral_m == 0.0 and eng.max_heading_rad == 0.0
    with pytest.raises(GaitReachError, match="correction .*beyond the stretched leg"):
        eng.correct(lateral_m=0.01)
    eng.correct(0.0, 0.0)                   # no correction at all is taken
    while eng.tick().state != "standing":   # and the walk finishes, nothing halted
        pass


def test_paper_canter_at_25_deg_is_refused_walking_forward_at_full_speed(robot, gait_params):
    """At the params' standing angle (25 deg) eq. 6's segment is longer still; in the default
    1.6 s cycle the spiral swing would need more knee speed than the servo margin allows."""
    eng = GaitEngine(robot, params(gait_params, theta_deg=25.0, ground_segment="paper"))
    with pytest.raises(GaitSpeedError, match="knee"):
        eng.prepare(WalkCommand("canter", 0.0, 1.0))
    eng.prepare(WalkCommand("canter", 0.0, 1.0, speed_fraction=0.8))      # slower: it walks


def test_centred_canter_takes_the_full_correction_limits(robot, gait_params):
    eng = GaitEngine(robot, params(gait_params))
    assert eng.prepare(WalkCommand("canter", 0.0, 1.0)).summary["correction_bounds"] == (0.03, math.radians(3.0))


# ---- eq. 4: which hip yaw ----------------------------------------------------------------------

def _sweep(eng, direction_deg=45.0):
    """One trot cycle's sweep (phase >= 0.5) walking along a leg axis: the body's height (from
    a support foot) and the support legs' hip yaw, tick by tick."""
    outs = run(eng, WalkCommand("trot", math.radians(direction_deg), 0.42))
    sweep = [o for o in outs if o.state == "walking" and o.cycle == 0 and o.phase >= 0.5]
    support = np.flatnonzero(sweep[len(sweep) // 2].contacts)     # mid-sweep: only the support pair is down
    assert len(support) == 2
    z = np.array([o.feet_body_m[support[0], 2] for o in sweep])
    yaw = np.array([o.joints_rad[support, 0] for o in sweep])
    return sweep, z - eng.standing_feet()[support[0], 2], yaw


def test_literal_reading_raises_the_body_mid_sweep(robot, gait_params):
    eng = GaitEngine(robot, params(gait_params, eq4_yaw="literal"))
    sweep, lift, _ = _sweep(eng)
    plan = eng.prepare(WalkCommand("trot", math.radians(45.0), 0.42)).plan
    peak = trot_body_lift_m(plan.lift.theta_max_rad, math.radians(30.0), eng.kin.femur_m)
    assert peak > 0.005
    assert lift[0] == pytest.approx(0.0, abs=1e-12)
    assert lift.max() == pytest.approx(peak, rel=1e-3)                  # the feet go down: the body up
    assert abs(sweep[int(np.argmax(lift))].phase - 0.75) < 0.01


def test_support_leg_reading_follows_the_support_yaw_and_lowers_the_body_mid_sweep(robot, gait_params):
    eng = GaitEngine(robot, params(gait_params, eq4_yaw="support_leg"))
    sweep, lift, yaw = _sweep(eng)
    plan = eng.prepare(WalkCommand("trot", math.radians(45.0), 0.42)).plan
    theta_max = plan.lift.theta_max_rad
    # walking along a leg axis the support legs' hip yaw is exactly the reading's theta0
    model = np.array([plan.lift.support_yaw_rad(o.phase) for o in sweep])
    assert np.allclose(np.abs(yaw), np.abs(model)[:, None], atol=1e-9)
    assert np.abs(model).max() == pytest.approx(theta_max, rel=1e-2) and np.abs(model).min() < 1e-3
    # the body at its standing height at the sweep's ends, lowest by L(theta_max) mid-sweep
    peak = trot_body_lift_m(theta_max, math.radians(30.0), eng.kin.femur_m)
    assert lift[0] == pytest.approx(0.0, abs=1e-6)
    assert lift.min() == pytest.approx(-peak, rel=1e-3)
    assert abs(sweep[int(np.argmin(lift))].phase - 0.75) < 0.01


@pytest.mark.parametrize("eq4_yaw", ["literal", "support_leg"])
@pytest.mark.parametrize("gait", ["trot", "gallop"])
def test_both_readings_walk_inside_limits_and_speeds(robot, gait_params, gait, eq4_yaw):
    eng = GaitEngine(robot, params(gait_params, eq4_yaw=eq4_yaw))
    outs = run(eng, WalkCommand(gait, math.radians(20.0), 1.0))
    q = np.array([o.joints_rad for o in outs])
    for qq in q:
        eng.kin.check_limits(qq)
    assert np.all(np.abs(np.diff(q, axis=0)) / eng.dt_s <= eng.max_speed_rad_s[None] + 1e-9)
    assert np.allclose(outs[-1].body_displacement_m, [math.cos(math.radians(20.0)), math.sin(math.radians(20.0))])
