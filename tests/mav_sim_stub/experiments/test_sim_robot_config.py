"""The experiments' default robot is the params folder's sim_robot.toml, and a configuration
says which robot it simulates."""

from __future__ import annotations

import dataclasses
import math
import re
import shutil

import pytest

from foundation.params import bundled_params_dir
from foundation.sim_robot_params import load_sim_robot
from mav_sim_stub.experiments import ExperimentConfig, ExperimentError
from mav_sim_stub.experiments.config import sim_robot_fields


def test_defaults_come_from_the_params_folders_sim_robot(tmp_path, monkeypatch):
    for p in bundled_params_dir().iterdir():
        shutil.copyfile(p, tmp_path / p.name)
    text = (tmp_path / "sim_robot.toml").read_text()
    sr0 = load_sim_robot(tmp_path / "sim_robot.toml")
    sat0 = math.degrees(sr0.servo_saturation_error_rad)
    text = re.sub(r"(?m)^saturation_error_deg = .*$", "saturation_error_deg = 2.75", text)
    (tmp_path / "sim_robot.toml").write_text(text.replace('source = "', 'source = "a copy: ', 1))
    monkeypatch.setenv("MORPHOGEAR_PARAMS", str(tmp_path))
    cfg = ExperimentConfig()
    assert cfg.servo_saturation_error_deg == 2.75
    assert cfg.sim_robot_path == str(tmp_path / "sim_robot.toml")
    assert "a copy: " in cfg.sim_robot_label() and "changed here" not in cfg.sim_robot_label()
    assert cfg.error_model().saturation_error_rad == pytest.approx(math.radians(2.75))
    other = dataclasses.replace(cfg, backlash_deg=1.5)
    assert "changed here: backlash_deg 1.5 (file:" in other.sim_robot_label()
    # a configuration made for another robot carries that robot's values
    mine = ExperimentConfig.for_sim_robot(sr0, trials=2)
    assert mine.servo_saturation_error_deg == pytest.approx(sat0) and mine.trials == 2
    assert sim_robot_fields(sr0)["friction_range"] == (sr0.friction_min, sr0.friction_max)


@pytest.mark.parametrize("kw, words", [
    ({"servo_saturation_error_deg": 0.0}, "servo_saturation_error_deg"),
    ({"servo_damping_ratio": -1.0}, "servo_damping_ratio"),
    ({"frame_mass_share": (0.5, 0.4, 0.2)}, "frame_mass_share"),
    ({"backlash_joints": ("elbow",)}, "backlash_joints"),
    ({"backlash_spread": 1.0}, "backlash_spread"),
    ({"mocap_position_sigma_m": -0.001}, "mocap_position_sigma_m"),
    ({"friction_range": (0.9,)}, "friction_range"),
    ({"friction_patch_sigma": -0.1}, "friction_patch_sigma"),
    ({"friction_patch_sigma": float("nan")}, "friction_patch_sigma"),
    ({"placement_yaw_sigma_deg": -0.5}, "placement_yaw_sigma_deg"),
    ({"placement_yaw_sigma_deg": 11.0}, "placement_yaw_sigma_deg"),
    ({"com_offset_m": (0.01,)}, "com_offset_m"),
    ({"com_offset_m": (0.0, 0.2)}, "within"),
    ({"com_offset_m": (0.01, 0.0), "frame_mass_share": (0.25, 0.07, 0.0)}, "needs a battery"),
])
def test_bad_robot_values_are_refused(kw, words):
    with pytest.raises(ExperimentError, match=words):
        ExperimentConfig(**kw)
