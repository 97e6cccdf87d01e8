"""The rotor-assist maths (modes/stabilise/assist.py): the thrust for a weight share, the ramp."""

from __future__ import annotations

import pytest

from foundation.params import load_robot
from modes.stabilise.assist import AssistError, AssistRamp, thrust_fraction


def test_thrust_fraction_carries_the_weight_share_and_refuses_above_the_cap():
    robot = load_robot()
    kw = dict(mass_kg=robot.body.mass_kg, rotor_count=robot.rotors.count,
              max_thrust_n=robot.rotors.max_thrust_n, max_weight_fraction=0.6)
    t = thrust_fraction(0.4, **kw)
    assert t * robot.rotors.count * robot.rotors.max_thrust_n == pytest.approx(0.4 * robot.body.mass_kg * 9.80665)
    with pytest.raises(AssistError, match="above the limit"):
        thrust_fraction(0.61, **kw)
    with pytest.raises(AssistError, match="finite"):
        thrust_fraction(float("nan"), **kw)
    with pytest.raises(AssistError, match=r"\[0, 1\)"):
        thrust_fraction(0.5, **{**kw, "max_weight_fraction": 1.0})


def test_ramp_spins_up_before_ready_and_down_to_idle():
    r = AssistRamp(spin_up_s=1.0, spin_down_s=0.5)
    r.spin_up(0.4, 10.0)
    assert r.fraction(10.5) == pytest.approx(0.2) and not r.ready(10.5)
    assert r.ready(11.0) and r.fraction(12.0) == 0.4
    r.spin_down(12.0)
    assert r.fraction(12.25) == pytest.approx(0.2) and not r.idle(12.25)
    assert r.idle(12.5) and r.fraction(13.0) == 0.0
    r.spin_up(0.4, 20.0)
    r.cut()
    assert r.fraction(20.5) == 0.0 and r.idle(20.5)
