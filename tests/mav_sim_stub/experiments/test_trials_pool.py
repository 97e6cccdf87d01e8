"""The trials of an experiment on a process pool: the same results as one after the other.

In the real-time xdist group (tests/conftest.py): the pool's two worker processes would
otherwise run beside an end-to-end stack on the other worker."""

from __future__ import annotations

import json

from mav_sim_stub.experiments import ExperimentConfig, run_experiment
from mav_sim_stub.experiments.pool import LocalPool


def _without_timing(d):
    if isinstance(d, dict):
        return {k: _without_timing(v) for k, v in d.items() if k not in ("wall_time_s", "real_time_factor", "timing")}
    if isinstance(d, list):
        return [_without_timing(v) for v in d]
    return d


def test_trials_on_a_process_pool_give_the_same_results_as_one_after_the_other(tmp_path):
    cfg = ExperimentConfig(gaits=("trot",), trials=3, seed=5, distance_m=0.21)
    lines: list[str] = []
    serial = run_experiment(cfg, tmp_path / "serial", log=lambda s: None)
    with LocalPool(2) as pool:
        pooled = run_experiment(cfg, tmp_path / "pool", log=lines.append, pool=pool)
    assert _without_timing(pooled) == _without_timing(serial)
    a, b = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("serial", "pool"))
    assert _without_timing(a) == _without_timing(b)
    assert sorted(s.split("]")[1].split(":")[0] for s in lines if "trial " in s and "/3:" in s) == \
        [" trial 1/3", " trial 2/3", " trial 3/3"]          # each trial reported once, as it finished

