"""``sim_robot.toml``: the bundled file loads, bad files are refused with file + key, the writer's
text reads back, and gait.toml overrides are checked as the loader checks them."""

from __future__ import annotations

import math

import pytest

from foundation.params import ParamsError, bundled_params_dir, gait_with_overrides, load_gait
from foundation.sim_robot_params import PLACEMENT_YAW_SIGMA_DEG, load_sim_robot, sim_robot_toml

BUNDLED = bundled_params_dir() / "sim_robot.toml"


def test_the_bundled_sim_robot_loads_with_its_provenance():
    sr = load_sim_robot(BUNDLED)
    assert 0 < sr.servo_saturation_error_rad < math.radians(20)
    assert sr.friction_min <= sr.friction_max and sum(sr.frame_mass_share) < 1
    assert set(sr.backlash_joints) <= {"hip_yaw", "hip_pitch", "knee"}
    prov = dict(sr.provenance)
    assert prov["source"] and sr.source.startswith("sim_robot.toml (")


@pytest.mark.parametrize("edit, key, words", [
    (("saturation_error_deg = ", "saturation_error_mm = "), "servos.saturation_error_mm", "wrong unit"),
    (("[mocap]", "[mocap]\nattitude_sigma_deg = 0.1"), "mocap.attitude_sigma_deg", "unknown key"),
    (("damping_ratio = ", "damping_ratio = -"), "servos.damping_ratio", "outside the allowed range"),
    (('backlash_joints = ["hip_yaw"]', 'backlash_joints = ["elbow"]'), "joints.backlash_joints[0]", "not one of"),
    (('backlash_joints = ["hip_yaw"]', 'backlash_joints = []'), "joints.backlash_joints", "non-empty"),
    (("[provenance]", "[provenance]\nwho = 'me'"), "provenance.who", "unknown key"),
    (("com_offset_m = [", "com_offset_m = [7, "), "mass.com_offset_m", "a list of 2 numbers"),
    (("com_offset_m = [", "# com_offset_m = ["), "mass.com_offset_m", "missing key"),
])
def test_bad_sim_robot_files_name_the_file_and_the_key(tmp_path, edit, key, words):
    text = BUNDLED.read_text()
    old, new = edit
    assert old in text
    bad = tmp_path / "sim_robot.toml"
    bad.write_text(text.replace(old, new, 1))
    with pytest.raises(ParamsError) as exc:
        load_sim_robot(bad)
    assert exc.value.key == key and words in str(exc.value) and str(bad) in str(exc.value)


def _values(**over):
    v = {"joints": {"hip_yaw_zero_sigma_deg": 1.25, "pitch_knee_zero_sigma_deg": 0.5, "backlash_deg": 0.75,
                    "backlash_spread": 0.4, "backlash_joints": ["hip_yaw", "knee"]},
         "servos": {"saturation_error_deg": 2.5, "damping_ratio": 0.9},
         "mass": {"motors_share": 0.25, "arms_share": 0.07, "battery_share": 0.2, "com_offset_m": [0.004, -0.012]},
         "floor": {"friction_min": 0.5, "friction_max": 0.7}, "mocap": {"position_sigma_m": 0.0005}}
    for k, val in over.items():
        section, _, key = k.partition("__")
        v.setdefault(section, {})[key] = val
    return v


def test_the_writer_round_trips_and_refuses_what_the_loader_would(tmp_path):
    p = tmp_path / "sim_robot.toml"
    p.write_text(sim_robot_toml(_values(), {"source": "a test", "command": 'morphogear identify --x "y"'},
                                {"servos.saturation_error_deg": "fitted"}))
    sr = load_sim_robot(p)
    assert math.degrees(sr.servo_saturation_error_rad) == pytest.approx(2.5)
    assert sr.backlash_joints == ("hip_yaw", "knee") and sr.frame_mass_share == (0.25, 0.07, 0.2)
    assert sr.com_offset_m == (0.004, -0.012)
    assert dict(sr.provenance)["command"] == 'morphogear identify --x "y"'
    assert "# fitted" in p.read_text()
    for over, key in (({"floor__friction_min": 0.9}, "floor.friction_min"),
                      ({"mass__motors_share": 0.6, "mass__arms_share": 0.3}, "mass"),
                      ({"mass__battery_share": 0.0}, "mass.com_offset_m"),
                      ({"mass__com_offset_m": [0.2, 0.0]}, "mass.com_offset_m[0]")):
        p.write_text(sim_robot_toml(_values(**over), {"source": "x"}))
        with pytest.raises(ParamsError) as exc:
            load_sim_robot(p)
        assert exc.value.key == key
    with pytest.raises(ParamsError, match="unknown key"):
        sim_robot_toml(_values(servos__stiffness=1.0), {"source": "x"})


