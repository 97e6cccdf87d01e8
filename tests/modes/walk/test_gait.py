"""The gait engine: no-slip stance, limits, speeds, whole and partial steps, transitions, commands."""

import math

import numpy as np
import pytest

from foundation.params import with_overrides
from modes.walk.engine import (
    GaitAssistError,
    GaitBusyError,
    GaitEngine,
    GaitError,
    GaitReachError,
    GaitSpeedError,
    TurnCommand,
    WalkCommand,
)
from modes.walk.schedule import GAITS as SPECS

# canter_assisted: the canter's legs with a straight body; walks only with rotor assist declared
GAITS = ("trot", "canter", "gallop", "canter_assisted")
MIN_ASSIST = 0.2        # the engine's minimum in these tests
ASSIST = 0.3            # what the assisted commands declare


def engine(robot, gp):
    return GaitEngine(robot, gp, min_assist_fraction=MIN_ASSIST)


def walk(gait, *args, **kw):
    """A walk command; the gait that needs rotor assist declares ASSIST."""
    kw.setdefault("rotor_assist", ASSIST if SPECS[gait].needs_rotor_assist else 0.0)
    return WalkCommand(gait, *args, **kw)


def run(engine, cmd, max_ticks=20000):
    """Tick from standing through a whole command back to standing; return the outputs."""
    engine.command(cmd)
    outs = []
    for _ in range(max_ticks):
        o = engine.tick()
        outs.append(o)
        if o.state == "standing":
            return outs
    raise AssertionError("command never finished")


def paper_gait(gait_params, theta_deg=30.0):
    return with_overrides(gait_params, common=with_overrides(gait_params.common, theta1_init_rad=math.radians(theta_deg)))


# ---- trot: support feet fixed --------------------------------------------------------------

def _world_feet(outs, kin):
    """Feet in a world frame, integrating the planned body displacement (no turning)."""
    out = []
    for o in outs:
        feet = kin.fk(o.joints_rad)             # from the joint targets, not the planner's feet
        feet[:, :2] += o.body_displacement_m
        out.append(feet)
    return np.array(out)


@pytest.mark.parametrize("direction_deg", [0, 45, 90, 200])
def test_trot_support_feet_stay_put_and_apart(robot, gait_params, direction_deg):
    eng = GaitEngine(robot, paper_gait(gait_params))
    outs = run(eng, WalkCommand("trot", math.radians(direction_deg), 0.42))
    world = _world_feet(outs, eng.kin)
    walking = [i for i, o in enumerate(outs) if o.state == "walking"]
    # the support pair carries the body in the second half of each cycle
    sweep = [i for i in walking if outs[i].phase >= 0.5 and outs[i].contacts.sum() == 2]
    assert len(sweep) > 100
    pair = np.flatnonzero(outs[sweep[0]].contacts)
    assert len(pair) == 2
    # one cycle's sweep
    first = [i for i in sweep if outs[i].cycle == outs[sweep[0]].cycle]
    dist = np.linalg.norm(world[first, pair[0], :2] - world[first, pair[1], :2], axis=1)
    assert dist.max() - dist.min() < 1e-3                       # support feet keep their distance
    drift = np.linalg.norm(world[first][:, pair, :2] - world[first[0]][pair, :2], axis=2)
    assert drift.max() < 1e-3                                   # and do not slide
    # while the body rises by the eq. 4 lift and comes back down
    z = np.array([eng.kin.fk(outs[i].joints_rad)[pair[0], 2] for i in first])
    assert z.max() - z[0] > 0.005 and abs(z[-1] - z[0]) < 1e-3


# ---- every gait ----------------------------------------------------------------------------

@pytest.mark.parametrize("gait", GAITS)
@pytest.mark.parametrize("direction_deg", [0, 30, 45, 90, 135, 180, 250, 315])
def test_whole_command_inside_limits_speeds_and_no_slip(robot, gait_params, gait, direction_deg):
    eng = engine(robot, paper_gait(gait_params))
    cmd = walk(gait, math.radians(direction_deg), 0.42)
    outs = run(eng, cmd)
    q = np.array([o.joints_rad for o in outs])
    for qq in q:
        eng.kin.check_limits(qq)
    # no joint moves faster than its servo allows, start and stop included
    speed = np.abs(np.diff(np.concatenate([eng.standing_joints()[None], q]), axis=0)) / eng.dt_s
    assert np.all(speed <= eng.max_speed_rad_s[None] + 1e-9)
    # stance feet fixed in the world: body motion seen by every stance leg agrees
    world = _world_feet(outs, eng.kin)
    for k in range(1, len(outs)):
        both = outs[k].contacts & outs[k - 1].contacts
        if both.any():
            slip = np.linalg.norm(world[k, both, :2] - world[k - 1, both, :2], axis=1)
            assert slip.max() < 1e-4, (k, outs[k].state, slip)
    # the body went where it was told
    u = np.array([math.cos(cmd.direction_rad), math.sin(cmd.direction_rad)])
    assert np.allclose(outs[-1].body_displacement_m, 0.42 * u, atol=1e-9)
    assert np.allclose(q[-1], eng.standing_joints())


