"""The landing gear on its own: the pre-shape is a pose of its own, each leg's touchdown comes
from its measured joints, a touching leg stops extending while the others reach on, the body
is levelled, ground out of reach is reported.

The "servos" here are kinematic: each measured foot follows its goal with a first-order lag
(SERVO_LAG_S, as a position-controlled servo does) and is held no lower (body frame, z down) than
the ground under it, which rises toward the body as the robot descends.
"""

import math

import numpy as np
import pytest

from foundation.grasp_params import load_landing
from foundation.params import load_gait
from modes.landing.gear import SERVO_SAG_RAD, LandingGear, tilt_of
from modes.walk.engine import GaitEngine

DT = 0.005
JOINT_STALL_NM = (8.4, 8.4, 6.0)     # MX-106 hips, MX-64 knee
DESCENT_M_S = 0.3
SERVO_LAG_S = 0.04


@pytest.fixture(scope="module")
def engine(robot):
    return GaitEngine(robot, load_gait())


def gear_for(engine, **over):
    p = load_landing()
    if over:
        from dataclasses import replace
        p = replace(p, **over)
    q = engine.standing_joints()
    return LandingGear(engine.kin, p, DT, engine.max_speed_rad_s, q, q, joint_stall_nm=JOINT_STALL_NM), p


class Servos:
    """The measured feet: lagging their goals, stopped by the ground."""

    def __init__(self, kin, q):
        self.kin, self.feet = kin, kin.fk(q)

    def read(self, goals, ground_z):
        self.feet += (self.kin.fk(goals) - self.feet) * min(1.0, DT / SERVO_LAG_S)
        self.feet[:, 2] = np.minimum(self.feet[:, 2], ground_z)
        return self.kin.ik(self.feet, check_limits=False)


def fly_down(gear, kin, ground_m, attitude=(0.0, 0.0), max_s=6.0, gap_m=0.04, fc_lands_on_first_touch=False):
    """Run until done (or max_s). ground_m (4,): the ground's profile under the feet (body
    frame z, relative); once the gear descends, the ground comes up toward the feet at
    DESCENT_M_S, its highest point from gap_m below the landing pose's lowest foot, until the gear stops
    descending (the body rests on its legs). Returns the goals at each tick and the tick each
    leg first counted as touched."""
    profile = np.asarray(ground_m, dtype=float)
    start = kin.fk(gear.landing_q)[:, 2].max() + gap_m - profile.min()
    offset, history, first_touch, t = 1.0, [], [None] * 4, 0.0
    servos = Servos(kin, gear.goals)
    landed = False
    while not gear.done and t < max_s:
        resting = any("has retracted" in text for _, text in gear.reports)   # on legs at their limit
        if gear.phase == "descend" and not resting and not landed:
            offset = min(offset, start) - DESCENT_M_S * DT
        meas = servos.read(gear.goals, profile + offset)
        goals = gear.tick(t, meas, attitude)
        history.append(goals.copy())
        if fc_lands_on_first_touch and gear.touched.any() and not landed:
            gear.touchdown(t, meas)         # the FC's land detector, on the first legs down:
            landed = True                   # the body rests there
        for i in range(4):
            if gear.touched[i] and first_touch[i] is None:
                first_touch[i] = len(history)
        t += DT
    return np.array(history), first_touch


def test_the_pre_shape_is_a_pose_of_its_own_each_foot_dropped_by_its_params(engine):
    gear, p = gear_for(engine, foot_drop_m=(0.02, 0.03, 0.02, 0.04))
    kin = engine.kin
    stance = kin.fk(engine.standing_joints())
    t = 0.0
    while gear.phase == "preshape":
        gear.tick(t, None, None)
        t += DT
    assert t == pytest.approx(p.preshape_s, abs=2 * DT)
    feet = kin.fk(gear.goals)
    assert np.allclose(feet[:, 2] - stance[:, 2], [0.02, 0.03, 0.02, 0.04], atol=1e-6)
    assert np.allclose(feet[:, :2], stance[:, :2], atol=1e-6)
    assert np.max(np.abs(gear.goals - engine.standing_joints())) > math.radians(2)


def test_flat_ground_touches_all_four_levels_and_ends_on_the_stance(engine):
    gear, _ = gear_for(engine)
    hist, touch = fly_down(gear, engine.kin, [0.0] * 4)
    assert gear.done and gear.result.flat and gear.result.level and all(gear.result.touched)
    assert np.allclose(gear.goals, engine.standing_joints(), atol=1e-9)
    assert gear.result.text.startswith("landed: level on flat ground")
    assert any("legs pre-shaped" in text for _, text in gear.reports)


