"""The gaits as data: the one list of gait names, the contact schedule, the spec checks."""

import dataclasses

import pytest

from foundation.protocol import GAITS as PROTOCOL_GAITS
from modes.walk import schedule
from modes.walk.schedule import CANTER, CANTER_CENTRED, GAITS, TROT, AxisRole, check_spec, spec_for


def test_the_specs_are_the_protocols_gaits_in_its_order():
    assert tuple(GAITS) == PROTOCOL_GAITS
    assert all(GAITS[n].name == n for n in GAITS)


def test_a_spec_missing_or_extra_against_the_protocol_fails_at_import():
    with pytest.raises(RuntimeError, match="do not match foundation.protocol.GAITS"):
        schedule._specs_for(PROTOCOL_GAITS, (TROT, CANTER))
    with pytest.raises(RuntimeError, match="do not match"):
        schedule._specs_for(("trot",), (TROT, dataclasses.replace(TROT, name="moonwalk")))


@pytest.mark.parametrize("phase,p_down,q_down", [(0.0, True, False), (0.25, True, False), (0.5, False, True),
                                                 (0.75, False, True), (0.999, False, True)])
def test_trot_contacts_by_phase(phase, p_down, q_down):
    assert TROT.p_role.in_stance(phase) is p_down and TROT.q_role.in_stance(phase) is q_down


def test_every_gait_keeps_a_pair_down_and_the_pairs_half_a_cycle_apart():
    for spec in GAITS.values():
        for k in range(100):
            ph = k / 100
            assert spec.p_role.in_stance(ph) or spec.q_role.in_stance(ph), (spec.name, ph)
        assert (spec.q_role.stance_start - spec.p_role.stance_start) % 1.0 == 0.5


def test_the_canters_two_ground_segments():
    assert spec_for("canter", "paper") is CANTER and spec_for("canter", "centred") is CANTER_CENTRED
    assert spec_for("trot", "paper") is GAITS["trot"]
    assert CANTER.stance_centre == "eq6" and {s.profile for s in CANTER.body} == {"smooth"}
    assert CANTER_CENTRED.stance_centre == "neutral" and {s.profile for s in CANTER_CENTRED.body} == {"linear"}
    assert (CANTER.p_role, CANTER.q_role) == (CANTER_CENTRED.p_role, CANTER_CENTRED.q_role)
    with pytest.raises(KeyError):
        spec_for("canter", "diagonal")


@pytest.mark.parametrize("change,words", [
    ({"p_role": AxisRole(0.0, 0.5, "hop")}, "swing 'hop'"),
    ({"q_role": AxisRole(0.5, 1.2, "arc")}, "stance window"),
    ({"body": (schedule.BodySegment(0.5, 1.0, "all", 1.0, "jerky"),)}, "unknown component or profile"),
    ({"body": (schedule.BodySegment(0.7, 0.5, "all", 1.0, "smooth"),)}, "outside the cycle"),
    ({"eq4_lift_segment": 3}, "not a body segment"),
    ({"stance_centre": "toes"}, "stance centre"),
])
def test_a_malformed_spec_is_refused(change, words):
    with pytest.raises(ValueError, match=words):
        check_spec(dataclasses.replace(TROT, **change))
