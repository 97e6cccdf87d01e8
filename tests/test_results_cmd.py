"""``morphogear results``: the parts write their folders and the index names each one's command."""

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from morphogear.commands import results_cmd

pytest.importorskip("mujoco")


def test_unknown_part_is_refused(tmp_path, capsys):
    args = SimpleNamespace(out=str(tmp_path), only="paper,tables", trials=1, seed=0, quick=True, demo=False)
    assert results_cmd.run(args) == 2
    assert "tables" in capsys.readouterr().err
    assert not (tmp_path / "index.md").exists()


def test_a_pool_of_no_workers_is_refused_before_anything_runs(tmp_path, capsys):
    args = SimpleNamespace(out=str(tmp_path), only="paper", trials=1, seed=0, quick=True, demo=False, workers=0)
    assert results_cmd.run(args) == 2
    assert "workers must be a whole number >= 1" in capsys.readouterr().err
    assert not (tmp_path / "index.md").exists() and not (tmp_path / "paper_straight").exists()


def test_index_keeps_the_other_parts_and_replaces_a_rerun_part(tmp_path):
    args = SimpleNamespace(quick=False)
    row = {"title": "T", "folder": "paper_straight", "command": "cmd one", "note": "", "finished": "then"}
    results_cmd._index(tmp_path, [row], args)
    results_cmd._index(tmp_path, [dict(row, folder="speed", command="cmd two")], args)
    results_cmd._index(tmp_path, [dict(row, command="cmd three")], args)
    rows = json.loads((tmp_path / "index.json").read_text())
    assert [(r["folder"], r["command"]) for r in rows] == [("paper_straight", "cmd three"), ("speed", "cmd two")]
    text = (tmp_path / "index.md").read_text()
    assert "`cmd three`" in text and "`cmd two`" in text and "cmd one" not in text
    # a run names the commit it started at, not the one checked out when it ends
    results_cmd._index(tmp_path, [dict(row, folder="speed")], args, "abc1234")
    rows = json.loads((tmp_path / "index.json").read_text())
    assert [r["commit"] for r in rows if r["folder"] == "speed"] == ["abc1234"]
    assert [r["commit"] for r in rows if r["folder"] == "paper_straight"] == [results_cmd.commit_label()]


