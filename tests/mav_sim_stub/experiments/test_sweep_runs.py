"""Sweeps that run: one result file per trial, resume (a done trial is skipped, a corrupt or
stale file redone), the summary, the command line, and the same sweep on a local Ray."""

from __future__ import annotations

import argparse
import json

import pytest

from mav_sim_stub.experiments.pool import LocalPool
from mav_sim_stub.experiments.sweep import SweepSpec, read_record, run_sweep, task_path

SPEC = """
version = 1
name = "tiny"
[fixed]
experiment.gaits = ["trot"]
experiment.trials = 1
experiment.distance_m = 0.42
experiment.physics_hz = 400
[grid]
experiment.backlash_deg = [0.0, 1.0]
"""


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweep")
    (d / "tiny.toml").write_text(SPEC)
    spec = SweepSpec.load(d / "tiny.toml")
    logs: list[str] = []
    with LocalPool(2) as pool:
        res = run_sweep(spec, d / "out", pool, progress=False, log=logs.append)
    return d, spec, res, logs


def test_every_trial_has_its_file_and_the_summary_has_the_papers_figures(first_run):
    d, spec, res, logs = first_run
    assert res.report.ran == 2 and res.report.skipped == 0 and not res.report.failed
    for p in res.points:
        (task,) = p.tasks()
        rec, why = read_record(task_path(d / "out", task), task)
        assert why == "ok" and rec["result"]["status"] == "completed", rec["result"]["reason"]
        assert rec["config"]["backlash_deg"] == p.config.backlash_deg
    summary = json.loads((d / "out" / "summary.json").read_text())
    rows = summary["rows"]
    assert [r["values"]["experiment.backlash_deg"] for r in rows] == [0.0, 1.0]
    for r in rows:
        (rmse, mx), = r["per_trial"]
        assert r["overall"]["rmse_cm"] == pytest.approx(rmse) and r["overall"]["max_error_cm"] == pytest.approx(mx)
        assert 0 < rmse <= mx < 50
    # the backlash changes the walk: two different robots, two different paths
    assert rows[0]["per_trial"] != rows[1]["per_trial"]
    md = (d / "out" / "summary.md").read_text()
    assert "| `experiment.backlash_deg` |" in md and "Table I" in md and "sim_robot.toml" in md
    assert (d / "out" / "summary.png").stat().st_size > 5_000
    assert any("2 trials: 0 done already" in s for s in logs)


def test_a_rerun_skips_what_is_done_and_redoes_corrupt_and_stale_files(first_run, tmp_path):
    d, spec, res, _ = first_run
    out = d / "out"
    logs: list[str] = []
    with LocalPool(1) as pool:
        again = run_sweep(spec, out, pool, progress=False, log=logs.append)
    assert again.report.ran == 0 and again.report.skipped == 2
    assert any("2 done already (skipped), 0 to run" in s for s in logs)

    (a,), (b,) = (p.tasks() for p in res.points)
    before = json.loads(task_path(out, a).read_text())["result"]
    task_path(out, a).write_text(task_path(out, a).read_text()[:200])          # a partial file
    stale = json.loads(task_path(out, b).read_text())
    stale["config"]["backlash_deg"] = 7.0                                     # made by another robot
    task_path(out, b).write_text(json.dumps(stale))
    logs.clear()
    with LocalPool(2) as pool:
        redo = run_sweep(spec, out, pool, progress=False, log=logs.append)
    assert redo.report.ran == 2 and redo.report.skipped == 0
    assert redo.report.redone == {"corrupt": 1, "stale": 1}
    assert any("1 corrupt 1 stale" in s for s in logs)
    after = json.loads(task_path(out, a).read_text())["result"]
    # a trial is deterministic for its seed: redone, it gives the same figures
    assert after["rmse_cm"] == before["rmse_cm"] and after["cross_track_m"] == before["cross_track_m"]


def test_the_command_checks_runs_and_refuses(first_run, tmp_path, capsys):
    from morphogear.commands import sweep_cmd

    d, _, _, _ = first_run
    p = argparse.ArgumentParser()
    sweep_cmd.register(p.add_subparsers())
    args = p.parse_args(["sweep", str(d / "tiny.toml"), "--check"])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "grid, 2 points, 2 trials" in text and "experiment.backlash_deg = 1  [trot on straight, 1 trials]" in text
    args = p.parse_args(["sweep", str(d / "tiny.toml"), "--out", str(d / "out"), "--workers", "1", "--no-progress"])
    assert args.func(args) == 0
    assert "2 done already (skipped), 0 to run" in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text(SPEC.replace("backlash_deg = [", "backlash_mm = ["))
    args = p.parse_args(["sweep", str(bad), "--check"])
    assert args.func(args) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "grid.experiment.backlash_mm" in err


def test_the_same_sweep_on_a_local_ray(first_run, tmp_path):
    pytest.importorskip("ray", reason="Ray is in the [test] and [ray] extras; without it --ray cannot run")
    from mav_sim_stub.experiments.pool import RayPool

    d, spec, res, _ = first_run
    logs: list[str] = []
    with RayPool(None, workers=2) as pool:
        assert "a local Ray started here, 2 CPUs" == pool.description
        on_ray = run_sweep(spec, tmp_path / "ray", pool, progress=False, log=logs.append)
    import ray

    assert not ray.is_initialized()            # the command's own Ray is stopped again
    assert on_ray.report.ran == 2 and not on_ray.report.failed
    # Ray's workers run the same trials as the local pool's, sample for sample
    for key, rec in res.report.records.items():
        assert on_ray.report.records[key]["result"]["cross_track_m"] == rec["result"]["cross_track_m"]
    assert "local Ray" in json.loads((tmp_path / "ray" / "summary.json").read_text())["pool"]
