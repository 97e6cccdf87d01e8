"""params_data/gait.toml's readings of the paper: they load, and a bad one names file and key."""

import shutil

import pytest

from foundation.params import (
    CANTER_GROUND_SEGMENTS,
    EQ4_YAW_INPUTS,
    ParamsError,
    default_params_dir,
    load_gait,
)


def test_the_defaults_are_the_measured_better_readings(gait_params):
    assert gait_params.canter.ground_segment == "centred"
    assert gait_params.trot.eq4_yaw == "literal" and gait_params.gallop.eq4_yaw == "literal"
    assert gait_params.common.step_length_m == 0.21
    assert set(EQ4_YAW_INPUTS) == {"literal", "support_leg"} and set(CANTER_GROUND_SEGMENTS) == {"paper", "centred"}


@pytest.mark.parametrize("old,new,key", [
    ('ground_segment = "centred"', 'ground_segment = "diagonal"', "canter.ground_segment"),
    ('eq4_yaw = "literal"\n', 'eq4_yaw = "hip"\n', "trot.eq4_yaw"),
])
def test_an_unknown_reading_is_refused(tmp_path, old, new, key):
    d = tmp_path / "params"
    shutil.copytree(default_params_dir(), d)
    path = d / "gait.toml"
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(ParamsError) as info:
        load_gait(path)
    assert info.value.key == key and "is not one of" in str(info.value)