def test_quick_paper_part_runs_the_experiments(tmp_path):
    p = subprocess.run([sys.executable, "-m", "morphogear.cli", "results", "--quick", "--only", "paper",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    for folder in ("paper_straight", "paper_right_angle"):
        res = json.loads((tmp_path / folder / "results.json").read_text())
        assert res, folder
        assert (tmp_path / folder / "results.md").read_text().strip()
    index = (tmp_path / "index.md").read_text()
    assert "Smoke run" in index
    assert "morphogear experiment --gait trot --path right-angle --trials 1" in index


def test_identify_and_sweep_parts_copy_the_reports_and_keep_the_trial_files_in_the_cache(tmp_path, monkeypatch):
    # the fit and the sweep themselves are tested in tests/mav_sim_stub/experiments: here they are
    # faked, and what is checked is what the parts ask of them and what they copy
    from morphogear.commands import identify_cmd

    monkeypatch.chdir(tmp_path)
    seen = {}

    def fake_identify(args):
        seen["identify"] = args
        out = Path(args.out)
        (out / "fit" / "trials").mkdir(parents=True)
        for name in ("results.md", "results.json", "identify.png", "sim_robot.toml"):
            (out / name).write_text(f"{name} of the fit")
        return 0

    def fake_sweep(spec, out_dir, pool, *, progress, log):
        seen["sweep"] = (spec, Path(out_dir), pool.description)
        (Path(out_dir) / "trials").mkdir(parents=True)
        for name in ("summary.md", "summary.json", "summary.png"):
            (Path(out_dir) / name).write_text(f"{name} of the sweep")

    monkeypatch.setattr(identify_cmd, "run", fake_identify)
    monkeypatch.setattr("mav_sim_stub.experiments.sweep.run_sweep", fake_sweep)
    args = SimpleNamespace(out="results", only="identify,sweep", trials=7, seed=0, quick=True, demo=False, workers=1)
    assert results_cmd.run(args) == 0
    ia = seen["identify"]
    assert (ia.candidates, ia.trials, ia.distance, ia.fit_seeds, ia.workers) == (2, 1, 0.42, (0,), 1)
    assert ia.out == str(Path("runs") / "results-cache" / "identify-quick")
    assert Path(ia.start).name == "walk_axis_fit_1200.toml" and Path(ia.start).is_file()
    # the bundled fit's parameters, walking direction and physics rate; the smoke run's size
    assert "friction_patch_sigma" in ia.fit and ia.walk_axis == "paper" and ia.fit_physics_hz == 1200.0
    assert ia.startup == 1
    for name in ("results.md", "results.json", "identify.png", "sim_robot.toml"):
        assert (tmp_path / "results" / "identify" / name).read_text() == f"{name} of the fit"
    spec, sweep_out, pool = seen["sweep"]
    fixed = dict(spec.fixed)
    assert (fixed["experiment.trials"], fixed["experiment.distance_m"]) == (1, 0.42)
    assert spec.name == "servo-stiffness" and "1 worker" in pool
    assert sweep_out == Path("runs") / "results-cache" / "sweep-quick"
    assert (tmp_path / "results" / "sweep_example" / "results.md").read_text() == "summary.md of the sweep"
    # the trial files stay in the cache, out of the results folder
    assert not (tmp_path / "results" / "sweep_example" / "trials").exists()
    assert not (tmp_path / "results" / "identify" / "fit").exists()
    index = (tmp_path / "results" / "index.md").read_text()
    assert "morphogear identify --fit" in index and "morphogear sweep morphogear/examples/sweeps/servo_stiffness.toml" in index


def test_demo_part_keeps_its_printout_and_picture_and_leaves_the_logs_in_the_cache(tmp_path, monkeypatch):
    # the demo itself is tested in tests/e2e: here the subprocess is faked, and what is checked
    # is that megabytes of logs do not land in the docs and the README's picture does
    monkeypatch.chdir(tmp_path)
    cache = Path("runs") / "results-cache" / "demo"
    real_run = subprocess.run

    def fake_run(cmd, **kw):
        if "demo" not in cmd:              # git, for the index's commit
            return real_run(cmd, **kw)
        out = Path(cmd[cmd.index("--out") + 1])
        assert out == cache
        (out / "logs").mkdir(parents=True)
        (out / "logs" / "session-20261222-101500.mcap").write_bytes(b"\0" * 1000)
        (out / "path.png").write_bytes(b"png of the path")
        repo = str(Path(results_cmd.__file__).resolve().parents[2])
        text = (f"running 15 steps of {repo}/morphogear/examples/land_and_walk.toml\n"
                f"Foxglove recording: {out.resolve()}/logs/session-20261222-101500.mcap\ndemo PASSED\n")
        return SimpleNamespace(stdout=text, stderr="", returncode=0)

    monkeypatch.setattr(results_cmd.subprocess, "run", fake_run)
    args = SimpleNamespace(out="results", only="", trials=7, seed=0, quick=False, demo=True, workers=1)
    assert results_cmd.run(args) == 0
    docs = tmp_path / "results"
    assert sorted(p.name for p in (docs / "demo").iterdir()) == ["path.png", "results.md"]
    assert (docs / "demo_path.png").read_bytes() == b"png of the path"
    text = (docs / "demo" / "results.md").read_text()
    assert "demo PASSED" in text and f"{cache}/logs/session-20261222-101500.mcap" in text
    assert "running 15 steps of morphogear/examples/land_and_walk.toml" in text
    assert "`morphogear demo`" in (docs / "index.md").read_text()