@pytest.mark.parametrize("gait", GAITS)
def test_displacement_per_cycle_is_the_step_measured_from_feet(robot, gait_params, gait):
    """Integrate body motion from the stance feet (fixed in the world) over one cycle."""
    eng = engine(robot, paper_gait(gait_params))
    cmd = walk(gait, math.radians(20), 0.63)
    outs = run(eng, cmd)
    walking = [i for i, o in enumerate(outs) if o.state == "walking"]
    body = np.zeros(2)
    per_cycle = {}
    for a, b in zip(walking, walking[1:], strict=False):
        fa, fb = eng.kin.fk(outs[a].joints_rad), eng.kin.fk(outs[b].joints_rad)
        both = outs[a].contacts & outs[b].contacts
        assert both.any()
        body -= np.mean(fb[both, :2] - fa[both, :2], axis=0)
        per_cycle[outs[b].cycle] = body.copy()
    cycles = sorted(per_cycle)
    assert len(cycles) >= 3
    step = per_cycle[cycles[0]]   # displacement at the end of the first cycle
    u = np.array([math.cos(cmd.direction_rad), math.sin(cmd.direction_rad)])
    assert np.linalg.norm(step - 0.21 * u) < 1e-3
    assert np.linalg.norm(body - 0.63 * u) < 1e-3


@pytest.mark.parametrize("gait", ["canter", "canter_assisted"])
def test_canter_feet_on_ground_line_in_stance_above_in_swing(robot, gait_params, gait):
    eng = engine(robot, paper_gait(gait_params))
    outs = run(eng, walk(gait, 0.0, 0.42))
    ground = eng.standing_feet()[0, 2]
    for o in outs:
        if o.state != "walking":
            continue
        z = eng.kin.fk(o.joints_rad)[:, 2]
        assert np.allclose(z[o.contacts], ground, atol=1e-9)
        assert np.all(z[~o.contacts] < ground)
    # half the cycle apart: the two pairs never swing at the same time
    swings = np.array([~o.contacts for o in outs if o.state == "walking"])
    assert swings.sum(axis=1).max() == 2


@pytest.mark.parametrize("gait", GAITS)
def test_default_step_is_the_papers_210_mm(robot, gait_params, gait):
    assert gait_params.common.step_length_m == 0.21
    s = engine(robot, gait_params).command(walk(gait, 0.0, 2.1))
    assert s["cycles"] == 10 and s["full_steps"] == 10 and s["partial_step_m"] == 0.0
    assert math.isclose(s["step_m"], 0.21)


@pytest.mark.parametrize("distance,full,partial", [(1.0, 4, 0.16), (0.13, 0, 0.13), (0.63, 3, 0.0)])
def test_a_walk_is_whole_steps_then_one_partial_step(robot, gait_params, distance, full, partial):
    s = engine(robot, gait_params).prepare(walk("trot", 0.0, distance)).summary
    assert s["full_steps"] == full and s["partial_step_m"] == pytest.approx(partial, abs=1e-12)
    assert s["cycles"] == full + (partial > 0)
    assert s["step_m"] == pytest.approx(0.21 if full else partial)


