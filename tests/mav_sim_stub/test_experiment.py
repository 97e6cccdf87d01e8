"""The paper's protocol in the lockstep simulator: metrics, result files, determinism."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from mav_sim_stub.experiment import (
    ExperimentConfig,
    ExperimentError,
    cross_track_m,
    overall,
    reference_path,
    run_experiment,
    signed_lateral_m,
)


def test_cross_track_of_points_near_a_right_angle():
    ref = reference_path("right-angle", 1.0, 0.84)
    pts = np.array([[0.5, 0.03], [0.5, -0.02], [0.9, 0.5], [0.80, 0.4], [1.0, 0.0]])
    np.testing.assert_allclose(cross_track_m(pts, ref), [0.03, 0.02, 0.06, 0.04, 0.16], atol=1e-12)
    # + = right of the direction of travel: east on the first leg, south on the second
    lat = signed_lateral_m(pts[:4], ref)
    np.testing.assert_allclose(lat, [0.03, -0.02, -0.06, 0.04], atol=1e-12)


def test_cross_track_is_across_the_path_its_open_ends_extended():
    """Behind the start or past the end a body is off the path only by its sideways offset;
    at the corner (an inner end) the distance to the corner still counts."""
    line = reference_path("straight", 1.0, 0.84)
    pts = np.array([[-0.04, 0.01], [1.06, -0.02], [0.5, 0.03]])
    np.testing.assert_allclose(cross_track_m(pts, line), [0.01, 0.02, 0.03], atol=1e-12)
    np.testing.assert_allclose(signed_lateral_m(pts, line), [0.01, -0.02, 0.03], atol=1e-12)
    ra = reference_path("right-angle", 1.0, 0.84)
    pts = np.array([[-0.05, 0.02], [0.84 + 0.01, 0.94], [0.9, -0.05]])   # before start, past end, beyond the corner
    np.testing.assert_allclose(cross_track_m(pts, ra), [0.02, 0.01, np.hypot(0.06, 0.05)], atol=1e-12)


def test_overall_pools_samples_like_the_paper():
    from mav_sim_stub.experiment import TrialResult

    def tr(xt, ok=True):
        xt = np.asarray(xt)
        return TrialResult(path="straight", gait="trot", trial=1, status="completed" if ok else "fell",
                           reason="", fell=not ok, rmse_cm=float(np.sqrt(np.mean(xt ** 2)) * 100) if ok else None,
                           max_error_cm=float(xt.max() * 100) if ok else None, mean_lateral_cm=0.0 if ok else None,
                           end_north_m=1, end_east_m=0, progress_m=1, sim_time_s=1, wall_time_s=1,
                           real_time_factor=1, samples=len(xt), max_tilt_deg=0, friction=0.8,
                           start_ne_m=(0, 0), start_yaw_deg=0, cross_track_m=xt.tolist())
    ov = overall([tr([0.01, 0.01]), tr([0.03, 0.03, 0.03, 0.03]), tr([0.5], ok=False)])
    assert ov["rmse_cm"] == pytest.approx(math.sqrt((2 * 1 + 4 * 9) / 6), rel=1e-9)
    assert ov["max_error_cm"] == pytest.approx(3.0)
    assert (ov["completed"], ov["fell"]) == (2, 1)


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
    for bad in (-0.01, math.nan, 0.6):
        with pytest.raises(ExperimentError, match="pose_delay_s"):
            ExperimentConfig(pose_delay_s=bad)


def test_delayed_pose_returns_the_newest_pose_at_least_the_delay_old():
    from types import SimpleNamespace

    from mav_sim_stub.experiment import DelayedPose

    feed = iter([None] + [SimpleNamespace(time_s=round(0.01 * k, 2)) for k in range(10)])
    seen = []
    current = [None]

    def source():
        return current[0]

    late = DelayedPose(source, 0.03)
    for p in feed:
        current[0] = p
        for _ in range(2):             # polled twice per pose (a 200 Hz loop on a 100 Hz mocap)
            q = late()
            seen.append(None if q is None else q.time_s)
    # nothing until a pose 30 ms older than the newest exists, then always the one 30 ms back
    assert seen[:8] == [None] * 8
    assert seen[8:] == [t for t in (0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06) for _ in range(2)]
    assert DelayedPose(source, 0.0)().time_s == 0.09          # no delay: the newest
    with pytest.raises(ValueError):
        DelayedPose(source, -1.0)


@pytest.fixture(scope="module")
def short_canter(tmp_path_factory):
    out = tmp_path_factory.mktemp("exp")
    cfg = ExperimentConfig(gaits=("canter",), trials=1, seed=3, distance_m=0.42)
    return cfg, out, run_experiment(cfg, out, log=lambda s: None)


def test_short_run_writes_results_and_walks_forward(short_canter):
    cfg, out, res = short_canter
    data = json.loads((out / "results.json").read_text())
    run = data["runs"][0]
    t = run["trials"][0]
    for key in ("rmse_cm", "max_error_cm", "fell", "status", "reason", "progress_m", "trajectory_ne_m"):
        assert key in t
    assert t["status"] == "completed" and not t["fell"], t["reason"]
    assert 0.5 * cfg.distance_m < t["progress_m"] < 1.5 * cfg.distance_m
    assert 0 < t["rmse_cm"] <= t["max_error_cm"] < 50
    assert run["overall"]["rmse_cm"] == pytest.approx(t["rmse_cm"])
    assert run["paper"]["overall"] == [6.2, 21.1]
    md = (out / "results.md").read_text()
    assert "paper's Table II" in md and "| Trial 1 |" in md and "| Overall |" in md
    assert (out / "trajectories_straight_canter.png").stat().st_size > 10_000


def test_same_seed_same_numbers(short_canter, tmp_path):
    cfg, _, res = short_canter
    again = run_experiment(cfg, tmp_path, log=lambda s: None)
    a, b = res["runs"][0]["trials"][0], again["runs"][0]["trials"][0]
    assert a["rmse_cm"] == b["rmse_cm"] and a["trajectory_ne_m"] == b["trajectory_ne_m"]


def test_command_line_runs_the_protocol(tmp_path, capsys):
    from morphogear import cli
    from morphogear.commands import experiment_cmd

    assert "morphogear.commands.experiment_cmd" in cli.COMMAND_MODULES
    p = argparse.ArgumentParser()
    experiment_cmd.register(p.add_subparsers())
    args = p.parse_args(["experiment", "--gait", "trot", "--path", "right-angle", "--trials", "1",
                         "--steps", "1", "--seed", "5", "--out", str(tmp_path)])
    assert args.func(args) == 0
    printed = capsys.readouterr().out
    assert "[right-angle trot] trial 1/1" in printed
    t = json.loads((tmp_path / "results.json").read_text())["runs"][0]["trials"][0]
    assert t["status"] in ("completed", "fell", "diverged", "refused", "timeout")
    assert (t["rmse_cm"] is None) == (t["status"] != "completed")


def test_path_follower_aims_back_at_the_line_and_stops_near_the_end():
    from types import SimpleNamespace

    from mav_sim_stub.experiment import PathFollower
    from modes.walk.engine import TurnCommand, WalkCommand

    pose = SimpleNamespace(position_ned_m=np.array([0.5, 0.05, -0.38]), yaw_rad=0.0)
    f = PathFollower(gait="trot", polyline=reference_path("straight", 1.0, 0.84), step_m=0.2,
                     pose_fn=lambda: pose)
    c = f()
    assert isinstance(c, WalkCommand)
    assert c.direction_rad == pytest.approx(math.atan2(-0.05, 0.2))     # 5 cm right: aim left
    assert c.distance_m == pytest.approx(0.2)                             # one step at a time
    pose.yaw_rad = math.radians(5.0)
    t = f()
    assert isinstance(t, TurnCommand) and t.yaw_rad == pytest.approx(-math.radians(5.0))
    pose.yaw_rad = 0.0
    pose.position_ned_m = np.array([0.95, 0.0, -0.38])
    assert f() is None and not f.gave_up
    f2 = PathFollower(gait="trot", polyline=reference_path("straight", 1.0, 0.84), step_m=0.2,
                      pose_fn=lambda: SimpleNamespace(position_ned_m=np.zeros(3), yaw_rad=0.0),
                      max_commands=2)
    assert f2() is not None and f2() is not None and f2() is None
    assert "gave up after 2 commands" in f2.gave_up


def test_closed_loop_corrects_every_cycle_and_stays_nearer_the_line(tmp_path):
    open_cfg = ExperimentConfig(gaits=("gallop",), trials=1, seed=4, distance_m=0.63)
    closed_cfg = ExperimentConfig(gaits=("gallop",), trials=1, seed=4, distance_m=0.63, closed_loop=True)
    a = run_experiment(open_cfg, tmp_path / "open", log=lambda s: None)["runs"][0]["trials"][0]
    b = run_experiment(closed_cfg, tmp_path / "closed", log=lambda s: None)["runs"][0]["trials"][0]
    assert a["status"] == b["status"] == "completed"
    assert b["corrections"] >= 2 and a["corrections"] == 0
    assert abs(b["end_east_m"]) < abs(a["end_east_m"])          # ends nearer the line


def test_a_command_the_engine_refuses_ends_the_trial_with_its_reason(tmp_path):
    cfg = ExperimentConfig(gaits=("trot",), trials=1, seed=0, theta1_init_deg=75.0)
    t = run_experiment(cfg, tmp_path, log=lambda s: None)["runs"][0]["trials"][0]
    assert t["status"] == "refused" and "stretched leg" in t["reason"]
    assert t["rmse_cm"] is None and t["max_error_cm"] is None


def test_closed_loop_ticks_trims_within_cycles_and_stays_nearer_the_line():
    from mav_sim_stub.experiment import run_trial

    kw = dict(gaits=("gallop",), trials=1, seed=4, distance_m=0.63, closed_loop=True)
    cycles = run_trial(ExperimentConfig(**kw, closed_loop_mode="cycles"), "gallop", 1)
    ticks = run_trial(ExperimentConfig(**kw, closed_loop_mode="ticks"), "gallop", 1)
    assert cycles.status == ticks.status == "completed"
    assert cycles.trims == 0 and ticks.trims > 100 and ticks.corrections >= 2
    # measured 3.2 -> 1.9 cm: the body trim takes out most of the sway within each cycle
    assert ticks.rmse_cm < 0.8 * cycles.rmse_cm
