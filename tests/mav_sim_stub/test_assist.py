"""Rotor-assisted walking in lockstep: the FC stub and the gait engine on one MuJoCo world."""

from __future__ import annotations

import numpy as np
import pytest

from foundation.params import load_robot
from mav_sim_stub.experiment import ExperimentConfig, ExperimentError, run_trial
from modes.stabilise.assist import AssistError, AssistRamp, thrust_fraction

SHORT = dict(gaits=("canter",), distance_m=0.42, assist=(0.4,))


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


def test_assist_zero_is_the_paper_trial_and_assist_levels_the_canter():
    cfg = ExperimentConfig(**SHORT)
    plain = run_trial(cfg, "canter", 1)
    zero = run_trial(cfg, "canter", 1, assist=0.0)
    on = run_trial(cfg, "canter", 1, assist=0.4)
    # with the FC riding along disarmed, the trial is the paper protocol's, sample for sample
    assert zero.status == plain.status == "completed"
    np.testing.assert_array_equal(np.array(zero.trajectory_ne_m), np.array(plain.trajectory_ne_m))
    assert zero.energy["peak_thrust_weight_fraction"] == 0.0
    assert on.status == "completed", on.reason
    # the rotors carried part of the weight but never the whole of it
    assert 0.3 < on.energy["peak_thrust_weight_fraction"] < 0.8
    assert on.energy["fc_landed_throughout"] and not on.energy["fc_armed_at_end"]
    assert on.energy["attitude_targets_sent"] >= 20 * on.energy["walk_s"]      # 20 Hz stream
    assert on.energy["wh_per_m"] > 3 * zero.energy["wh_per_m"]
    # the FC's attitude hold takes most of the sway out (the full sweep in the README: ~4x)
    assert on.sway["rms_deg"] < zero.sway["rms_deg"] / 2.5
    assert on.progress_m > 0.3


def test_assist_config_is_checked():
    with pytest.raises(ExperimentError, match="outside"):
        ExperimentConfig(gaits=("canter",), assist=(0.9,))
    # closed loop and the right angle are legal with the rotors engaged
    ExperimentConfig(gaits=("trot",), path="right-angle", assist=(0.2,), closed_loop=True)
    ExperimentConfig(gaits=("trot",), assist=(0.4,), closed_loop=True, closed_loop_mode="steps")


def test_closed_loop_with_assist_runs_and_the_refusals_keep_their_reasons(tmp_path):
    import dataclasses

    from mav_sim_stub.experiment import run_comparison

    cfg = ExperimentConfig(**SHORT, closed_loop=True)
    on = run_trial(cfg, "canter_assisted", 1, assist=0.4)
    assert on.status == "completed", on.reason
    assert on.corrections >= 1                   # the follower steered while the rotors carried 0.4
    assert on.energy["fc_landed_throughout"] and not on.energy["fc_armed_at_end"]
    assert 0.3 < on.energy["mean_thrust_weight_fraction"] < 0.5
    assert on.sway["rms_deg"] < 1.2 and on.rmse_cm < 3.0
    # re-aimed steps declare the assist with every step (the straight-body canter needs it)
    steps = run_trial(dataclasses.replace(cfg, closed_loop_mode="steps"), "canter_assisted", 1, assist=0.4)
    assert steps.status == "completed", steps.reason
    assert steps.corrections >= 2 and steps.energy["fc_landed_throughout"]
    # the straight-body plan below its minimum share: refused by the gait engine, closed loop or not
    low = run_trial(cfg, "canter_assisted", 1, assist=0.2)
    assert low.status == "refused" and "at least 0.25 of the weight" in low.reason and low.rmse_cm is None
    # --compare has no assist sweep in it: refused before any trial, with the reason
    with pytest.raises(ExperimentError, match="no assist sweep"):
        run_comparison(cfg, tmp_path, ("open", "closed"))
    assert not any(tmp_path.iterdir())


def test_the_canter_plans_its_own_zigzag():
    from mav_sim_stub.experiment import experiment_gait_params, planned_path_error

    robot = load_robot()
    gp = experiment_gait_params(30.0)
    canter = planned_path_error("canter", 1.0, robot, gp)
    gallop = planned_path_error("gallop", 1.0, robot, gp)
    # each canter pair pushes the body along its own diagonal: 0..10 cm sideways by design
    assert 4.0 < canter["rmse_cm"] < 5.5 and 9.0 < canter["max_error_cm"] < 11.0
    assert gallop["rmse_cm"] < 0.5


def test_command_line_assist_sweep_writes_table_and_plot(tmp_path, capsys):
    import argparse
    import json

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
    assert s0["refused"] == 1 and s0["completed"] == 0 and "at least 0.25" in s0["refused_reason"]
    assert s3["completed"] == 1 and s3["refused"] == 0
    assert straight["planned"]["max_error_cm"] < 1e-6 < res["planned"]["max_error_cm"]
    md = (tmp_path / "results.md").read_text()
    assert "Rotor-assisted canter" in md and "paper (unassisted, Table II) | 6.2 | 21.1" in md
    assert "## canter: the plans side by side" in md and "| 0.30 | " in md and "refused" in md
    assert (tmp_path / res["plot"]).stat().st_size > 10_000 and straight["plot"] == res["plot"]
    # a fraction above params_data/assist.toml's max is refused with the reason, before any trial
    bad = p.parse_args(["experiment", "--gait", "canter", "--assist", "0.9", "--out", str(tmp_path)])
    assert bad.func(bad) == 2
    assert "outside" in capsys.readouterr().err


