"""The paper's protocol walked by the companion's program in lockstep: result files, the
variants (line keeping, its mode, calibration, what reaches the companion), refusals."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from foundation.sim_robot_params import load_sim_robot
from mav_sim_stub.experiments import (
    ExperimentConfig,
    ExperimentError,
    run_comparison,
    run_experiment,
    run_trial,
)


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
    for key in ("rmse_cm", "max_error_cm", "fell", "status", "reason", "progress_m", "trajectory_ne_m",
                "commanded_m", "short"):
        assert key in t
    assert t["status"] == "completed" and not t["fell"], t["reason"]
    assert 0.5 * cfg.distance_m < t["progress_m"] < 1.5 * cfg.distance_m and t["commanded_m"] == cfg.distance_m
    assert 0 < t["rmse_cm"] <= t["max_error_cm"] < 50
    assert run["overall"]["rmse_cm"] == pytest.approx(t["rmse_cm"])
    assert run["overall"]["pooled_rmse_cm"] == pytest.approx(t["rmse_cm"])      # one trial: the same
    assert run["paper"]["overall"] == [6.2, 21.1]
    md = (out / "results.md").read_text()
    assert "paper's Table II" in md and "| Trial 1 |" in md and "| Overall |" in md
    assert (out / "trajectories_straight_canter.png").stat().st_size > 10_000


def test_a_trial_that_walks_short_is_marked_so_in_its_row_and_the_overall(short_canter):
    from mav_sim_stub.experiments.report import results_markdown
    from mav_sim_stub.experiments.trial import SHORT_FRACTION

    _, out, _ = short_canter
    data = json.loads((out / "results.json").read_text())
    t = data["runs"][0]["trials"][0]
    assert t["short"] == (t["progress_m"] < SHORT_FRACTION * t["commanded_m"])
    # the same trial as though it had stopped at half the path, and as though it had walked all of it
    run = data["runs"][0]
    t.update(progress_m=0.5 * t["commanded_m"], short=True)
    run["overall"]["short"] = 1
    md = results_markdown(data)
    assert "| completed, short (50 % of the 0.42 m) |" in md and "1/1 completed (1 short), 0 fell" in md
    assert f"less than {100 * SHORT_FRACTION:.0f} % of the distance commanded" in md
    t.update(progress_m=t["commanded_m"], short=False)
    run["overall"]["short"] = 0
    md = results_markdown(data)
    assert "short" not in md.split("## Straight line")[1].lower() and "| completed |" in md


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
    assert t["status"] == "completed", t["reason"]
    # the second WALK went right: the body ended east of the corner
    assert t["end_east_m"] > 0.1 and t["end_north_m"] == pytest.approx(0.21, abs=0.08)


def test_the_papers_walk_axis_walks_the_trot_along_a_leg_and_the_canter_between_them():
    from mav_sim_stub.experiments.trial import _requests

    cfg = ExperimentConfig(gaits=("trot",), path="right-angle", trials=1, seed=5, right_angle_steps=1,
                           walk_axis="paper")
    assert cfg.walk_direction_rad("trot") == cfg.walk_direction_rad("gallop") == pytest.approx(math.pi / 4)
    assert cfg.walk_direction_rad("canter") == 0.0
    # the paper's reading is the default; between the legs every gait walks forward
    assert ExperimentConfig().walk_direction_rad("trot") == pytest.approx(math.pi / 4)
    assert ExperimentConfig(walk_axis="between-legs").walk_direction_rad("trot") == 0.0
    reqs = _requests(cfg, "trot", None, 0.21, 0.0, cfg.walk_direction_rad("trot"))
    assert [r.direction_rad for r in reqs] == pytest.approx([math.pi / 4, 3 * math.pi / 4])
    t = run_trial(cfg, "trot", 1)
    assert t.status == "completed", t.reason
    # placed turned 45 deg left, so the walks along the legs go north, then east: the path's way
    assert t.start_yaw_deg == pytest.approx(-45.0, abs=2.0)
    assert t.end_east_m > 0.1 and t.end_north_m == pytest.approx(0.21, abs=0.08)
    with pytest.raises(ExperimentError, match="walk_axis"):
        ExperimentConfig(walk_axis="sideways")
    # the command line offers the readings the config knows (spelled out there to import no simulator)
    from mav_sim_stub.experiments.config import WALK_AXES
    from morphogear.commands.common import WALK_AXIS_CHOICES

    assert WALK_AXIS_CHOICES == WALK_AXES


def test_each_trial_starts_turned_by_its_draw_of_the_placement_heading_spread():
    # the heading is one normal draw scaled by the spread: the trial's other draws keep their values
    yaw = {s: run_trial(ExperimentConfig(gaits=("trot",), trials=1, seed=3, distance_m=0.21, walk_axis="between-legs",
                                         placement_yaw_sigma_deg=s), "trot", 1).start_yaw_deg for s in (0.0, 0.5, 3.0)}
    assert yaw[0.0] == 0.0 and abs(yaw[0.5]) > 0.05
    assert yaw[3.0] == pytest.approx(6.0 * yaw[0.5], rel=1e-6)


def test_line_keeping_corrects_every_cycle_and_the_trim_within_them():
    # on the hand-set simulated robot, where the figures below were measured
    hand_set = load_sim_robot(Path(__file__).resolve().parents[3] / "morphogear/examples/sim_robots/hand_set.toml")
    kw = dict(gaits=("gallop",), trials=1, seed=4, distance_m=0.63)
    open_ = run_trial(ExperimentConfig.for_sim_robot(hand_set, **kw), "gallop", 1)
    cycles = run_trial(ExperimentConfig.for_sim_robot(hand_set, **kw, closed_loop=True), "gallop", 1)
    ticks = run_trial(ExperimentConfig.for_sim_robot(hand_set, **kw, closed_loop=True, closed_loop_mode="ticks"),
                      "gallop", 1)
    assert open_.status == cycles.status == ticks.status == "completed"
    assert open_.corrections == 0 and cycles.corrections >= 2 and cycles.trims == 0
    assert abs(cycles.end_east_m) < abs(open_.end_east_m) and cycles.rmse_cm < open_.rmse_cm
    assert ticks.trims > 100 and ticks.corrections >= 2
    # measured 2.8 -> 1.8 cm (seed 4): the body trim takes out much of the sway within each cycle
    assert ticks.rmse_cm < 0.8 * cycles.rmse_cm
    # the companion's estimate (mocap fused with the legs) stays near the truth
    assert 0.0 < cycles.pose_error_cm["rms"] < 1.0


def test_walk_to_each_leg_of_the_right_angle():
    cfg = ExperimentConfig(gaits=("trot",), path="right-angle", trials=1, seed=1, right_angle_steps=1,
                           closed_loop=True, closed_loop_mode="walk-to")
    t = run_trial(cfg, "trot", 1)
    assert t.status == "completed", t.reason
    # WALK_TO walks on until within 5 cm of the target: the path's end
    assert math.hypot(t.end_north_m - 0.21, t.end_east_m - 0.21) < 0.06 and t.progress_m > 0.9 * t.commanded_m


def test_a_command_the_companion_refuses_ends_the_trial_with_its_reason(tmp_path):
    cfg = ExperimentConfig(gaits=("trot",), trials=1, seed=0, theta1_init_deg=75.0)
    t = run_experiment(cfg, tmp_path, log=lambda s: None)["runs"][0]["trials"][0]
    assert t["status"] == "failed" and "stretched leg" in t["reason"]
    assert t["rmse_cm"] is None and t["max_error_cm"] is None


def test_comparison_same_seeds_side_by_side(tmp_path):
    cfg = ExperimentConfig(gaits=("gallop",), trials=1, seed=4, distance_m=0.42)
    cal = ((math.radians(0.5), 0.0, 0.0),) + ((0.0, 0.0, 0.0),) * 3
    comp = run_comparison(cfg, tmp_path, ("open", "closed-odometry", "calibrated"), calibration_rad=cal,
                          calibration_source="test", log=lambda s: None)
    md = (tmp_path / "results.md").read_text()
    for row in ("paper (Table III", "target (issue 7) | <= 0.8", "| open loop |",
                "| closed loop, leg odometry + IMU only |", "| calibrated, open loop |"):
        assert row in md
    runs = {r["variant"]: r["runs"][0] for r in comp["variants"]}
    # no mocap reached the companion in the odometry variant: its estimate drifts, and it says so
    pe = runs["closed-odometry"]["pose_error_cm"]
    assert pe is not None and 0.0 < pe["rms"] < 20.0
    # same seed, same placement: open and calibrated start the same, the goals differ
    a = json.loads((tmp_path / "open" / "results.json").read_text())["runs"][0]["trials"][0]
    b = json.loads((tmp_path / "calibrated" / "results.json").read_text())["runs"][0]["trials"][0]
    assert a["start_ne_m"] == b["start_ne_m"] and a["friction"] == b["friction"]
    assert a["trajectory_ne_m"] != b["trajectory_ne_m"]


def test_command_line_calibrated_needs_this_seeds_calibration(tmp_path, capsys):
    from foundation.params import calibration_toml, load_robot
    from morphogear.commands import experiment_cmd

    p = argparse.ArgumentParser()
    experiment_cmd.register(p.add_subparsers())
    f = tmp_path / "cal.toml"
    f.write_text(calibration_toml(np.zeros((4, 3)), load_robot().leg_names, source="sim seed 3",
                                  created_utc="", method="", hip_yaw_sigma_rad=0.01))
    args = p.parse_args(["experiment", "--gait", "trot", "--trials", "1", "--seed", "5", "--out",
                         str(tmp_path / "o"), "--calibrated", str(f)])
    assert args.func(args) == 2
    assert "'sim seed 3'" in capsys.readouterr().err
    args = p.parse_args(["experiment", "--gait", "trot", "--trials", "1", "--seed", "5", "--out",
                         str(tmp_path / "o"), "--calibrated", str(tmp_path / "missing.toml")])
    assert args.func(args) == 2
    assert "morphogear calibrate --sim --seed 5" in capsys.readouterr().err


def test_a_trial_that_raises_on_the_pool_stops_the_experiment_with_its_traceback(tmp_path):
    from mav_sim_stub.experiments.pool import TaskFailed

    class Failing:                       # a pool whose every task raised in its worker
        def run(self, fn, tasks):
            for t in tasks:
                yield t, TaskFailed(t, "ValueError: boom", "Traceback: ... ValueError: boom")

    cfg = ExperimentConfig(gaits=("trot",), trials=2, seed=5, distance_m=0.21)
    with pytest.raises(ExperimentError, match=r"trial 1 of trot raised on the pool: ValueError: boom"):
        run_experiment(cfg, tmp_path, log=lambda s: None, pool=Failing())
    assert not (tmp_path / "results.json").exists()


def test_command_line_refuses_a_pool_of_no_workers(tmp_path, capsys):
    from morphogear.commands import experiment_cmd

    p = argparse.ArgumentParser()
    experiment_cmd.register(p.add_subparsers())
    args = p.parse_args(["experiment", "--gait", "trot", "--trials", "2", "--out", str(tmp_path / "o"),
                         "--workers", "0"])
    assert args.func(args) == 2
    assert "workers must be a whole number >= 1" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_a_gait_listed_twice_is_refused(tmp_path):
    cfg = ExperimentConfig(gaits=("trot", "trot"), trials=1, seed=5, distance_m=0.21)
    with pytest.raises(ExperimentError, match="listed twice"):
        run_experiment(cfg, tmp_path, log=lambda s: None)


def test_on_a_pool_the_trial_with_the_video_runs_in_this_process(tmp_path, monkeypatch):
    from mav_sim_stub.experiments import run as run_mod

    here = []
    real = run_mod.run_trial

    def recording(cfg, gait, k, **kw):                # the trials run in this process
        here.append((gait, k, kw.get("video_path")))
        return real(cfg, gait, k, **{**kw, "video_path": None})

    class Pool:                                        # a pool that runs its tasks right here
        def run(self, fn, tasks):
            for t in tasks:
                yield t, fn(t)

    monkeypatch.setattr(run_mod, "run_trial", recording)
    cfg = ExperimentConfig(gaits=("trot",), trials=2, seed=5, distance_m=0.21, video=True)
    res = run_experiment(cfg, tmp_path, log=lambda s: None, pool=Pool())
    assert [t["trial"] for t in res["runs"][0]["trials"]] == [1, 2]
    # trial 1, the one with the video, ran in the caller first; trial 2 went to the pool's task,
    # which never carries a video path
    assert here == [("trot", 1, tmp_path / "video_straight_trot.gif"), ("trot", 2, None)]
