"""The paper's equations 1-6 as the plans use them (modes/walk/equations.py)."""

import math

import pytest

from modes.walk.equations import (
    canter_height_m,
    canter_segment_start_m,
    femur_shortening_m,
    trot_base_compression_m,
    trot_body_lift_m,
    trot_lift_angle_rad,
)

LF, LT = 0.155, 0.275


@pytest.mark.parametrize("theta0_deg", [1, 5, 10, 15, 20, 25, 30])
@pytest.mark.parametrize("theta1_deg", [20, 25, 30, 40])
def test_xi_solves_eq3_and_matches_eq4(theta0_deg, theta1_deg):
    t0, t1 = math.radians(theta0_deg), math.radians(theta1_deg)
    xi = trot_lift_angle_rad(t0, t1)
    assert math.isclose(xi, math.acos((2 * math.cos(t0) - 1) * math.cos(t1)) - t1)   # eq. 4
    lhs = trot_base_compression_m(t0, LF * math.cos(t1))                              # eq. 1
    assert math.isclose(lhs, femur_shortening_m(xi, t1, LF), rel_tol=1e-9, abs_tol=1e-12)   # eq. 2 = eq. 3
    assert math.isclose(femur_shortening_m(xi, t1, LF), (math.cos(t1) - math.cos(t1 + xi)) * LF)
    assert xi > 0
    # the body rises by the femur's added sine (tibia vertical)
    assert math.isclose(trot_body_lift_m(t0, t1, LF), LF * (math.sin(t1 + xi) - math.sin(t1)))


def test_no_lift_angle_beyond_eq4s_domain():
    with pytest.raises(ValueError, match="no trot lift angle"):
        trot_lift_angle_rad(math.radians(100.0), math.radians(30.0))


def test_eq5_eq6_give_the_papers_246_mm_segment_at_30_deg():
    t1 = math.radians(30.0)
    h = canter_height_m(t1, LF, LT)
    assert h == pytest.approx(0.155 * 0.5 + 0.275)                                  # eq. 5
    x0 = canter_segment_start_m(t1, LF, LT)
    assert x0 == pytest.approx(0.2463, abs=1e-4)                                     # eq. 6
    assert math.hypot(x0, h) == pytest.approx(LF + LT)                               # the stretched leg


def test_the_segment_vanishes_for_a_vertical_femur():
    assert canter_segment_start_m(math.radians(90.0), LF, LT) == pytest.approx(0.0, abs=1e-7)