@pytest.mark.parametrize("gait", GAITS)
@pytest.mark.parametrize("distance,direction_deg", [(1.0, 20.0), (0.13, 200.0), (0.5, 90.0)])
def test_partial_last_step_walks_exactly_the_distance_inside_limits_without_slip(
        robot, gait_params, gait, distance, direction_deg):
    """The body covers the commanded distance, measured from the stance feet (fixed in the
    world): whole 210 mm cycles, then the partial one; every joint inside its limits and
    speeds, through the switch from the whole steps to the partial one."""
    eng = engine(robot, paper_gait(gait_params))
    cmd = walk(gait, math.radians(direction_deg), distance)
    summary = eng.prepare(cmd).summary
    outs = run(eng, cmd)
    q = np.array([o.joints_rad for o in outs])
    for qq in q:
        eng.kin.check_limits(qq)
    speed = np.abs(np.diff(np.concatenate([eng.standing_joints()[None], q]), axis=0)) / eng.dt_s
    assert np.all(speed <= eng.max_speed_rad_s[None] + 1e-9)
    u = np.array([math.cos(cmd.direction_rad), math.sin(cmd.direction_rad)])
    walking = [i for i, o in enumerate(outs) if o.state == "walking"]
    body, at_start = np.zeros(2), {0: np.zeros(2)}     # body when each cycle begins
    for a, b in zip(walking, walking[1:], strict=False):
        fa, fb = eng.kin.fk(outs[a].joints_rad), eng.kin.fk(outs[b].joints_rad)
        both = outs[a].contacts & outs[b].contacts
        slip = (fb[both, :2] - fa[both, :2]) - np.mean(fb[both, :2] - fa[both, :2], axis=0)
        assert np.abs(slip).max() < 1e-4
        body -= np.mean(fb[both, :2] - fa[both, :2], axis=0)
        at_start.setdefault(outs[b].cycle, body.copy())
    lengths = np.diff(np.array([at_start[c] for c in sorted(at_start)]), axis=0) @ u
    assert len(lengths) == summary["cycles"]
    assert np.allclose(lengths[:summary["full_steps"]], 0.21, atol=1e-3)
    if summary["partial_step_m"]:
        assert lengths[-1] == pytest.approx(summary["partial_step_m"], abs=1e-3)
    assert np.linalg.norm(body - distance * u) < 1e-3
    assert np.allclose(outs[-1].body_displacement_m, distance * u, atol=1e-9)
    assert np.allclose(q[-1], eng.standing_joints())


def test_turn_in_place(robot, gait_params):
    eng = GaitEngine(robot, gait_params)
    outs = run(eng, TurnCommand(math.radians(-40)))
    assert math.isclose(outs[-1].body_yaw_rad, math.radians(-40))
    assert np.allclose(outs[-1].body_displacement_m, 0.0)


# ---- commands and states -------------------------------------------------------------------

def test_stop_hands_over_at_an_all_feet_down_point(robot, gait_params):
    eng = GaitEngine(robot, gait_params)
    eng.command(WalkCommand("gallop", 0.0, 5.0))
    while eng.tick().state != "walking":
        pass
    for _ in range(50):
        eng.tick()
    eng.stop()
    seen = []
    while True:
        o = eng.tick()
        seen.append(o)
        if o.state == "standing":
            break
    last_walk = [o for o in seen if o.state == "walking"][-1]
    assert last_walk.contacts.all() and last_walk.phase in (0.0, 0.5)
    assert last_walk.distance_done_m < 0.3


def test_command_while_walking_is_queued_until_a_safe_handover(robot, gait_params):
    eng = GaitEngine(robot, gait_params)
    eng.command(WalkCommand("trot", 0.0, 2.0))
    for _ in range(400):
        eng.tick()
    s = eng.command(WalkCommand("canter", math.pi / 2, 0.21))
    assert s["queued"]
    states = []
    for _ in range(6000):
        o = eng.tick()
        states.append((o.state, o.gait))
        if o.state == "standing" and ("walking", "canter") in states:
            break
    assert ("stopping", "trot") in [(a, b) for a, b in states] or ("stopping", None) in states
    i_stop = next(i for i, s in enumerate(states) if s[0] == "stopping")
    i_canter = next(i for i, s in enumerate(states) if s == ("walking", "canter"))
    assert i_stop < i_canter


@pytest.mark.parametrize("cmd,err,words", [
    (WalkCommand("moonwalk"), GaitError, "unknown gait"),
    (WalkCommand("trot", distance_m=-1.0), GaitError, "finite and positive"),
    (WalkCommand("trot", distance_m=float("nan")), GaitError, "finite and positive"),
    (WalkCommand("trot", speed_fraction=3.0), GaitError, "speed fraction"),
    (WalkCommand("trot", step_length_m=0.45), GaitReachError, "leg "),
    (WalkCommand("canter", speed_fraction=1.5, step_length_m=0.25), GaitSpeedError, "rad/s"),
])
def test_bad_commands_refused_before_anything_moves(robot, gait_params, cmd, err, words):
    eng = GaitEngine(robot, gait_params)
    with pytest.raises(err, match=words):
        eng.command(cmd)
    o = eng.tick()
    assert o.state == "standing" and np.allclose(o.joints_rad, eng.standing_joints())


