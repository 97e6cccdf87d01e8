"""The within-cycle trim's own state: rate-limited approach and the hand-over arithmetic."""

import math

import numpy as np
import pytest

from modes.errors import GaitError
from modes.walk.trim import BodyTrim, apply_trim


def test_advance_moves_both_axes_on_one_line_at_the_binding_rate():
    t = BodyTrim(0.005)
    t.target = (0.01, math.radians(2.0))
    steps = [t.advance() for _ in range(400)]
    lat = np.array([s[0] for s in steps])
    yaw = np.array([s[1] for s in steps])
    assert np.diff(lat).max() <= t.rate_lateral_m_s * t.dt_s + 1e-15
    assert np.diff(yaw).max() <= t.rate_yaw_rad_s * t.dt_s + 1e-15
    moving = lat < 0.01
    assert np.allclose(yaw[moving] / math.radians(2.0), lat[moving] / 0.01)     # on the line to the target
    assert steps[-1] == (0.01, math.radians(2.0))


def test_hand_over_keeps_the_total_and_restarts_from_zero():
    t = BodyTrim(0.005)
    t.target = (0.02, 0.0)
    for _ in range(10):
        t.advance()
    now = t.now
    t.hand_over()
    assert t.now == (0.0, 0.0)
    assert t.handed == now and t.target == pytest.approx((0.02 - now[0], 0.0))
    st = t.status((0.03, 0.0))
    assert st.total_lateral_m == pytest.approx(now[0]) and st.available


@pytest.mark.parametrize("lat,yaw", [(0.031, 0.0), (0.0, math.radians(3.5)), (float("nan"), 0.0)])
def test_values_beyond_the_bounds_are_refused(lat, yaw):
    with pytest.raises(GaitError, match="outside"):
        BodyTrim(0.005).check_value(lat, yaw)


def test_apply_trim_moves_the_feet_against_the_body():
    feet = np.array([[0.3, 0.3, 0.38], [-0.3, 0.3, 0.38], [-0.3, -0.3, 0.38], [0.3, -0.3, 0.38]])
    out = apply_trim(feet, np.array([1.0, 0.0]), 0.01, 0.0)      # body 1 cm right of forward
    assert np.allclose(out[:, 1] - feet[:, 1], -0.01) and np.allclose(out[:, [0, 2]], feet[:, [0, 2]])
