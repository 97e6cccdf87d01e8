"""The trials of an experiment on a process pool: the same results as one after the other.

In the real-time xdist group (tests/conftest.py): the pool's two worker processes would
otherwise run beside an end-to-end stack on the other worker."""

from __future__ import annotations

import json

from mav_sim_stub.experiments import ExperimentConfig, run_experiment
from mav_sim_stub.experiments.pool import LocalPool


def _without_timing(d):
    """``d`` without its wall times (the simulated times stay: their totals' rounding is compared too)."""
    if isinstance(d, dict):
        return {k: _without_timing(v) for k, v in d.items() if k not in ("wall_time_s", "wall_s", "real_time_factor")}
    if isinstance(d, list):
        return [_without_timing(v) for v in d]
    return d


def test_trials_on_a_process_pool_give_the_same_results_as_one_after_the_other(tmp_path):
    cfg = ExperimentConfig(gaits=("trot", "gallop"), trials=2, seed=5, distance_m=0.21)
    lines: list[str] = []
    serial = run_experiment(cfg, tmp_path / "serial", log=lambda s: None)
    with LocalPool(2) as pool:
        pooled = run_experiment(cfg, tmp_path / "pool", log=lines.append, pool=pool)
    assert [r["gait"] for r in pooled["runs"]] == ["trot", "gallop"]
    assert _without_timing(pooled) == _without_timing(serial)
    a, b = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("serial", "pool"))
    assert _without_timing(a) == _without_timing(b)
    reported = sorted(s.split(":")[0] for s in lines if " trial " in s)
    assert reported == sorted(f"[straight {g}] trial {k}/2" for g in ("trot", "gallop") for k in (1, 2))


def test_an_assist_sweep_on_a_process_pool_gives_the_same_rows(tmp_path):
    # canter and its straight-body variant, unassisted and at 0.4: four trials, one batch
    cfg = ExperimentConfig(gaits=("canter",), trials=1, seed=2, distance_m=0.21, assist=(0.4,))
    serial = run_experiment(cfg, tmp_path / "serial", log=lambda s: None)
    with LocalPool(2) as pool:
        pooled = run_experiment(cfg, tmp_path / "pool", log=lambda s: None, pool=pool)
    rows = [(run["gait"], lv["assist"]) for run in pooled["assist"] for lv in run["levels"]]
    assert rows == [("canter", 0.0), ("canter", 0.4), ("canter_assisted", 0.0), ("canter_assisted", 0.4)]
    assert _without_timing(pooled) == _without_timing(serial)

