"""Every benchmark in bench/ still starts: its imports resolve against the present tree and its
``--help`` explains it (a bench is run by hand, so nothing else notices when one rots)."""

import subprocess
import sys

import pytest

from tests import REPO

BENCHES = sorted((REPO / "bench").glob("*.py"))


@pytest.mark.parametrize("path", BENCHES, ids=[p.stem for p in BENCHES])
def test_bench_help(path):
    p = subprocess.run([sys.executable, str(path), "--help"], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "usage:" in p.stdout and len(p.stdout.splitlines()) >= 3, p.stdout


def test_overall_rank_measures_the_fit_tables_overall_figures():
    import importlib.util
    import math

    spec = importlib.util.spec_from_file_location("overall_rank", REPO / "bench/overall_rank.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    paper = {"straight/trot": [{"rmse_cm": 1.9, "max_error_cm": 8.2}] * 2,
             "straight/canter": [{"rmse_cm": 6.2, "max_error_cm": 21.1}] * 2}
    assert mod.overall_distance(paper)[0] == 0.0
    twice = dict(paper, **{"straight/trot": [{"rmse_cm": 3.8, "max_error_cm": 8.2}, {"rmse_cm": 1.9, "max_error_cm": 8.2}]})
    dist, by_table = mod.overall_distance(twice)
    assert dist == pytest.approx(math.log(2) ** 2 / 8) and by_table["straight/trot"] == pytest.approx((2.85, 8.2))
    assert mod.overall_distance(dict(paper, **{"straight/canter": [None, paper["straight/canter"][0]]})) is None
