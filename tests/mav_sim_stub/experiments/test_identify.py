"""System identification: the score, the candidates' configurations, a small fit that runs the
whole way (fit, rate check, held-out prediction, report, params file) and resumes from its files."""

from __future__ import annotations

import argparse
import json
import math

import pytest

from foundation.sim_robot_params import load_sim_robot, sim_robot_toml
from mav_sim_stub.experiments import PAPER, ExperimentConfig, ExperimentError
from mav_sim_stub.experiments.config import sim_robot_fields
from mav_sim_stub.experiments.identify import (
    MISSING_CM,
    MISSING_DISTANCE_FRACTION,
    PARAMETERS,
    IdentifyConfig,
    candidate_kw,
    distance_score,
    max_over_rmse,
    score,
    sim_robot_values,
    table_score,
)

TROT = [tuple(x) for x in PAPER[("straight", "trot")]["trials"]]


def test_the_score_is_zero_on_the_papers_trials_in_any_order_and_grows_with_the_mismatch():
    assert table_score(TROT, TROT) == 0.0
    assert table_score(list(reversed(TROT)), TROT) == 0.0                 # distributions, not trial by trial
    doubled = [(r * 2, m * 2) for r, m in TROT]
    # every quantile off by a factor 2 in both columns: 2 * ln(2)^2
    assert table_score(doubled, TROT) == pytest.approx(2 * math.log(2) ** 2)
    assert table_score([(r * 3, m) for r, m in TROT], TROT) > table_score([(r * 1.5, m) for r, m in TROT], TROT) > 0
    # a trial without figures counts as MISSING_CM in both columns
    with_miss = TROT[:-1] + [(None, None)]
    assert table_score(with_miss, TROT) > table_score(TROT[:-1] + [(30.0, 30.0)], TROT)
    assert MISSING_CM == 100.0
    # another number of trials: compared at the paper's quantiles
    assert table_score(TROT + TROT, TROT) == pytest.approx(0.0, abs=1e-2)


def _fig(walked, commanded=1.0, pairs=None):
    pairs = pairs or TROT[:len(walked)]
    return {"per_trial": pairs, "progress_m": list(walked), "commanded_m": [commanded] * len(walked)}


def test_the_distance_term_is_zero_on_full_walks_and_grows_with_the_shortfall():
    assert distance_score(_fig([1.0] * 7)) == 0.0
    assert distance_score(_fig([0.5] * 7)) == pytest.approx(math.log(0.5) ** 2)
    assert distance_score(_fig([0.9] * 7)) < distance_score(_fig([0.7] * 7)) < distance_score(_fig([0.5] * 7))
    assert distance_score(_fig([0.21] * 3, commanded=0.42)) == pytest.approx(math.log(0.5) ** 2)
    # a trial without figures (fell, refused: no distance commanded on record) counts as a tenth of it
    missing = {"per_trial": TROT[:6] + [(None, None)], "progress_m": [1.0] * 6 + [0.0], "commanded_m": [1.0] * 6 + [0.0]}
    assert distance_score(missing) == pytest.approx(math.log(MISSING_DISTANCE_FRACTION) ** 2 / 7)
    # walking backwards is no better than the missing floor
    assert distance_score(_fig([-0.3] * 7)) == pytest.approx(math.log(MISSING_DISTANCE_FRACTION) ** 2)


def test_the_score_adds_the_distance_term_by_its_weight():
    table = ("straight", "trot")
    figs = {(table, 0): _fig([0.5] * 7, pairs=[(r * 2, m * 2) for r, m in TROT])}
    errors_only, _ = score(figs, [table], [0])
    assert errors_only == pytest.approx(2 * math.log(2) ** 2)
    assert score(figs, [table], [0], 0.0)[0] == errors_only
    weighted, parts = score(figs, [table], [0], 2.0)
    assert weighted == pytest.approx(errors_only + 2.0 * math.log(0.5) ** 2)
    assert parts == {"straight/trot/0": weighted}


