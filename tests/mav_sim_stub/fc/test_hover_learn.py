"""Hover-throttle learning (MOT_HOVER_LEARN): a carried object's mass shows in MOT_THST_HOVER
as ArduCopter would learn it, and the cascade flies with it; in lockstep on the rigid body."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foundation.units import GRAVITY_M_S2
from mav_sim_stub.fc import hover_learn
from mav_sim_stub.fc.firmware import Mode
from mav_sim_stub.fc.runner import run_lockstep

PAYLOAD_KG = 0.3


def test_the_filter_is_ardupilots_first_order_lag_within_its_bounds():
    h = 0.4
    for _ in range(1000):                       # 10 s at 100 Hz: one time constant
        h = hover_learn.learn(h, 0.5, 0.01)
    assert h == pytest.approx(0.4 + 0.1 * (1 - math.exp(-1)), abs=2e-3)
    assert hover_learn.learn(0.68, 1.0, 1.0) == hover_learn.THST_HOVER_MAX
    assert hover_learn.learn(0.13, 0.0, 1.0) == hover_learn.THST_HOVER_MIN
    with pytest.raises(ValueError, match="dt"):
        hover_learn.learn(0.4, 0.5, 0.0)


@pytest.mark.parametrize("case,expect", [
    ({}, True), ({"landed": True}, False), ({"manual_throttle": True}, False),
    ({"climb_asked_m_s": 0.5}, False), ({"climb_m_s": 0.7}, False), ({"roll_rad": math.radians(6)}, False),
])
def test_only_a_steady_hover_is_learnt_from(case, expect):
    args = dict(armed=True, landed=False, manual_throttle=False, climb_asked_m_s=0.0, climb_m_s=0.1,
                roll_rad=0.0, pitch_rad=0.0) | case
    assert hover_learn.hovering(**args) is expect


def _hover_with_payload(fc, veh, loop, seconds: float):
    run_lockstep(loop, 0.5)
    fc.set_mode(Mode.GUIDED)
    fc.arm()
    fc.takeoff(2.0)
    run_lockstep(loop, 8.0)
    before = fc.params["MOT_THST_HOVER"]
    veh.mass_kg += PAYLOAD_KG               # the legs' object, felt by the body
    alts = []
    run_lockstep(loop, seconds, lambda lp: alts.append(fc.relative_alt_m()))
    return before, fc.params["MOT_THST_HOVER"], np.array(alts)


def test_a_carried_object_raises_the_learnt_hover_throttle_and_the_cascades_mass(make_fc, robot):
    fc, veh, loop = make_fc()
    full_n = robot.rotors.count * robot.rotors.max_thrust_n
    before, after, alts = _hover_with_payload(fc, veh, loop, 20.0)
    true_before = robot.body.mass_kg * GRAVITY_M_S2 / full_n
    true_after = (robot.body.mass_kg + PAYLOAD_KG) * GRAVITY_M_S2 / full_n
    assert before == pytest.approx(true_before, abs=0.003)
    # 20 s is two time constants: 86 % of the way to the new hover throttle
    assert after - before == pytest.approx(0.86 * (true_after - true_before), rel=0.15)
    assert fc.controller.mass_kg == pytest.approx(after * full_n / GRAVITY_M_S2)
    assert np.max(np.abs(alts[-200:] - 2.0)) < 0.1            # holding its altitude with it


def test_with_learning_off_the_hover_throttle_stays(make_fc):
    fc, veh, loop = make_fc(MOT_HOVER_LEARN=0)
    before, after, alts = _hover_with_payload(fc, veh, loop, 10.0)
    assert after == before and fc.controller.mass_kg == fc.airframe.mass_kg
    assert np.max(np.abs(alts[-200:] - 2.0)) < 0.15           # the integrator alone carries it
