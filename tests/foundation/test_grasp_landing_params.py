"""grasp.toml, landing.toml and the gripper's geometry in robot.toml: defaults load, and bad
files are refused naming the file and the key."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import pytest

from foundation.grasp_params import load_grasp, load_landing
from foundation.params import ParamsError, default_params_dir, load_robot


@pytest.fixture
def params_copy(tmp_path):
    d = tmp_path / "params"
    shutil.copytree(default_params_dir(), d)
    return d


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new, 1))


def test_the_bundled_files_load_with_their_units_turned_to_si():
    g = load_grasp()
    assert math.degrees(g.detect.min_short_rad) == pytest.approx(3.5)
    assert g.detect.closed_tolerance_rad < g.detect.min_short_rad
    assert g.squeeze_rad < g.detect.min_short_rad
    assert g.max_payload_kg == 0.5 and g.max_hover_throttle == 0.6875
    land = load_landing()
    assert land.foot_drop_m == (0.02, 0.02, 0.02, 0.02) and land.confirm_reads == 3
    grip = load_robot().gripper
    # the fingertips meet at closed: pivot offset less half a finger = length * sin(-closed)
    assert grip.finger_length_m * math.sin(-grip.finger_closed_rad) == pytest.approx(grip.finger_pivot_m - 0.004, abs=1e-4)
    assert grip.finger_ratio == pytest.approx(math.radians(90 + 23.58) / math.radians(80))


@pytest.mark.parametrize("old,new,key,words", [
    ("min_short_deg = 3.5", "min_short_rad = 0.06", "detect.min_short_rad", "wrong unit"),
    ("squeeze_deg = 3.0", "squeeze_deg = 4.0", "hold.squeeze_deg", "below detect.min_short_deg"),
    ("closed_tolerance_deg = 2.0", "closed_tolerance_deg = 4.0", "detect.closed_tolerance_deg", "below"),
    ("release_load_fraction = 0.35", "release_load_fraction = 0.8", "detect.release_load_fraction", "below"),
    ("max_payload_kg = 0.5", "max_payload_kg = -1", "carry.max_payload_kg", "outside the allowed range"),
    ("[carry]", "[cary]", "cary", "unknown section"),
])
def test_a_bad_grasp_file_names_the_file_and_the_key(params_copy, old, new, key, words):
    path = params_copy / "grasp.toml"
    _edit(path, old, new)
    with pytest.raises(ParamsError) as info:
        load_grasp(path)
    assert info.value.path == str(path) and info.value.key == key
    assert words in str(info.value)


@pytest.mark.parametrize("old,new,key,words", [
    ("foot_drop_m = [0.02, 0.02, 0.02, 0.02]", "foot_drop_m = [0.02, 0.02, 0.02]", "preshape.foot_drop_m",
     "list of 4"),
    ("foot_drop_m = [0.02, 0.02, 0.02, 0.02]", "foot_drop_m = [0.02, 0.02, 0.5, 0.02]", "preshape.foot_drop_m[2]",
     "outside"),
    ("confirm_reads = 3", "confirm_reads = 1.5", "touchdown.confirm_reads", "whole number"),
    ("passes = 3", "# passes = 3", "level.passes", "missing key"),
])
def test_a_bad_landing_file_names_the_file_and_the_key(params_copy, old, new, key, words):
    path = params_copy / "landing.toml"
    _edit(path, old, new)
    with pytest.raises(ParamsError) as info:
        load_landing(path)
    assert info.value.path == str(path) and info.value.key == key
    assert words in str(info.value)


def test_fingers_that_open_as_the_servo_closes_are_refused(params_copy):
    path = params_copy / "robot.toml"
    _edit(path, "finger_closed_deg = -23.58", "finger_closed_deg = 100.0")
    with pytest.raises(ParamsError) as info:
        load_robot(path)
    assert info.value.key == "gripper.finger_closed_deg"