def test_halt_freezes_then_stand_returns_leg_by_leg(robot, gait_params):
    eng = GaitEngine(robot, gait_params)
    eng.command(WalkCommand("trot", 0.0, 1.0))
    for _ in range(300):
        o = eng.tick()
    eng.halt()
    frozen = [eng.tick().joints_rad for _ in range(5)]
    assert all(np.array_equal(f, o.joints_rad) for f in frozen)
    with pytest.raises(GaitBusyError):
        eng.command(WalkCommand("trot"))
    eng.stand()
    prev = frozen[-1]
    while True:
        o = eng.tick()
        assert np.all(np.abs(o.joints_rad - prev) / eng.dt_s <= eng.max_speed_rad_s + 1e-9)
        assert o.contacts.sum() >= 3
        prev = o.joints_rad
        if o.state == "standing":
            break
    assert np.allclose(o.joints_rad, eng.standing_joints())


# ---- limb manipulation ---------------------------------------------------------------------

def _until(eng, state, limit=5000):
    outs = []
    for _ in range(limit):
        o = eng.tick()
        outs.append(o)
        if o.state == state:
            return outs
    raise AssertionError(f"never reached {state}")


def test_limb_goes_to_target_with_body_shifted_and_comes_back(robot, gait_params):
    eng = GaitEngine(robot, gait_params)
    from modes.walk.engine import LimbCommand

    target = (0.36, 0.36, 0.28)
    eng.limb(LimbCommand(0, target))
    outs = _until(eng, "limb")
    feet = eng.kin.fk(outs[-1].joints_rad)
    assert np.allclose(feet[0], target, atol=1e-9)
    assert list(outs[-1].contacts) == [False, True, True, True]
    # the body moved away from the lifted leg: the centre (origin) is inside the other feet's
    # triangle by at least 4 cm
    a, b, c = feet[1, :2], feet[2, :2], feet[3, :2]
    def side(p, q):
        n = np.array([q[1] - p[1], p[0] - q[0]])
        return float(-p @ n) / np.linalg.norm(n)
    margins = [side(a, b), side(b, c), side(c, a)]
    assert min(abs(m) for m in margins) > 0.04 and (all(m > 0 for m in margins) or all(m < 0 for m in margins))
    with pytest.raises(GaitBusyError):
        eng.command(WalkCommand("trot"))
    with pytest.raises(GaitBusyError):
        eng.limb(LimbCommand(1, target))
    eng.limb(LimbCommand(0, None))
    back = _until(eng, "standing")
    q = np.array([o.joints_rad for o in outs + back])
    assert np.all(np.abs(np.diff(q, axis=0)) / eng.dt_s <= eng.max_speed_rad_s + 1e-9)
    assert np.allclose(back[-1].joints_rad, eng.standing_joints())


def test_unreachable_limb_target_refused(robot, gait_params):
    from modes.walk.engine import LimbCommand

    eng = GaitEngine(robot, gait_params)
    with pytest.raises(GaitReachError, match="right_front: hip_pitch"):
        eng.limb(LimbCommand(0, (0.30, 0.30, 0.15)))
    with pytest.raises(GaitError, match="three finite"):
        eng.limb(LimbCommand(0, (0.3, float("inf"), 0.3)))
    assert eng.tick().state == "standing"


# ---- per-step corrections (path following) -------------------------------------------------

