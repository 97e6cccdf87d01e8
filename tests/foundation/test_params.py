"""The params loader: defaults load, and every kind of bad file is refused with file + key."""

import math
import shutil
from pathlib import Path

import pytest

from foundation.params import ParamsError, default_params_dir, load_gait, load_parm, load_robot


def test_defaults_match_the_paper_and_authors_code(robot, gait_params):
    g = robot.leg_geometry
    assert (g.hip_offset_m, g.femur_m, g.tibia_m) == (0.095, 0.155, 0.275)
    assert robot.body.mass_kg == 10.4
    assert robot.rotors.count == 6 and robot.rotors.opposite_distance_m == 0.8
    assert math.isclose(math.degrees(g.hip_yaw_max_rad), 30.0)
    assert math.isclose(math.degrees(gait_params.common.theta1_init_rad), 25.0)
    assert gait_params.common.step_length_m == 0.21
    assert len(robot.servos) == 16 and sorted(s.id for s in robot.servos) == list(range(1, 17))
    # legs 90 degrees apart
    mounts = sorted(math.degrees(leg.mount_angle_rad) % 360 for leg in robot.legs)
    assert [b - a for a, b in zip(mounts, mounts[1:], strict=False)] == [90.0, 90.0, 90.0]
    # rotors on an 800 mm circle
    for x, y, _ in robot.rotors.positions_m():
        assert math.isclose(math.hypot(x, y), 0.4)


def test_values_are_frozen(robot):
    with pytest.raises(AttributeError):
        robot.body.mass_kg = 3.0


@pytest.fixture
def params_copy(tmp_path):
    d = tmp_path / "params"
    shutil.copytree(default_params_dir(), d)
    return d


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new, 1))


@pytest.mark.parametrize("old,new,key,words", [
    ("femur_m = 0.155", "femur_mm = 155", "leg_geometry.femur_mm", "wrong unit"),
    ("femur_m = 0.155", "femur_m = 0.155\nshin_m = 0.2", "leg_geometry.shin_m", "unknown key"),
    ("femur_m = 0.155\n", "", "leg_geometry.femur_m", "missing key"),
    ("mass_kg = 10.4", "mass_kg = 400", "body.mass_kg", "outside the allowed range [1.0, 50.0]"),
    ("mass_kg = 10.4", 'mass_kg = "heavy"', "body.mass_kg", "expected a number"),
    ("version = 1", "version = 7", "version", "unsupported version"),
    ('model = "MX-64"', 'model = "XL-320"', "servos[2].model", "is not one of"),
    ("id = 16", "id = 15", "servos", "duplicate servo ids [15]"),
])
def test_bad_robot_file_names_file_key_and_range(params_copy, old, new, key, words):
    path = params_copy / "robot.toml"
    _edit(path, old, new)
    with pytest.raises(ParamsError) as info:
        load_robot(path)
    assert info.value.path == str(path)
    assert info.value.key == key
    assert words in str(info.value)


def test_corrupt_toml_is_a_params_error(params_copy):
    path = params_copy / "gait.toml"
    path.write_text("version = 1\n[common\nx = ")
    with pytest.raises(ParamsError, match="not valid TOML"):
        load_gait(path)


def test_bad_gait_value(params_copy):
    path = params_copy / "gait.toml"
    _edit(path, "theta1_init_deg = 25.0", "theta1_init_deg = 95.0")
    with pytest.raises(ParamsError) as info:
        load_gait(path)
    assert info.value.key == "common.theta1_init_deg" and "[0.0, 80.0]" in str(info.value)


def test_parm_file(tmp_path):
    p = tmp_path / "x.parm"
    p.write_text("# comment\nFS_GCS_ENABLE 1\nGUID_TIMEOUT,3.0\n")
    assert load_parm(p) == {"FS_GCS_ENABLE": 1.0, "GUID_TIMEOUT": 3.0}
    p.write_text("FS_GCS_ENABLE 1\nBAD LINE HERE\n")
    with pytest.raises(ParamsError, match="line 2"):
        load_parm(p)
    p.write_text("ARMING_CHECK nan\n")
    with pytest.raises(ParamsError, match="finite"):
        load_parm(p)