@pytest.mark.parametrize("path", sorted((BUNDLED.parents[2] / "morphogear/examples/sim_robots").glob("*.toml")),
                         ids=lambda p: p.name)
def test_every_example_robot_loads_and_names_where_it_came_from(path):
    sr = load_sim_robot(path)
    assert dict(sr.provenance)["source"]


def test_the_patchy_grip_is_optional_and_checked(tmp_path):
    p = tmp_path / "sim_robot.toml"
    p.write_text(sim_robot_toml(_values(), {"source": "x"}))
    assert "friction_patch_sigma" not in p.read_text() and load_sim_robot(p).friction_patch_sigma == 0.0
    p.write_text(sim_robot_toml(_values(floor__friction_patch_sigma=0.25), {"source": "x"}))
    assert load_sim_robot(p).friction_patch_sigma == 0.25
    p.write_text(sim_robot_toml(_values(floor__friction_patch_sigma=3.0), {"source": "x"}))
    with pytest.raises(ParamsError) as exc:
        load_sim_robot(p)
    assert exc.value.key == "floor.friction_patch_sigma" and "outside the allowed range" in str(exc.value)


def test_the_placement_heading_spread_is_optional_and_checked(tmp_path):
    p = tmp_path / "sim_robot.toml"
    p.write_text(sim_robot_toml(_values(), {"source": "x"}))
    assert "[placement]" not in p.read_text()
    assert math.degrees(load_sim_robot(p).placement_yaw_sigma_rad) == pytest.approx(PLACEMENT_YAW_SIGMA_DEG)
    p.write_text(sim_robot_toml(_values(placement__yaw_sigma_deg=1.75), {"source": "x"}))
    assert "[placement]" in p.read_text()
    assert math.degrees(load_sim_robot(p).placement_yaw_sigma_rad) == pytest.approx(1.75)
    for text, key, why in (("[placement]\nyaw_sigma_deg = 12.0\n", "placement.yaw_sigma_deg", "outside the allowed range"),
                           ("[placement]\nyaw_sigma_deg = 1.0\nnorth_sigma_m = 0.003\n", "placement.north_sigma_m",
                            "unknown key"),
                           ("[placements]\nyaw_sigma_deg = 1.0\n", "placements", "unknown section")):
        p.write_text(sim_robot_toml(_values(), {"source": "x"}) + text)
        with pytest.raises(ParamsError) as exc:
            load_sim_robot(p)
        assert exc.value.key == key and why in str(exc.value), (text, exc.value)
    p.write_text("placement = 2.0\n" + sim_robot_toml(_values(), {"source": "x"}))    # a key, not a table
    with pytest.raises(ParamsError) as exc:
        load_sim_robot(p)
    assert exc.value.key == "placement" and "expected a table" in str(exc.value)
    with pytest.raises(ParamsError) as exc:
        sim_robot_toml({**_values(), "placements": {"yaw_sigma_deg": 1.0}}, {"source": "x"})
    assert exc.value.key == "placements"


def test_gait_overrides_are_checked_like_the_file():
    gp = load_gait()
    out = gait_with_overrides(gp, {"trot.cycle_s": 3.0, "common.stop_lift_m": 0.03}, "spec.toml")
    assert out.trot.cycle_s == 3.0 and out.common.stop_lift_m == 0.03 and gp.trot.cycle_s != 3.0
    assert gait_with_overrides(gp, {"common.transition_s": 2.0}, "s").common.transition_s == 2.0
    for bad, key in (({"trot.cycle_ms": 3}, "gait.trot.cycle_ms"), ({"trot.cycle_s": 99.0}, "gait.trot.cycle_s"),
                     ({"walk.x": 1}, "gait.walk.x"), ({"trot.eq4_yaw": "sideways"}, "gait.trot.eq4_yaw")):
        with pytest.raises(ParamsError) as exc:
            gait_with_overrides(gp, bad, "spec.toml")
        assert exc.value.key == key and exc.value.path == "spec.toml"