@pytest.mark.parametrize("gait", GAITS)
@pytest.mark.parametrize("distance", [1.05, 1.0])
def test_corrections_each_cycle_keep_feet_fixed_and_joints_smooth(robot, gait_params, gait, distance):
    rng = np.random.default_rng(3)
    eng = engine(robot, paper_gait(gait_params))
    eng.command(walk(gait, 0.0, distance))
    outs, headings, laterals = [], [], []
    last_cycle = -1
    while True:
        o = eng.tick()
        outs.append(o)
        if o.state == "walking" and o.cycle != last_cycle:
            last_cycle = o.cycle
            lat = float(rng.uniform(-eng.max_lateral_m, eng.max_lateral_m))
            hd = float(rng.uniform(-eng.max_heading_rad, eng.max_heading_rad))
            eng.correct(lat, hd)
            if o.cycle < o.cycles_total - 1:      # the last one is never applied
                headings.append(hd)
                laterals.append(lat)
        if o.state == "standing" and len(outs) > 10:
            break
    q = np.array([o.joints_rad for o in outs])
    speed = np.abs(np.diff(np.concatenate([eng.standing_joints()[None], q]), axis=0)) / eng.dt_s
    assert np.all(speed <= eng.max_speed_rad_s[None] * 1.05)
    for qq in q:
        eng.kin.check_limits(qq)
    # stance feet fixed in the world, with the body turning: world = R(yaw) body + disp
    world = []
    for o in outs:
        f = eng.kin.fk(o.joints_rad)[:, :2]
        c, s = math.cos(o.body_yaw_rad), math.sin(o.body_yaw_rad)
        world.append(f @ np.array([[c, s], [-s, c]]) + o.body_displacement_m)
    world = np.array(world)
    for k in range(1, len(outs)):
        both = outs[k].contacts & outs[k - 1].contacts
        if both.any():
            assert np.linalg.norm(world[k, both] - world[k - 1, both], axis=1).max() < 2e-4
    assert outs[-1].body_yaw_rad == pytest.approx(sum(headings), abs=1e-9)
    assert np.allclose(q[-1], eng.standing_joints())


def test_corrections_a_command_cannot_reach_are_refused_not_run(robot, gait_params):
    """Walking at 20 deg with theta1_init 30 deg, a full -3 cm / -3 deg correction would turn
    a hip yaw past its 30 deg limit: the command is checked for the share it takes (3/4), the
    engine reports it as its bounds while the walk is under way, and refuses beyond it."""
    eng = engine(robot, paper_gait(gait_params))
    assert eng.max_lateral_m == eng.correction_limit_lateral_m == 0.03       # standing: the limits
    s = eng.command(walk("trot", math.radians(20), 0.63))
    assert s["correction_bounds"] == pytest.approx((0.0225, math.radians(2.25)))
    assert eng.max_lateral_m == pytest.approx(0.0225)                        # starting: the walk's
    while eng.tick().state != "walking":
        pass
    with pytest.raises(GaitReachError, match="correction -3.0 cm / -3.0 deg: leg right_hind: hip_yaw"):
        eng.correct(-0.03, -math.radians(3.0))
    assert eng._correction is None
    eng.correct(-eng.max_lateral_m, -eng.max_heading_rad)                    # its bounds: taken, walked
    outs = []
    while (o := eng.tick()).state != "standing":
        outs.append(o)
    for o in outs:
        eng.kin.check_limits(o.joints_rad)


def test_correction_out_of_bounds_is_refused(robot, gait_params):
    eng = GaitEngine(robot, gait_params)
    with pytest.raises(GaitError, match="lateral"):
        eng.correct(lateral_m=0.2)
    with pytest.raises(GaitError, match="heading"):
        eng.correct(heading_rad=float("nan"))


# ---- the straight-body canter (rotor-assisted walking) ----------------------------------------

def _planned_body_path(outs):
    return np.array([o.body_displacement_m for o in outs if o.state == "walking"])


def test_straight_canter_keeps_the_canters_legs_but_not_its_zigzag(robot, gait_params):
    gp = paper_gait(gait_params)
    paper = run(engine(robot, gp), walk("canter", 0.0, 0.84))
    straight = run(engine(robot, gp), walk("canter_assisted", 0.0, 0.84))
    # the same leg schedule: identical planned contacts tick by tick while walking
    pw = [o for o in paper if o.state == "walking"]
    sw = [o for o in straight if o.state == "walking"]
    assert len(pw) == len(sw) > 100
    assert all(np.array_equal(a.contacts, b.contacts) for a, b in zip(pw, sw, strict=True))
    # the paper's canter zig-zags several cm off the line; the straight one stays on it
    lat_paper = np.abs(_planned_body_path(paper)[:, 1])
    lat_straight = np.abs(_planned_body_path(straight)[:, 1])
    assert lat_paper.max() > 0.05
    assert lat_straight.max() < 1e-9
    # and moves at a constant speed all cycle (no stop-and-go between the pairs)
    x = _planned_body_path(straight)[:, 0]
    v = np.diff(x)
    assert v.min() > 0 and v.max() - v.min() < 1e-9