def test_candidates_set_the_config_fields_the_parameters_name():
    start = ExperimentConfig()
    kw = candidate_kw({"friction_range": start.friction_range, "frame_mass_share": (0.25, 0.07, 0.17),
                       "com_offset_m": (0.0, 0.0)},
                      {"friction_mid": 0.55, "battery_share": 0.2, "servo_saturation_error_deg": 2.5,
                       "com_right_m": 0.025})
    half = 0.5 * (start.friction_range[1] - start.friction_range[0])
    assert kw["friction_range"] == pytest.approx((0.55 - half, 0.55 + half), abs=1e-6)   # written to 6 digits
    assert kw["frame_mass_share"] == (0.25, 0.07, 0.2)
    cfg = ExperimentConfig(**kw)
    assert cfg.servo_saturation_error_deg == 2.5
    assert PARAMETERS["friction_mid"].read(cfg) == pytest.approx(0.55)
    assert PARAMETERS["battery_share"].read(cfg) == 0.2
    assert kw["com_offset_m"] == (0.0, 0.025) and PARAMETERS["com_right_m"].read(cfg) == 0.025
    assert PARAMETERS["com_forward_m"].read(cfg) == 0.0
    patchy = ExperimentConfig(**candidate_kw({}, {"friction_patch_sigma": 0.2}))
    assert patchy.friction_patch_sigma == 0.2 and PARAMETERS["friction_patch_sigma"].read(patchy) == 0.2
    turned = ExperimentConfig(**candidate_kw({}, {"placement_yaw_sigma_deg": 1.5}))
    assert turned.placement_yaw_sigma_deg == 1.5 and PARAMETERS["placement_yaw_sigma_deg"].read(turned) == 1.5
    for p in PARAMETERS.values():
        assert p.low < p.high and p.why


def test_the_trials_friction_spread_is_fitted_about_the_middle_in_either_order():
    start = {"friction_range": (1.0, 1.3)}
    # the middle alone keeps the start's spread in friction units
    assert candidate_kw(start, {"friction_mid": 0.6})["friction_range"] == pytest.approx((0.45, 0.75))
    # the spread alone keeps the start's middle
    assert candidate_kw(start, {"friction_trial_spread": 0.4})["friction_range"] == pytest.approx((0.69, 1.61))
    # both: the middle and the spread are the candidate's, whichever the fit names first
    a = candidate_kw(start, {"friction_trial_spread": 0.5, "friction_mid": 0.8})["friction_range"]
    b = candidate_kw(start, {"friction_mid": 0.8, "friction_trial_spread": 0.5})["friction_range"]
    assert a == b == pytest.approx((0.4, 1.2))
    cfg = ExperimentConfig(**candidate_kw(start, {"friction_mid": 0.8, "friction_trial_spread": 0.5}))
    assert PARAMETERS["friction_trial_spread"].read(cfg) == pytest.approx(0.5)
    assert PARAMETERS["friction_mid"].read(cfg) == pytest.approx(0.8)
    # with no range given, the default robot's middle
    default = ExperimentConfig().friction_range
    assert ExperimentConfig(**candidate_kw({}, {"friction_trial_spread": 0.3})).friction_range == pytest.approx(
        (0.5 * sum(default) * 0.7, 0.5 * sum(default) * 1.3))
    # the widest spread at the lowest middle still draws a positive friction
    lo, _ = candidate_kw(start, {"friction_mid": PARAMETERS["friction_mid"].low,
                                 "friction_trial_spread": PARAMETERS["friction_trial_spread"].high})["friction_range"]
    assert lo > 0


@pytest.mark.parametrize("kw, words", [
    ({"fit": ("servo_stiffness",)}, "fit: expected distinct names"),
    ({"fit": ("backlash_deg", "backlash_deg")}, "distinct"),
    ({"candidates": 0}, "candidates"),
    ({"candidates": 3, "startup": 4}, "startup"),
    ({"fit_seeds": ()}, "fit_seeds"),
    ({"fit_tables": ("I", "V")}, "fit_tables: expected distinct numerals"),
    ({"fit_tables": ()}, "fit_tables"),
    ({"fit_tables": ("I", "I")}, "fit_tables"),
    ({"fit_tables": ("I", "II", "III", "IV")}, "hold out at least one"),
    ({"distance_weight": -1.0}, "distance_weight"),
    ({"walk_axis": "sideways"}, "walk_axis"),
    ({"distance_weight": float("nan")}, "distance_weight"),
    ({"recheck": -1}, "recheck"),
    ({"candidates": 2, "startup": 1, "recheck": 3}, "recheck"),
    ({"recheck": 2, "fit_physics_hz": None}, "already runs at it"),
])
def test_bad_identify_settings_are_refused(kw, words):
    with pytest.raises(ExperimentError, match=words):
        IdentifyConfig(**kw)


