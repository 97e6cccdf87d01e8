"""``morphogear results``: the parts write their folders and the index names each one's command."""

import json
import subprocess
import sys
from types import SimpleNamespace

import pytest

from morphogear.commands import results_cmd

pytest.importorskip("mujoco")


def test_unknown_part_is_refused(tmp_path, capsys):
    args = SimpleNamespace(out=str(tmp_path), only="paper,tables", trials=1, seed=0, quick=True, demo=False)
    assert results_cmd.run(args) == 2
    assert "tables" in capsys.readouterr().err
    assert not (tmp_path / "index.md").exists()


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
