"""Path follower: removes systematic drift that open loop accumulates; corners; bad paths."""

import math

import numpy as np
import pytest

from modes.walk.follow import PathFollower, wrap_angle


def simulate(follower, cycles, yaw_drift_rad, slip_m, step_m=0.21, closed=True, direction_rad=0.0):
    """A kinematic body: per cycle it moves its step (rotated by its yaw) plus drift."""
    n = e = yaw = 0.0
    cross = []
    for _ in range(cycles):
        if closed:
            c = follower.correction(n, e, yaw)
            lat, hd = c.lateral_m, c.heading_rad
        else:
            lat = hd = 0.0
        d = follower.walk_direction_for_segment(yaw) if closed else direction_rad
        step_body = np.array([math.cos(d), math.sin(d)]) * step_m + lat * np.array([-math.sin(d), math.cos(d)])
        c_, s_ = math.cos(yaw), math.sin(yaw)
        dn = c_ * step_body[0] - s_ * step_body[1]
        de = s_ * step_body[0] + c_ * step_body[1]
        n, e = n + dn - slip_m * s_, e + de + slip_m * c_
        yaw = wrap_angle(yaw + hd + yaw_drift_rad)
        cross.append(follower.errors(n, e, yaw).cross_m)
    return np.array(cross)


def test_closed_loop_beats_open_loop_on_a_straight_line():
    path = [(0.0, 0.0), (3.0, 0.0)]
    open_ = simulate(PathFollower(path), 14, math.radians(0.8), 0.004, closed=False)
    closed = simulate(PathFollower(path), 14, math.radians(0.8), 0.004)
    assert np.abs(open_).max() > 0.05            # the drift the paper saw, roughly
    assert np.abs(closed).max() < 0.015
    assert math.sqrt(np.mean(closed ** 2)) < 0.01


def test_right_angle_path_changes_walking_direction_without_turning():
    f = PathFollower([(0.0, 0.0), (0.84, 0.0), (0.84, 0.84)])
    cross = simulate(f, 8, math.radians(0.5), 0.003)
    assert f.segment == 1
    assert np.abs(cross).max() < 0.03
    assert f.walk_direction_for_segment(0.0) == pytest.approx(math.pi / 2)


def test_saturation_is_reported_not_hidden():
    f = PathFollower([(0.0, 0.0), (3.0, 0.0)])
    c = f.correction(0.0, 0.5, 0.0)      # half a metre off the line
    assert c.saturated and c.lateral_m == pytest.approx(-0.03) and f.saturations == 1


@pytest.mark.parametrize("pts", [[(0, 0)], [(0, 0), (0, 0)], [(0, 0), (float("nan"), 1)]])
def test_bad_paths(pts):
    with pytest.raises(ValueError):
        PathFollower(pts)


def test_body_trim_law_pd_on_the_cross_track_less_what_was_handed_over_and_bounded():
    from modes.walk.follow import BodyTrimController

    c = BodyTrimController(k_cross=1.0, k_rate=0.02, k_heading=0.5, max_lateral_m=0.03,
                           max_yaw_rad=math.radians(3.0), rate_tau_s=0.0)
    t = c.update(0.0, 0.01, math.radians(2.0))
    assert (t.lateral_m, t.yaw_rad, t.saturated) == (pytest.approx(-0.01), pytest.approx(-math.radians(1.0)), False)
    t = c.update(0.01, 0.012, 0.0, handed_lateral_m=-0.005)   # moving right at 0.2 m/s
    assert t.lateral_m == pytest.approx(-0.012 - 0.02 * 0.2 + 0.005)
    t = c.update(0.02, 0.05, 0.0)                              # beyond the bounds: saturates
    assert t.lateral_m == -0.03 and t.saturated and c.saturations == 1
    with pytest.raises(ValueError):
        BodyTrimController(k_rate=float("nan"))
