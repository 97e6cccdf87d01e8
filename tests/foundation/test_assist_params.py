"""params_data/assist.toml: loaded, validated, refusals name the key."""

from __future__ import annotations

import pytest

from foundation.assist_params import load_assist
from foundation.params import ParamsError, default_params_dir


def test_defaults_load_below_the_lift_cap():
    a = load_assist()
    assert 0 < a.default_weight_fraction <= a.max_weight_fraction < a.lift_cap_weight_fraction < 1.0
    assert int(a.fc_params["GUID_OPTIONS"]) & 8
    assert a.fc_params["ATC_ANG_RLL_P"] > 0
    assert 0 < a.straight_canter_min_weight_fraction <= a.max_weight_fraction
    assert a.straight_canter_when_assisted is True


@pytest.mark.parametrize("edit, key", [
    (("max_weight_fraction = 0.45", "max_weight_fraction = 0.85"), "assist.max_weight_fraction"),
    (("max_weight_fraction = 0.45", "max_weight_fraction = 0.5"), "assist.max_weight_fraction"),
    (("GUID_OPTIONS = 8", "GUID_OPTIONS = 0"), "fc.GUID_OPTIONS"),
    (("spin_up_s = 1.0", "spin_up_s = -1.0"), "assist.spin_up_s"),
    (("ATC_ANG_PIT_P = 10.0", "ATC_ANG_PIT_Q = 10.0"), "fc.ATC_ANG_PIT_Q"),
    (("straight_canter_min_weight_fraction = 0.25", "straight_canter_min_weight_fraction = 0.01"),
     "assist.straight_canter_min_weight_fraction"),
    (("straight_canter_min_weight_fraction = 0.25", "straight_canter_min_weight_fraction = 0.7"),
     "assist.straight_canter_min_weight_fraction"),
    (("straight_canter_when_assisted = true", "straight_canter_when_assisted = 1"),
     "assist.straight_canter_when_assisted"),
])
def test_bad_values_are_refused_with_the_key(tmp_path, edit, key):
    text = (default_params_dir() / "assist.toml").read_text()
    assert edit[0] in text
    p = tmp_path / "assist.toml"
    p.write_text(text.replace(edit[0], edit[1]))
    with pytest.raises(ParamsError) as exc:
        load_assist(p)
    assert exc.value.key == key