def test_on_a_step_the_high_legs_touch_first_and_yield_as_the_body_comes_down_onto_the_low_ones(engine):
    kin = engine.kin
    gear, p = gear_for(engine)
    # legs 1 and 4 (right_front, left_front) over a step 5 cm higher than under legs 2 and 3
    hist, touch = fly_down(gear, kin, [0.0, 0.05, 0.05, 0.0])
    assert touch[0] is not None and touch[3] is not None and touch[1] is not None and touch[2] is not None
    assert max(touch[0], touch[3]) < min(touch[1], touch[2])
    feet = np.array([kin.fk(q)[:, 2] for q in hist])
    k = max(touch[0], touch[3])
    landing_z = kin.fk(gear.landing_q)[:, 2]
    # the body came down onto the hind legs within reach_after_s: they did not reach on
    assert (min(touch[1], touch[2]) - k) * DT < p.reach_after_s
    assert feet[k:touch[1], 1].max() <= landing_z[1] + 1e-6 and feet[k:touch[2], 2].max() <= landing_z[2] + 1e-6
    # ... while the front legs' goals stopped extending (they rode up with the ground)
    assert feet[k:touch[1], 0].max() <= feet[k - 1, 0] + p.press_m + 1e-3
    assert gear.done and not gear.result.flat
    assert "levelled on uneven ground" in gear.result.text and gear.hold_joints is not None
    held = kin.fk(gear.hold_joints)[:, 2]
    assert held[1] - held[0] == pytest.approx(0.05, abs=0.01)     # the step, taken by the legs


def test_ground_beyond_a_legs_reach_is_reported_never_pretended(engine):
    gear, _ = gear_for(engine)
    # leg 2 over a hole 20 cm deep: it cannot reach the bottom; the other three stand around
    # the body's centre, so the body rests on them
    fly_down(gear, engine.kin, [0.0, 0.2, 0.0, 0.0], max_s=3.0)
    gear.touchdown(10.0, None)          # the FC says landed
    t = 10.0
    while not gear.done and t < 16.0:
        gear.tick(t, gear.goals, (0.0, 0.0))
        t += DT
    texts = [text for _, text in gear.reports]
    assert gear.done and gear.result.touched == (True, False, True, True)
    assert any("leg 2 (right_hind) found no ground" in x for x in texts)


def test_feet_that_cannot_hold_the_body_up_alone_mean_it_rests_on_the_others_too():
    from modes.landing.gear import _surrounds

    square = np.array([[0.28, 0.28], [-0.28, 0.28], [-0.28, -0.28], [0.28, -0.28]])
    assert _surrounds(square) and _surrounds(square[[0, 1, 3]])
    assert not _surrounds(square[[0, 1]])             # one side only: it tips onto the others
    assert not _surrounds(square[[0, 1]] + [0.0, 0.0]) and not _surrounds(square[:1])


def test_a_tilted_body_is_levelled_within_the_legs_reach_and_the_rest_is_said(engine):
    gear, _ = gear_for(engine)
    # the FC reports 8 deg of pitch that the levelling cannot change (it is not simulated here):
    # the gear tries its passes and ends NOT level, saying so
    fly_down(gear, engine.kin, [0.0] * 4, attitude=(0.0, math.radians(8.0)), max_s=20.0)
    assert gear.done and not gear.result.level
    assert gear.result.tilt_rad == pytest.approx(math.radians(8.0))
    assert "NOT level" in gear.result.text


def test_tilt_of_combines_roll_and_pitch():
    assert tilt_of(0.0, 0.0) == 0.0
    assert tilt_of(math.radians(3), 0.0) == pytest.approx(math.radians(3))
    assert tilt_of(math.radians(3), math.radians(4)) == pytest.approx(math.radians(5), abs=math.radians(0.02))


def test_when_the_fc_says_landed_on_the_first_legs_down_the_others_count_as_standing(engine):
    gear, p = gear_for(engine)
    # ground sloping across the body, the left feet's 4 cm lower than the right feet's; the FC
    # says landed on the right legs; these kinematic servos do not let the body tip, so the
    # left legs hang in the air: taken as standing, the levelled pose keeps them where they are
    fly_down(gear, engine.kin, [0.0, 0.0, 0.04, 0.04], fc_lands_on_first_touch=True, max_s=10.0)
    assert gear.done and all(gear.result.touched)
    assert not gear._at_reach.any()                 # none reached on after the FC said landed
    texts = [text for _, text in gear.reports]
    assert not any("found no ground" in x for x in texts)