def test_straight_canter_moves_the_centre_off_the_support_line(robot, gait_params):
    """Why it needs the rotors: with two feet down the body centre (the origin of the body
    frame, over which the centre of mass sits) is off the line through them; the paper's
    canter keeps it much closer to that line."""
    gp = paper_gait(gait_params)

    def worst_offset(gait):
        out = 0.0
        for o in run(engine(robot, gp), walk(gait, 0.0, 0.42)):
            if o.state != "walking" or o.contacts.sum() != 2:
                continue
            a, b = o.feet_body_m[o.contacts, :2]
            d = b - a
            out = max(out, abs(float(d[0] * a[1] - d[1] * a[0])) / float(np.linalg.norm(d)))
        return out

    assert worst_offset("canter_assisted") > 0.03
    assert worst_offset("canter") < worst_offset("canter_assisted") / 3


@pytest.mark.parametrize("declared,minimum,words", [
    (0.0, 0.2, "at least 0.20 of the weight.*declares 0.00"),
    (0.19, 0.2, "at least 0.20 of the weight.*declares 0.19"),
    (0.5, None, "no minimum rotor-assist fraction"),
])
def test_straight_canter_refused_without_enough_assist(robot, gait_params, declared, minimum, words):
    eng = GaitEngine(robot, gait_params, min_assist_fraction=minimum)
    with pytest.raises(GaitAssistError, match=words) as info:
        eng.prepare(WalkCommand("canter_assisted", 0.0, 1.0, rotor_assist=declared))
    assert info.value.required == minimum and info.value.declared == declared
    assert eng.tick().state == "standing"


def test_straight_canter_accepted_at_the_minimum_and_others_need_no_assist(robot, gait_params):
    eng = GaitEngine(robot, gait_params, min_assist_fraction=0.2)
    s = eng.prepare(WalkCommand("canter_assisted", 0.0, 1.0, rotor_assist=0.2)).summary
    assert s["gait"] == "canter_assisted" and s["rotor_assist"] == 0.2
    for g in ("trot", "canter", "gallop"):
        GaitEngine(robot, gait_params).prepare(WalkCommand(g, 0.0, 0.42))


@pytest.mark.parametrize("bad", [float("nan"), -0.1, 1.0, "0.3"])
def test_bad_declared_assist_refused(robot, gait_params, bad):
    with pytest.raises(GaitError, match="rotor assist"):
        engine(robot, gait_params).prepare(WalkCommand("canter", 0.0, 1.0, rotor_assist=bad))


@pytest.mark.parametrize("bad", [float("nan"), -0.1, 1.0])
def test_bad_engine_minimum_refused(robot, gait_params, bad):
    with pytest.raises(GaitError, match="min_assist_fraction"):
        GaitEngine(robot, gait_params, min_assist_fraction=bad)


# ---- within-cycle body trim --------------------------------------------------------------------

def _walk_ticks(eng, cmd, on_tick=None, max_ticks=20000):
    eng.command(cmd)
    outs = []
    for _ in range(max_ticks):
        o = eng.tick()
        outs.append((o, eng.trim_status))
        if on_tick is not None:
            on_tick(eng, o)
        if o.state == "standing":
            return outs
    raise AssertionError("command never finished")