def test_the_fitted_tables_are_the_numerals_given_and_the_rest_are_held_out_in_the_papers_order():
    default = IdentifyConfig()
    assert default.fitted_tables == (("straight", "trot"), ("straight", "canter"))
    assert default.held_out_tables == (("straight", "gallop"), ("right-angle", "trot"))
    c = IdentifyConfig(fit_tables=("IV", "I"))
    assert c.fitted_tables == (("straight", "trot"), ("right-angle", "trot"))
    assert c.held_out_tables == (("straight", "canter"), ("straight", "gallop"))


@pytest.fixture(scope="module")
def small_fit(tmp_path_factory):
    from morphogear.commands import identify_cmd

    out = tmp_path_factory.mktemp("identify")
    p = argparse.ArgumentParser()
    identify_cmd.register(p.add_subparsers())
    argv = ["identify", "--out", str(out), "--candidates", "2", "--startup", "1", "--trials", "1",
            "--distance", "0.42", "--steps", "1", "--fit-seeds", "0", "--predict-seeds", "0,1",
            "--fit", "servo_saturation_error_deg,friction_mid", "--fit-tables", "i,IV", "--bootstrap", "20",
            "--distance-weight", "0.5", "--walk-axis", "paper", "--recheck", "2", "--workers", "2", "--no-progress"]
    args = p.parse_args(argv)
    assert args.func(args) == 0
    return out, p, argv


def test_a_small_fit_runs_the_whole_way(small_fit):
    out, _, _ = small_fit
    res = json.loads((out / "results.json").read_text())
    assert [c["index"] for c in res["candidates"]] == [1, 2]
    # the first candidate is the starting robot
    start = load_sim_robot()
    assert res["candidates"][0]["values"]["servo_saturation_error_deg"] == pytest.approx(
        math.degrees(start.servo_saturation_error_rad))
    # --recheck 2: both candidates walked again at the prediction's rate; the best there is the fit's
    rechecked = {r["index"]: r for r in res["recheck"]}
    assert set(rechecked) == {1, 2}
    assert all(r["score"] == res["candidates"][r["index"] - 1]["score"] for r in res["recheck"])
    chosen = min(res["recheck"], key=lambda r: r["score_predict_rate"])
    assert res["best"]["index"] == chosen["index"]
    assert res["rate_check"]["score_predict_rate"] == chosen["score_predict_rate"]     # the same trials
    assert set(res["prediction"]) == {"straight/trot", "straight/canter", "straight/gallop", "right-angle/trot"}
    held = {k for k, v in res["prediction"].items() if v["held_out"]}
    assert held == {"straight/canter", "straight/gallop"}        # --fit-tables i,IV
    for p in res["prediction"].values():
        assert [q["seed"] for q in p["per_seed"]] == [0, 1]
        lo, hi = p["bootstrap95"]["rmse_cm"]
        assert lo <= p["rmse_cm"]["mean"] <= hi
        assert p["within_target"] == all(abs(r) <= 0.25 for r in p["relative_error"].values())
    rc = res["rate_check"]["rows"]
    assert {r["table"] for r in rc} == {"straight/trot", "right-angle/trot"}
    assert all(set(c["figures"]) == {"straight/trot", "right-angle/trot"} for c in res["candidates"])
    # the distance walked is on record by table and seed, and the score is weighted with it
    for c in res["candidates"]:
        assert set(c["walked_fraction"]) == {"straight/trot", "right-angle/trot"}
        assert all(0.3 < x < 1.3 for v in c["walked_fraction"].values() for x in v)
    assert res["config"]["distance_weight"] == 0.5 and res["config"]["walk_axis"] == "paper"
    # the fitted robot is written as params, with where it came from, and reads back
    sr = load_sim_robot(out / "sim_robot.toml")
    prov = dict(sr.provenance)
    assert prov["command"].startswith("morphogear identify --fit servo_saturation_error_deg,friction_mid "
                                      "--fit-tables I,IV --distance-weight 0.5 --walk-axis paper --recheck 2 ")
    assert "Tables I, IV fitted, II, III held out" in prov["source"]
    assert prov["commit"] and prov["date_utc"].endswith("Z") and "identified" in prov["source"]
    best = res["best"]["values"]
    assert math.degrees(sr.servo_saturation_error_rad) == pytest.approx(best["servo_saturation_error_deg"], rel=1e-5)
    assert 0.5 * (sr.friction_min + sr.friction_max) == pytest.approx(best["friction_mid"], rel=1e-5)
    md = (out / "results.md").read_text()
    assert prov["command"] in md and "Predicted against measured" in md and "held out" in md
    assert "The recheck at the prediction's rate" in md
    assert "plus 0.5 x the mean squared log of each trial's distance walked" in md
    assert "The trot and the gallop walk along a leg's axis" in md
    assert md.startswith("# The simulated robot identified against the paper's Tables I and IV")
    assert "right-angle trot RMSE / max by seed" in md and "canter RMSE / max by seed" not in md
    assert (out / "identify.png").stat().st_size > 5_000


