"""The experiments' metrics (the paper's Overall figures) and configurations, without physics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mav_sim_stub.experiments import (
    PAPER,
    ExperimentConfig,
    ExperimentError,
    TrialResult,
    overall,
    path_errors,
    reference_path,
    variant_config,
)


def _trial(xt, ok=True, progress=1.0):
    xt = np.asarray(xt, dtype=float)
    return TrialResult(path="straight", gait="trot", trial=1, status="completed" if ok else "fell",
                       reason="", fell=not ok, rmse_cm=float(np.sqrt(np.mean(xt ** 2)) * 100) if ok else None,
                       max_error_cm=float(xt.max() * 100) if ok else None, mean_lateral_cm=0.0 if ok else None,
                       end_north_m=1, end_east_m=0, progress_m=progress, sim_time_s=1, wall_time_s=1,
                       real_time_factor=1, samples=len(xt), max_tilt_deg=0, friction=0.8,
                       start_ne_m=(0, 0), start_yaw_deg=0, commanded_m=1.0, short=ok and progress < 0.9,
                       cross_track_m=xt.tolist())


def test_overall_is_the_papers_mean_of_trial_rmses_and_largest_trial_max():
    ov = overall([_trial([0.01, 0.01]), _trial([0.03, 0.03, 0.03, 0.03]), _trial([0.5], ok=False)])
    assert ov["rmse_cm"] == pytest.approx((1.0 + 3.0) / 2)           # the mean of the per-trial RMSEs
    assert ov["max_error_cm"] == pytest.approx(3.0)                  # the largest trial max
    assert ov["mean_max_error_cm"] == pytest.approx(2.0)             # the abstract's: mean of the maxima
    assert ov["pooled_rmse_cm"] == pytest.approx(math.sqrt((2 * 1 + 4 * 9) / 6), rel=1e-9)
    assert ov["pooled_rmse_cm"] >= ov["rmse_cm"]
    assert (ov["completed"], ov["fell"], ov["failed"]) == (2, 1, 1)


def test_the_paper_metric_reproduces_the_papers_own_overall_figures():
    """Table I-IV: the mean of the printed per-trial RMSEs rounds to the printed Overall, the
    largest printed max is the printed Overall max (the check behind the metric's definition)."""
    for (path, gait), t in PAPER.items():
        trials = t["trials"]
        assert round(np.mean([r for r, _ in trials]), 1) == pytest.approx(t["overall"][0], abs=0.051), (path, gait)
        assert max(m for _, m in trials) == t["overall"][1], (path, gait)


def test_short_trials_keep_their_metrics_and_are_counted():
    ov = overall([_trial([0.01, 0.02], progress=0.8), _trial([0.01, 0.01])])
    assert ov["completed"] == 2 and ov["short"] == 1


def test_path_errors_are_across_the_path():
    line = reference_path("straight", 1.0, 0.0)
    e = path_errors([[0.0, 0.0], [0.5, 0.02], [1.05, -0.02]], line)
    assert e["max_error_cm"] == pytest.approx(2.0)
    assert e["rmse_cm"] == pytest.approx(math.sqrt((0 + 4 + 4) / 3))
    assert e["mean_lateral_cm"] == pytest.approx(0.0)
    assert path_errors([[0.0, 0.0]], line)["rmse_cm"] is None


def test_bad_configs_raise():
    with pytest.raises(ExperimentError, match="unknown gait"):
        ExperimentConfig(gaits=("amble",))
    with pytest.raises(ExperimentError, match="trot only"):
        ExperimentConfig(gaits=("canter",), path="right-angle")
    with pytest.raises(ExperimentError, match="trials"):
        ExperimentConfig(trials=0)
    with pytest.raises(ExperimentError, match="terrain"):
        ExperimentConfig(terrain="mud")
    with pytest.raises(ExperimentError, match="hip_yaw_servo"):
        ExperimentConfig(hip_yaw_servo="XM-430")
    with pytest.raises(ExperimentError, match="closed_loop_mode"):
        ExperimentConfig(closed_loop=True, closed_loop_mode="steps")
    with pytest.raises(ExperimentError, match="physics_hz"):
        ExperimentConfig(physics_hz=1000.0)           # not a whole multiple of the FC's 400 Hz
    with pytest.raises(ExperimentError, match="assist fraction"):
        ExperimentConfig(assist=(0.2, 1.5))
    for bad in (-0.01, math.nan, 0.6):
        with pytest.raises(ExperimentError, match="pose_delay_s"):
            ExperimentConfig(pose_delay_s=bad)


def test_variants_set_the_companions_options():
    cfg = ExperimentConfig(gaits=("gallop",), trials=1)
    assert variant_config(cfg, "closed-odometry").pose_source == "odometry"
    ticks = variant_config(cfg, "closed-ticks")
    assert ticks.program_config().line_keeping == "ticks" and ticks.program_config().body_trim_hz == 50.0
    assert variant_config(cfg, "open").program_config().body_trim_hz == 0.0
    assert variant_config(cfg, "closed-assist0.4").walk_assist == pytest.approx(0.4)
    with pytest.raises(ExperimentError, match="needs a calibration"):
        variant_config(cfg, "calibrated")
    with pytest.raises(ExperimentError, match="unknown variant"):
        variant_config(cfg, "sideways")
    with pytest.raises(ExperimentError, match="pose_source"):
        ExperimentConfig(pose_source="gps")
    with pytest.raises(ExperimentError, match="calibration_rad"):
        ExperimentConfig(calibration_rad=((0.0,) * 3,) * 3)


def test_research_overrides_reach_the_companions_params():
    cfg = ExperimentConfig(straight_canter_min_override=0.1, fc_param_overrides=(("MOT_SPIN_MIN", 0.0),),
                           trim_gains=(("k_rate", 0.5),))
    a = cfg.assist_params
    assert a.straight_canter_min_weight_fraction == pytest.approx(0.1)
    assert a.fc_params["MOT_SPIN_MIN"] == 0.0
    assert dict(cfg.program_config().line_keeping_overrides) == {"k_rate": 0.5}
