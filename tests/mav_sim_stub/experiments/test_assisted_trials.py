"""Rotor-assisted walking in lockstep: ROTOR_ASSIST to the companion, which sets the FC stub's
params, switches it to GUIDED_NOGPS, arms, spins up, walks, spins down and disarms."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from mav_sim_stub.experiments import (
    ExperimentConfig,
    ExperimentError,
    run_comparison,
    run_trial,
    split_variant,
)

SHORT = dict(gaits=("canter",), distance_m=0.42)


def test_assist_zero_is_the_plain_trial_and_assist_levels_the_canter():
    cfg = ExperimentConfig(**SHORT)
    plain = run_trial(cfg, "canter", 1)
    zero = run_trial(cfg, "canter", 1, assist=0.0)
    on = run_trial(cfg, "canter", 1, assist=0.4)
    # the meters see, they do not act: with the rotors off the trial is the plain one, sample for sample
    assert zero.status == plain.status == "completed"
    np.testing.assert_array_equal(np.array(zero.trajectory_ne_m), np.array(plain.trajectory_ne_m))
    assert zero.energy["peak_thrust_weight_fraction"] == 0.0 and zero.energy["attitude_targets_sent"] == 0
    assert on.status == "completed", on.reason
    # the rotors carried part of the weight but never the whole of it, and the FC never lifted off
    assert 0.3 < on.energy["peak_thrust_weight_fraction"] < 0.8
    assert on.energy["fc_landed_throughout"] and not on.energy["fc_armed_at_end"]
    assert on.energy["attitude_targets_sent"] >= 20 * on.energy["walk_s"]      # 20 Hz stream
    assert on.energy["wh_per_m"] > 3 * zero.energy["wh_per_m"]
    # the FC's attitude hold takes more than half of the sway out
    assert on.sway["rms_deg"] < zero.sway["rms_deg"] / 2
    assert on.progress_m > 0.3


def test_the_companion_refuses_an_assist_above_its_limit_with_the_reason():
    t = run_trial(ExperimentConfig(**SHORT), "canter", 1, assist=0.9)
    assert t.status == "refused" and "above the limit" in t.reason and t.rmse_cm is None


def test_straight_canter_refused_below_the_minimum_and_straighter_above():
    cfg = ExperimentConfig(**SHORT)
    refused = run_trial(cfg, "canter_assisted", 1, assist=0.2)
    assert refused.status == "refused" and "0.25" in refused.reason
    zigzag = run_trial(cfg, "canter", 1, assist=0.4)
    straight = run_trial(cfg, "canter_assisted", 1, assist=0.4)
    assert straight.status == "completed", straight.reason
    # same trial (seeds, placement, floor), same assist: the straight plan keeps nearer the line
    assert straight.start_ne_m == zigzag.start_ne_m and straight.friction == zigzag.friction
    assert straight.rmse_cm < zigzag.rmse_cm / 1.5 and straight.max_error_cm < zigzag.max_error_cm
    assert straight.energy["fc_landed_throughout"] and straight.energy["peak_thrust_weight_fraction"] < 0.8


def test_command_line_assist_sweep_writes_table_and_plot(tmp_path, capsys):
    from morphogear.commands import experiment_cmd

    p = argparse.ArgumentParser()
    experiment_cmd.register(p.add_subparsers())
    args = p.parse_args(["experiment", "--gait", "canter", "--assist", "0.3", "--trials", "1",
                         "--distance", "0.25", "--out", str(tmp_path)])
    assert args.func(args) == 0
    printed = capsys.readouterr().out
    assert "[canter assist 0.00] trial 1/1" in printed and "[canter assist 0.30] trial 1/1" in printed
    assert "[canter_assisted assist 0.30] trial 1/1: RMSE" in printed
    runs = json.loads((tmp_path / "results.json").read_text())["assist"]
    res, straight = runs
    assert [row["assist"] for row in res["levels"]] == [0.0, 0.3]       # 0 added as the baseline
    on = res["levels"][1]["summary"]
    assert on["completed"] == 1 and on["wh_per_m"] > res["levels"][0]["summary"]["wh_per_m"]
    # the straight-body plan on the same trials: refused unassisted (with the reason), walks at 0.3
    assert straight["gait"] == "canter_assisted" and straight["base_gait"] == "canter"
    s0, s3 = (row["summary"] for row in straight["levels"])
    assert s0["refused"] == 1 and s0["completed"] == 0 and "0.25" in s0["refused_reason"]
    assert s3["completed"] == 1 and s3["refused"] == 0
    assert straight["planned"]["max_error_cm"] < 1e-6 < res["planned"]["max_error_cm"]
    md = (tmp_path / "results.md").read_text()
    assert "Rotor-assisted canter" in md and "paper (unassisted, Table II) | 6.2 | 21.1" in md
    assert "## canter: the plans side by side" in md and "| 0.30 | " in md and "refused" in md
    assert (tmp_path / res["plot"]).stat().st_size > 10_000 and straight["plot"] == res["plot"]
    bad = p.parse_args(["experiment", "--gait", "canter", "--assist", "1.5", "--out", str(tmp_path)])
    assert bad.func(bad) == 2
    assert "outside" in capsys.readouterr().err


def test_compare_with_an_assisted_variant_puts_sway_and_energy_beside_the_others(tmp_path):
    assert split_variant("closed-odometry-assist0.4") == ("closed-odometry", 0.4)
    assert split_variant("closed") == ("closed", None)
    cfg = ExperimentConfig(gaits=("trot",), distance_m=0.42, trials=1)
    with pytest.raises(ExperimentError, match="unknown variant"):
        run_comparison(cfg, tmp_path / "bad", ("closed", "shut-assist0.4"))
    comp = run_comparison(cfg, tmp_path, ("closed", "closed-assist0.4"), log=lambda s: None)
    plain, held = comp["variants"]
    assert plain["walk_assist"] == 0.0 and held["walk_assist"] == 0.4
    assert held["label"] == "closed loop, mocap, rotor assist 0.4"
    p, h = plain["runs"][0]["overall"], held["runs"][0]["overall"]
    assert p["completed"] == h["completed"] == 1
    assert h["sway_rms_deg"] < p["sway_rms_deg"] / 2 and h["wh_per_m"] > 3 * p["wh_per_m"]
    md = (tmp_path / "results.md").read_text()
    assert "| closed loop, mocap, rotor assist 0.4 |" in md and "energy, Wh/m |" in md
    assert json.loads((tmp_path / "results.json").read_text())["variants"][1]["variant"] == "closed-assist0.4"