def test_a_rerun_resumes_from_the_trial_files(small_fit, capsys):
    out, p, argv = small_fit
    before = json.loads((out / "results.json").read_text())
    args = p.parse_args(argv)
    assert args.func(args) == 0
    printed = capsys.readouterr().out
    after = json.loads((out / "results.json").read_text())
    assert "(0 run, 2 on file)" in printed               # every candidate's trials were on file
    assert [c["values"] for c in after["candidates"]] == [c["values"] for c in before["candidates"]]
    assert after["best"]["score"] == before["best"]["score"]
    assert (after["trials_run"], after["trials_on_file"]) == (0, before["trials_run"] + before["trials_on_file"])


def test_the_start_robot_is_read_from_start_and_a_bad_one_is_refused(tmp_path, capsys):
    from morphogear.commands import identify_cmd

    p = argparse.ArgumentParser()
    identify_cmd.register(p.add_subparsers())
    bad = tmp_path / "robot.toml"
    bad.write_text("version = 1\n[joints]\nbacklash_deg = -1.0\n")
    args = p.parse_args(["identify", "--out", str(tmp_path / "out"), "--start", str(bad)])
    assert args.func(args) == 2
    err = capsys.readouterr().err
    assert "robot.toml" in err
    assert not (tmp_path / "out").exists()              # refused before anything ran
    assert identify_cmd.command_line(args).endswith(f"--start {bad}")


def test_the_identified_robots_file_carries_the_patchy_grip_when_there_is_one(tmp_path):
    fields = sim_robot_fields(load_sim_robot())
    p = tmp_path / "sim_robot.toml"
    for sigma in (0.0, 0.35):
        p.write_text(sim_robot_toml(sim_robot_values({**fields, "friction_patch_sigma": sigma}), {"source": "a test"}))
        assert ("friction_patch_sigma" in p.read_text()) == (sigma > 0)
        assert sim_robot_fields(load_sim_robot(p))["friction_patch_sigma"] == sigma
    p.write_text(sim_robot_toml(sim_robot_values({**fields, "placement_yaw_sigma_deg": 1.25}), {"source": "a test"}))
    assert sim_robot_fields(load_sim_robot(p))["placement_yaw_sigma_deg"] == 1.25


def test_the_error_shape_is_each_trials_max_over_its_rmse():
    pred = {"per_seed": [{"per_trial": [[2.0, 4.0], [None, None], [1.0, 3.5]]}, {"per_trial": [[4.0, 8.8]]}]}
    sim, paper = max_over_rmse(pred, "straight/trot")
    assert sim == pytest.approx([2.0, 3.5, 2.2])
    assert paper == pytest.approx([m / r for r, m in TROT])
