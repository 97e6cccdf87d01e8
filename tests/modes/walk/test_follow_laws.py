"""The per-cycle correction law and the trim gains (modes/walk/follow.py), fed by hand."""

from __future__ import annotations

import math

import pytest

from modes.walk.follow import (
    CORRECTION_WINDOWS,
    TRIM_FALLBACK_SHARES,
    TRIM_GAINS,
    CycleCorrectionLaw,
    trim_gains,
)

BOUNDS = dict(max_lateral_m=0.03, max_heading_rad=math.radians(3.0))


def _cycle(law, gait, cross_of_phase, cycle=0, t0=0.0):
    got = []
    for k in range(100):
        phase = k / 100
        c = law.update("walking", cycle, phase, gait, cross_of_phase(phase), 0.0, t0 + k * 0.01, **BOUNDS)
        if c is not None:
            got.append(c.lateral_m)
    return got


def test_trot_corrections_use_the_settled_late_part_of_the_cycle():
    lo, _ = CORRECTION_WINDOWS["trot"]
    law = CycleCorrectionLaw(integral_gain=0.0)
    got = _cycle(law, "trot", lambda ph: 0.05 if ph < lo else 0.01)     # early sway 5 cm, settled 1 cm
    assert got == pytest.approx([-0.01])
    law = CycleCorrectionLaw(integral_gain=0.0)                        # the gallop averages the whole cycle
    got = _cycle(law, "gallop", lambda ph: 0.05 if ph < 0.4 else 0.01)
    assert len(got) == 1 and -0.04 < got[0] < -0.02


def test_the_integral_term_removes_a_steady_offset_and_restarts_with_each_command():
    law = CycleCorrectionLaw(integral_gain=0.5)
    got = []
    for cycle in range(3):
        got += _cycle(law, "gallop", lambda ph: 0.01, cycle=cycle, t0=cycle)
    assert got == pytest.approx([-0.015, -0.02, -0.025])      # 1 cm offset: P 1 cm + 0.5 x the sum
    law.update("standing", 0, 0.0, None, None, None, None, **BOUNDS)
    assert _cycle(law, "gallop", lambda ph: 0.01, t0=10)[-1] == pytest.approx(-0.015)   # a new command


def test_a_correction_beyond_the_bounds_comes_back_at_the_bound_and_says_so():
    law = CycleCorrectionLaw(integral_gain=0.0)
    c = None
    for k in range(100):
        c = law.update("walking", 0, k / 100, "gallop", 0.2, 0.0, k * 0.01, **BOUNDS) or c
    assert c.saturated and c.lateral_m == pytest.approx(-0.03)


def test_trim_gains_are_the_gaits_own_and_a_variant_takes_its_base_gaits():
    assert trim_gains("trot") == TRIM_GAINS["trot"] and trim_gains("trot")["k_rate"] == 0.3
    assert trim_gains("canter_assisted") == TRIM_GAINS["canter"]
    assert trim_gains("gallop", {"k_rate": 0.5})["k_rate"] == 0.5
    assert TRIM_FALLBACK_SHARES[0] == (1.0, 1.0) and all(0 <= a <= 1 and 0 <= b <= 1 for a, b in TRIM_FALLBACK_SHARES)