def test_straight_canter_in_the_physics_refused_below_the_minimum_and_straighter_above():
    cfg = ExperimentConfig(**SHORT)
    refused = run_trial(cfg, "canter_assisted", 1, assist=0.2)
    assert refused.status == "refused" and "at least 0.25 of the weight" in refused.reason
    zigzag = run_trial(cfg, "canter", 1, assist=0.4)
    straight = run_trial(cfg, "canter_assisted", 1, assist=0.4)
    assert straight.status == "completed", straight.reason
    # same trial (seeds, placement, floor), same assist: the straight plan keeps nearer the line
    assert straight.start_ne_m == zigzag.start_ne_m and straight.friction == zigzag.friction
    assert straight.rmse_cm < zigzag.rmse_cm / 1.5 and straight.max_error_cm < zigzag.max_error_cm
    assert straight.energy["fc_landed_throughout"] and straight.energy["peak_thrust_weight_fraction"] < 0.8


def test_straight_canter_without_rotors_sways_which_is_why_it_needs_them():
    """The research override (the sweep behind the minimum): on the legs alone the plan walks
    but the body rocks about the two-foot line far more than with the attitude hold."""
    cfg = ExperimentConfig(**SHORT, straight_canter_min_override=0.0)
    alone = run_trial(cfg, "canter_assisted", 1, assist=0.0)
    held = run_trial(cfg, "canter_assisted", 1, assist=0.4)
    assert alone.status == held.status == "completed"
    assert alone.sway["rms_deg"] > 2.5 * held.sway["rms_deg"]
    assert alone.max_tilt_deg > 2 * held.max_tilt_deg
    with pytest.raises(ExperimentError, match="straight_canter_min_override"):
        ExperimentConfig(**SHORT, straight_canter_min_override=1.5)


def test_command_line_closed_loop_assist_on_the_right_angle(tmp_path, capsys):
    import argparse
    import json

    from morphogear.commands import experiment_cmd

    p = argparse.ArgumentParser()
    experiment_cmd.register(p.add_subparsers())
    args = p.parse_args(["experiment", "--gait", "trot", "--path", "right-angle", "--steps", "1", "--assist", "0.4",
                         "--closed-loop", "--trials", "1", "--out", str(tmp_path)])
    assert args.func(args) == 0
    assert "[trot assist 0.40] trial 1/1: RMSE" in capsys.readouterr().out
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["config"]["closed_loop"] and res["config"]["path"] == "right-angle"
    (run,) = res["assist"]
    zero, on = (row["trials"][0] for row in run["levels"])
    assert zero["status"] == on["status"] == "completed" and on["corrections"] >= 1
    assert on["energy"]["wh_per_m"] > 3 * zero["energy"]["wh_per_m"]
    md = (tmp_path / "results.md").read_text()
    assert "Rotor-assisted trot (trot), right angle, closed loop" in md
    assert "paper (unassisted, Table IV) | 7.0 | 20.7" in md and "| target (issue 7) | <= 1.5 |" in md
    bad = p.parse_args(["experiment", "--gait", "trot", "--assist", "0.4", "--compare", "open,closed",
                        "--out", str(tmp_path / "cmp")])
    assert bad.func(bad) == 2 and "name the assisted variants" in capsys.readouterr().err


def test_compare_with_an_assisted_variant_puts_sway_and_energy_beside_the_others(tmp_path):
    import json

    from mav_sim_stub.experiment import run_comparison, split_variant

    assert split_variant("closed-odometry-assist0.4") == ("closed-odometry", 0.4)
    assert split_variant("closed") == ("closed", None)
    cfg = ExperimentConfig(gaits=("trot",), distance_m=0.42, trials=1)
    with pytest.raises(ExperimentError, match="outside"):
        run_comparison(cfg, tmp_path / "bad", ("closed", "closed-assist0.9"))
    with pytest.raises(ExperimentError, match="unknown variant"):
        run_comparison(cfg, tmp_path / "bad", ("closed", "shut-assist0.4"))
    comp = run_comparison(cfg, tmp_path, ("closed", "closed-assist0.4"), log=lambda s: None)
    plain, held = comp["variants"]
    assert plain["walk_assist"] == 0.0 and held["walk_assist"] == 0.4      # the FC rides along in both
    assert held["label"] == "closed loop, mocap, rotor assist 0.4"
    p, h = plain["runs"][0]["overall"], held["runs"][0]["overall"]
    assert p["completed"] == h["completed"] == 1
    assert h["sway_rms_deg"] < p["sway_rms_deg"] / 2 and h["wh_per_m"] > 3 * p["wh_per_m"]
    md = (tmp_path / "results.md").read_text()
    assert "| closed loop, mocap, rotor assist 0.4 |" in md and "energy, Wh/m |" in md
    assert json.loads((tmp_path / "results.json").read_text())["variants"][1]["variant"] == "closed-assist0.4"
