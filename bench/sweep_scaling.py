"""How a sweep's throughput scales with workers: trials per second on 1 and 2 workers, on the
local process pool and on a local Ray, and the ratio of 2 workers to 1 (issue 20's target:
1.8x or more on 2 workers).

Each case runs the same ``--trials`` lockstep trials (the trot over ``--distance`` m, one robot
per trial: seeds 0..N-1; ``mav_sim_stub.experiments.sweep.run_task``, what ``morphogear sweep``
runs) after a warm-up of one trial per worker (a worker's first trial also imports MuJoCo and
the companion's program, and a Ray starts its workers). Nothing is written: the figure is the
pool's, not the disk's. The machine's 1-minute load average before and after each case is
printed with it: on a shared machine the ratio is only as good as the load was steady.

    .venv/bin/python bench/sweep_scaling.py [--trials 8] [--distance 0.63] [--workers 1,2] [--kinds local,ray]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _tasks(n: int, distance_m: float, first_seed: int):
    from mav_sim_stub.experiments import ExperimentConfig, experiment_gait_params
    from mav_sim_stub.experiments.sweep import point_for

    out = []
    for s in range(first_seed, first_seed + n):
        cfg = ExperimentConfig(gaits=("trot",), trials=1, seed=s, distance_m=distance_m)
        out += point_for(cfg, experiment_gait_params(cfg.theta1_init_deg)).tasks()
    return out


def _case(kind: str, workers: int, trials: int, distance_m: float) -> dict:
    from mav_sim_stub.experiments.pool import TaskFailed, make_pool
    from mav_sim_stub.experiments.sweep import run_task

    t0 = time.perf_counter()
    with make_pool(workers, ray=kind == "ray") as pool:
        started = time.perf_counter() - t0
        warm = list(pool.run(run_task, _tasks(workers, distance_m, 1000)))
        load0 = os.getloadavg()[0]
        t1 = time.perf_counter()
        done = list(pool.run(run_task, _tasks(trials, distance_m, 0)))
        wall = time.perf_counter() - t1
        load1 = os.getloadavg()[0]
    bad = [o for _, o in warm + done if isinstance(o, TaskFailed)]
    if bad:
        raise SystemExit(f"{kind} x{workers}: {len(bad)} trials raised: {bad[0].error}")
    return {"kind": kind, "workers": workers, "wall_s": wall, "rate": trials / wall, "start_s": started,
            "load": (load0, load1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=8, help="timed trials per case")
    ap.add_argument("--distance", type=float, default=0.63, help="each trial's straight trot, m")
    ap.add_argument("--workers", default="1,2", help="worker counts, comma-separated")
    ap.add_argument("--kinds", default="local,ray", help="pools: local, ray")
    a = ap.parse_args(argv)
    workers = [int(w) for w in a.workers.split(",")]
    kinds = [k.strip() for k in a.kinds.split(",")]
    print(f"sweep scaling: {a.trials} trials per case (trot {a.distance:g} m, seeds 0-{a.trials - 1}, default "
          f"physics rate), after a warm-up of one trial per worker; {os.cpu_count()} CPUs", flush=True)
    print(f"{'pool':6s} {'workers':>7s} {'trials/s':>9s} {'wall s':>7s} {'x 1 worker':>10s} {'start s':>8s}  "
          "load average (1 min) before -> after", flush=True)
    for kind in kinds:
        base = None
        for w in workers:
            r = _case(kind, w, a.trials, a.distance)
            base = base or r["rate"]
            print(f"{kind:6s} {w:7d} {r['rate']:9.3f} {r['wall_s']:7.1f} {r['rate'] / base:10.2f} {r['start_s']:8.1f}  "
                  f"{r['load'][0]:.2f} -> {r['load'][1]:.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