def _compliant_reading(kin, goals, loads_n):
    """Measured joints for feet pushed up by ``loads_n`` (N each): each servo sags by its torque
    over its stiffness (the stall torque at SERVO_SAG_RAD), J^T f = tau."""
    q = np.asarray(goals, dtype=float)
    f0 = kin.fk(q)
    meas = q.copy()
    for i in range(4):
        jac = np.zeros((3, 3))
        for j in range(3):
            dq = q.copy()
            dq[i, j] += 1e-6
            jac[:, j] = (kin.fk(dq)[i] - f0[i]) / 1e-6
        tau = jac.T @ np.array([0.0, 0.0, -loads_n[i]])
        meas[i] += tau * SERVO_SAG_RAD / np.asarray(JOINT_STALL_NM)
    return meas


def test_a_feet_load_is_judged_from_its_hip_pitch_and_knee_servos(engine):
    gear, _ = gear_for(engine)
    q = engine.standing_joints()
    meas = _compliant_reading(engine.kin, q, [25.0, 10.0, 40.0, 0.0])
    assert gear.foot_loads_n(meas, q) == pytest.approx([25.0, 10.0, 40.0, 0.0], abs=0.5)
    # a stretched leg (its foot 6 cm below stance) still shows its load, mostly at the hip pitch
    feet = engine.kin.fk(q)
    feet[:, 2] += 0.06
    q2 = engine.kin.ik(feet)
    # (within 1.5 N: its sag is larger, so its Jacobian at the measured joints is not the goal's)
    assert gear.foot_loads_n(_compliant_reading(engine.kin, q2, [25.0] * 4), q2) == pytest.approx([25.0] * 4, abs=1.5)


def test_a_body_on_a_diagonal_pair_is_twisted_until_all_four_feet_carry(engine):
    kin = engine.kin
    gear, p = gear_for(engine)
    fly_down(gear, kin, [0.0, 0.05, 0.05, 0.0])          # levelled on the step
    assert gear.done
    # the same end, the body resting on legs 1 and 3: their feet 3 mm too low (a twist of the
    # ground the levelling does not see); 4 mm of twist moves the whole weight (100 N)
    gear.phase, gear._since, gear._reads, gear._round, gear._twist = "balance", 0.0, [], 0, 0.0
    gear._last_share, gear._history = None, []
    gear._end_text = ("landed: levelled", True, 0.0)
    start = kin.fk(gear.goals)[:, 2].copy()
    t = 0.0
    while not gear.done and t < 20.0:
        twist = (kin.fk(gear.goals)[:, 2] - start) @ np.array([1.0, -1.0, 1.0, -1.0]) / 4
        f = 25.0 + 12.5e3 * (0.003 + twist) * np.array([1.0, -1.0, 1.0, -1.0])
        f = np.clip(f, 0.0, None) * 100.0 / np.clip(f, 0.0, None).sum()
        gear.tick(t, _compliant_reading(kin, gear.goals, f), (0.0, 0.0))
        t += DT
    assert gear.done and "every foot carries weight" in gear.result.text, gear.result.text
    twist = (kin.fk(gear.goals)[:, 2] - start) @ np.array([1.0, -1.0, 1.0, -1.0]) / 4
    assert twist == pytest.approx(-0.003, abs=0.0006)       # legs 1 and 3 drew up 3 mm, 2 and 4 reached down


def test_a_landing_that_cannot_finish_says_where_it_is_stuck_and_holds_the_legs(engine):
    """The bus stops answering as the FC says landed: without fresh joints the gear can judge
    no leg; it must not wait forever in silence."""
    from modes.landing.gear import FINISH_WITHIN_S

    gear, _ = gear_for(engine)
    t = 0.0
    while gear.phase != "descend":
        gear.tick(t, engine.standing_joints(), (0.0, 0.0))
        t += DT
    gear.touchdown(t, None)
    t_landed = t
    while not gear.done and t < t_landed + FINISH_WITHIN_S + 1.0:
        gear.tick(t, None, (0.0, 0.0))
        t += DT
    assert gear.done and t - t_landed == pytest.approx(FINISH_WITHIN_S, abs=2 * DT)
    assert "did not finish within 40 s of touchdown (stuck in descend" in gear.result.text
    assert gear.reports[-1] == (4, gear.result.text)
    np.testing.assert_allclose(gear.hold_joints, gear.goals)
