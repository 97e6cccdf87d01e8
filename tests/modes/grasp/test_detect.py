"""The gripper judge on its own: readings in (position, load), GripperState changes out.

The readings are what a servo shows in each case (grasp.toml's comments give the figures):
closing freely it turns toward closed with a load near 0.5; on nothing it stops at closed with a
small load; on an object it stops short with a high load; an object that slides out lets it turn
on toward closed, or its load fall.
"""

import math

import pytest

from foundation.grasp_params import load_grasp
from foundation.protocol import GripperState as G
from modes.grasp.detect import GripperJudge

OPEN, CLOSED = 0.0, math.radians(80.0)
DT = 0.01           # a position read every control tick pair while closing


@pytest.fixture
def judge():
    p = load_grasp()
    return GripperJudge(0, p.detect, OPEN, CLOSED, p.squeeze_rad)


def close_to(judge, stop_rad, load, t0=0.0, speed_rad_s=4.0):
    """Grab at t0, then the servo turns at speed toward stop_rad and stays there; each tick a
    position read and a load read. Returns the changes and the time reached."""
    changes = [judge.grab(t0)]
    t, pos = t0, OPEN
    for _ in range(400):
        t += DT
        pos = min(stop_rad, pos + speed_rad_s * DT)
        moving = pos < stop_rad
        for c in (judge.on_load(t, 0.5 if moving else load), judge.on_position(t, pos)):
            if c is not None:
                changes.append(c)
        if judge.state not in (G.CLOSING,):
            break
    return changes, t


def test_the_first_read_after_start_up_says_open(judge):
    judge.start_open()
    assert judge.state == G.UNKNOWN
    c = judge.on_position(0.0, 0.001)
    assert c is not None and c.state == G.OPEN


def test_closing_on_nothing_is_empty_with_the_stop_in_the_reason(judge):
    changes, _ = close_to(judge, CLOSED - math.radians(0.4), load=0.05)
    assert [c.state for c in changes] == [G.CLOSING, G.EMPTY]
    assert "closed on nothing" in changes[-1].reason and "0.4 deg" in changes[-1].reason


def test_stopped_short_under_load_is_holding_and_the_goal_eases_to_a_squeeze(judge):
    stop = CLOSED - math.radians(12.0)          # a 5 cm box
    changes, _ = close_to(judge, stop, load=0.95)
    assert changes[-1].state == G.HOLDING
    assert "12.0 deg short" in changes[-1].reason
    # no longer the closed angle (a stalled servo): where it stopped plus the squeeze
    assert judge.goal_rad == pytest.approx(stop + math.radians(3.0))


def test_stopped_short_with_a_light_load_is_not_called_holding_before_the_timeout(judge):
    stop = CLOSED - math.radians(10.0)
    changes, t = close_to(judge, stop, load=0.2)
    # it waits for a load that says the fingers press on something, then judges on the timeout
    assert changes[-1].state == G.HOLDING and "load only 0.20" in changes[-1].reason
    assert t >= judge.p.timeout_s


def test_a_stop_between_closed_and_holding_is_empty_at_the_timeout(judge):
    stop = CLOSED - math.radians(2.8)          # between closed_tolerance 2 and min_short 3.5
    changes, _ = close_to(judge, stop, load=0.9)
    assert changes[-1].state == G.EMPTY and "could hold" in changes[-1].reason


def test_pressed_at_closed_with_a_high_load_waits_for_it_to_settle(judge):
    judge.grab(0.0)
    judge.on_position(0.01, OPEN)
    judge.on_load(0.02, 0.9)
    judge.on_position(0.02, CLOSED)
    assert judge.on_position(0.03, CLOSED) is None and judge.state == G.CLOSING
    judge.on_load(0.04, 0.1)
    c = judge.on_position(0.05, CLOSED)
    assert c is not None and c.state == G.EMPTY


def test_holding_then_turning_further_toward_closed_is_a_slip(judge):
    stop = CLOSED - math.radians(12.0)
    _, t = close_to(judge, stop, load=0.95)
    t += judge.p.hold_settle_s
    assert judge.on_position(t + 0.01, stop + math.radians(1.0)) is None     # squeezing in: still held
    c = judge.on_position(t + 0.02, stop + math.radians(2.5))
    assert c is not None and c.state == G.SLIPPED and "2.5 deg further" in c.reason


def test_an_object_settling_between_the_fingers_is_not_a_slip_and_the_squeeze_follows_it(judge):
    stop = CLOSED - math.radians(25.0)          # a box taken across its corners
    _, t = close_to(judge, stop, load=1.0)
    settled = stop + math.radians(3.0)          # it turns square to the fingers, which close on its faces
    for k in range(10):
        assert judge.on_position(t + 0.02 * (k + 1), stop + (settled - stop) * (k + 1) / 10) is None
    assert judge.state == G.HOLDING
    assert judge.goal_rad == pytest.approx(settled + math.radians(3.0))
    later = t + judge.p.hold_settle_s + 0.1
    assert judge.on_position(later, settled + math.radians(1.5)) is None     # from the settled angle
    c = judge.on_position(later + 0.01, settled + math.radians(2.2))
    assert c is not None and c.state == G.SLIPPED


def test_holding_then_the_load_staying_low_is_a_slip_a_short_dip_is_not(judge):
    stop = CLOSED - math.radians(12.0)
    _, t = close_to(judge, stop, load=0.95)
    assert judge.on_load(t + 0.01, 0.1) is None
    assert judge.on_load(t + 0.05, 0.8) is None          # back up: the dip is forgotten
    assert judge.on_load(t + 0.10, 0.1) is None
    assert judge.on_load(t + 0.20, 0.1) is None          # 0.10 s low: under release_s 0.15
    c = judge.on_load(t + 0.26, 0.1)
    assert c is not None and c.state == G.SLIPPED and "load fell to 0.10" in c.reason


def test_release_opens_and_the_judge_stops_wanting_readings(judge):
    close_to(judge, CLOSED - math.radians(12.0), load=0.95)
    assert judge.wants_readings
    c = judge.release()
    assert c.state == G.OPEN and judge.goal_rad == OPEN and not judge.wants_readings


def test_a_reversed_gripper_closing_downward_is_judged_the_same(judge):
    p = load_grasp()
    j = GripperJudge(2, p.detect, CLOSED, OPEN, p.squeeze_rad)     # open at 80 deg, closed at 0
    j.grab(0.0)
    pos, t = CLOSED, 0.0
    stop = math.radians(12.0)
    while j.state == G.CLOSING and t < 3.0:
        t += DT
        pos = max(stop, pos - 4.0 * DT)
        j.on_load(t, 0.95 if pos == stop else 0.5)
        j.on_position(t, pos)
    assert j.state == G.HOLDING and j.goal_rad == pytest.approx(stop - p.squeeze_rad)


def test_bad_construction_is_refused(judge):
    p = load_grasp()
    with pytest.raises(ValueError, match="must differ"):
        GripperJudge(0, p.detect, 0.5, 0.5, p.squeeze_rad)
    with pytest.raises(ValueError, match="squeeze"):
        GripperJudge(0, p.detect, OPEN, CLOSED, p.detect.min_short_rad)


def test_a_fault_is_unknown_once(judge):
    judge.on_position(0.0, OPEN)
    assert judge.fault("no reply").state == G.UNKNOWN
    assert judge.fault("no reply") is None