@pytest.mark.parametrize("gait", ["trot", "gallop"])
def test_trim_moves_all_feet_at_its_rate_then_hands_over_without_a_jump(robot, gait_params, gait):
    gp = paper_gait(gait_params)
    ref = [o.feet_body_m for o, _ in _walk_ticks(engine(robot, gp), walk(gait, 0.0, 0.63))]
    eng = engine(robot, gp)
    lat_t, yaw_t = 0.012, math.radians(0.5)

    def steer(e, o):
        if o.state == "walking" and e.trim_status.available:
            st = e.trim_status
            e.trim(lat_t - st.handed_lateral_m, yaw_t - st.handed_yaw_rad)   # one body offset in total

    outs = _walk_ticks(eng, walk(gait, 0.0, 0.63), steer)
    assert len(outs) == len(ref)
    # rate-limited (the total: the present trim drops to zero where it is handed over)
    trims = np.array([(st.total_lateral_m, st.total_yaw_rad) for _, st in outs])
    step = np.abs(np.diff(trims, axis=0))
    assert np.all(step[:, 0] <= eng.trim_rate_lateral_m_s * eng.dt_s + 1e-12)
    assert np.all(step[:, 1] <= eng.trim_rate_yaw_rad_s * eng.dt_s + 1e-12)
    # within the first cycle the trim is applied to every foot, swing and stance, as planned
    k0 = next(i for i, (o, _) in enumerate(outs) if o.state == "walking")
    cyc = next(i for i in range(k0, len(outs)) if outs[i][0].cycle == 1)
    from modes.walk.trim import apply_trim as _apply_trim
    for k in range(k0, cyc):
        o, st = outs[k]
        want = _apply_trim(ref[k], np.array([1.0, 0.0]), st.lateral_m, st.yaw_rad)
        np.testing.assert_allclose(o.feet_body_m, want, atol=1e-9)
    # the trim reached is handed over at the boundary: it restarts from zero, the total is kept
    o, st = outs[cyc]
    assert st.handed_lateral_m == pytest.approx(outs[cyc - 1][1].lateral_m, abs=1e-12)
    assert abs(st.lateral_m) <= eng.trim_rate_lateral_m_s * eng.dt_s + 1e-12
    assert outs[-2][1].total_lateral_m == pytest.approx(lat_t, abs=1e-6)
    # ... and no foot jumps, at the hand-overs or anywhere: each tick's foot motion stays
    # within the untrimmed plan's largest plus the trim's own rate
    feet = np.array([o.feet_body_m for o, _ in outs])
    jump = np.linalg.norm(np.diff(feet, axis=0), axis=2).max()
    ref_jump = np.linalg.norm(np.diff(np.array(ref), axis=0), axis=2).max()
    assert jump <= ref_jump + eng.trim_rate_lateral_m_s * eng.dt_s + 0.3 * eng.trim_rate_yaw_rad_s * eng.dt_s + 1e-6
    for o, _ in outs:
        eng.kin.check_limits(o.joints_rad)
    assert np.allclose(outs[-1][0].joints_rad, eng.standing_joints())


def test_trim_refused_beyond_its_bounds_and_when_not_walking(robot, gait_params):
    eng = engine(robot, paper_gait(gait_params))
    with pytest.raises(GaitBusyError, match="only while walking"):
        eng.trim(0.01)
    eng.command(TurnCommand(math.radians(20)))
    while eng.tick().state != "walking":
        pass
    with pytest.raises(GaitBusyError):
        eng.trim(0.01)                  # turning in place: no walking direction to trim across
    eng = engine(robot, paper_gait(gait_params))
    eng.command(walk("gallop", 0.0, 0.42))
    while eng.tick().state != "walking":
        pass
    for bad in ({"lateral_m": eng.max_trim_lateral_m * 1.01}, {"yaw_rad": -eng.max_trim_yaw_rad * 1.5},
                {"lateral_m": float("nan")}):
        with pytest.raises(GaitError, match="outside"):
            eng.trim(**bad)
    assert eng.trim_status.target_lateral_m == 0.0


def test_trim_a_command_cannot_reach_raises_a_reach_error(robot, gait_params):
    eng = engine(robot, paper_gait(gait_params))
    eng.max_trim_lateral_m = 0.12            # beyond what the trot's legs can take
    summary = eng.command(walk("trot", 0.0, 0.42))
    lat_ok = summary["trim_bounds"][0]
    assert 0.0 < lat_ok < 0.12              # the share of the bounds the command was checked for
    while eng.tick().state != "walking":
        pass
    assert eng.trim_status.max_lateral_m == lat_ok
    with pytest.raises(GaitReachError, match="trim"):
        eng.trim(0.119)
    eng.trim(lat_ok)                        # within the command's share: taken
    assert eng.trim_status.target_lateral_m == lat_ok


def test_trim_in_a_one_cycle_walk_stops_from_the_trimmed_feet(robot, gait_params):
    eng = engine(robot, paper_gait(gait_params))

    def steer(e, o):
        if o.state == "walking" and e.trim_status.available:
            e.trim(0.01)                # never handed over: the walk ends within its one cycle

    outs = _walk_ticks(eng, walk("gallop", 0.0, 0.21), steer)
    assert outs[0][0].cycles_total == 1 and max(st.lateral_m for _, st in outs) == pytest.approx(0.01)
    feet = np.array([o.feet_body_m for o, _ in outs])
    assert np.linalg.norm(np.diff(feet, axis=0), axis=2).max() < 0.006   # no jump into the stop
    assert np.allclose(outs[-1][0].joints_rad, eng.standing_joints())


def _foot_rise_by_state(outs, stand_z):
    """Highest rise of any foot above its standing height (m) in each engine state."""
    rise: dict[str, float] = {}
    for o in outs:
        rise[o.state] = max(rise.get(o.state, 0.0), float(np.max(stand_z - o.feet_body_m[:, 2])))
    return rise


@pytest.mark.parametrize("corrected", [False, True])
def test_stop_lifts_the_feet_by_stop_lift_only(robot, gait_params, corrected):
    """The stop's legs rise by ``stop_lift_m`` at the femur's end (the body tips toward each
    lifted corner until the foot is down: a low lift tips it less); the start keeps the trot's
    swing height; nominal and re-planned stops (after a correction) alike, with no foot jump
    and the standing pose at the end."""
    eng = engine(robot, paper_gait(gait_params))
    stand_z = eng.standing_feet()[:, 2]
    full = gait_params.trot.swing_height_m
    if corrected:
        eng.command(walk("trot", 0.0, 0.42))
        outs = []
        for _ in range(20000):
            o = eng.tick()
            outs.append(o)
            if o.state == "walking":
                eng.correct(lateral_m=0.01)
            if o.state == "standing":
                break
    else:
        outs = run(eng, walk("trot", 0.0, 0.21))
    rise = _foot_rise_by_state(outs, stand_z)
    # the femur raised by lift / femur rad: the foot rises by about the lift (2.0 cm for 2 cm,
    # 6.1 for 5 on this leg); a planned swing may go higher, the stop's legs never
    assert 0.8 * eng.stop_lift_m < rise["stopping"] < 1.3 * eng.stop_lift_m
    assert rise["starting"] > 0.8 * full
    q = np.array([o.joints_rad for o in outs])
    assert np.abs(np.diff(q, axis=0)).max() < 0.05          # rad per 5 ms tick: no jump
    assert np.allclose(outs[-1].joints_rad, eng.standing_joints())


def test_stop_lift_must_be_a_sane_length(robot, gait_params):
    eng = engine(robot, gait_params)
    eng.stop_lift_m = float("nan")
    with pytest.raises(GaitError, match="transition lift"):
        eng.command(walk("trot", 0.0, 0.21))
    eng.stop_lift_m = 0.0               # feet sliding home is allowed, if asked for
    eng.command(walk("trot", 0.0, 0.21))


# ---- cycles re-planned online ----------------------------------------------------------------

def test_online_cycle_solves_ahead_the_same_joints_and_faults_at_the_failing_tick(robot, gait_params):
    from modes.walk.cycles import CHUNK_TICKS, OnlineCycle
    from modes.walk.kinematics import KinematicsError

    eng = engine(robot, paper_gait(gait_params))
    p = eng.prepare(walk("trot", 0.0, 0.42))
    plan = p.plan.replan(p.plan.step * 2.2, 0.0, p.plan.end_feet()[:, :2])   # too long a step: leaves reach
    feet, _ = plan.samples(p.ticks)
    fails = []
    for r, f in enumerate(feet):
        try:
            eng.kin.ik(f)
        except KinematicsError:
            fails.append(r)
    assert fails and fails[0] > CHUNK_TICKS
    online = OnlineCycle(plan, p.ticks, eng.kin)
    for r in range(fails[0]):
        assert np.array_equal(online.joints_at(r), eng.kin.ik(feet[r]))     # chunks ahead, same bits
        assert np.array_equal(online.at(r)[0], feet[r])
    with pytest.raises(KinematicsError):
        online.joints_at(fails[0])


def test_summarize_is_prepares_summary_without_solving(robot, gait_params):
    eng = engine(robot, paper_gait(gait_params))
    cmd = walk("gallop", math.radians(20), 1.0)
    quick, full = eng.summarize(cmd), eng.prepare(cmd).summary
    assert {k: v for k, v in full.items() if k not in ("trim_bounds", "correction_bounds")} == quick
    with pytest.raises(GaitError, match="distance"):
        eng.summarize(WalkCommand("trot", distance_m=-1.0))
    # values only: a step the legs cannot take is summarized, and refused when prepared
    eng.summarize(WalkCommand("trot", step_length_m=0.45))
    with pytest.raises(GaitReachError):
        eng.prepare(WalkCommand("trot", step_length_m=0.45))
    assert eng.tick().state == "standing"
