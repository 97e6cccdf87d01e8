"""Benchmark: how the physics rate moves the experiments' figures and their speed.

Runs the same lockstep trials (``morphogear experiment``'s: the companion's program on the
simulated clock, the same seeds, robot errors, placements and floors) at each physics rate of
``--rates`` and prints, per gait and rate, each trial's cross-track RMSE and max, the paper's
overall figures (mean of the trials' RMSEs, largest max), the largest per-trial difference
from the first rate, and the run's real-time factor (wall and CPU). A rate at which every
trial's figures stay within a few millimetres of the finest rate's is as good as it for the
experiments, and cheaper.

    .venv/bin/python bench/physics_rate.py [--rates 1200,800,400] [--gaits trot,canter,gallop,assisted]
        [--trials 3] [--seed 0] [--distance 1.0]
"""

from __future__ import annotations

import argparse
import os
import time

CASES = {"trot": ("trot", None), "canter": ("canter", None), "gallop": ("gallop", None),
         "assisted": ("canter_assisted", 0.4)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--rates", default="1200,800,400", help="physics rates, Hz, each a multiple of the FC loop's 400 Hz; the first is the reference")
    ap.add_argument("--gaits", default=",".join(CASES), help=f"comma-separated from {', '.join(CASES)}")
    ap.add_argument("--trials", type=int, default=3, help="trials per gait and rate")
    ap.add_argument("--seed", type=int, default=0, help="the experiments' robot and trials")
    ap.add_argument("--distance", type=float, default=1.0, help="straight line, m")
    args = ap.parse_args()

    import numpy as np

    from mav_sim_stub.experiments import ExperimentConfig, overall, run_trial

    rates = [float(r) for r in args.rates.split(",")]
    print(f"load average {os.getloadavg()[0]:.1f}; {args.trials} trials per gait and rate, seed {args.seed}, "
          f"{args.distance:g} m straight, closed loop (the companion's default line keeping)")
    print(f"{'gait':9s} {'physics':>8s} {'RMSE cm':>8s} {'max cm':>7s} {'worst d RMSE':>12s} {'worst d max':>11s} "
          f"{'RTF':>5s} {'RTF CPU':>7s}  per-trial RMSE / max cm")
    for name in args.gaits.split(","):
        gait, assist = CASES[name]
        ref = None
        for hz in rates:
            cfg = ExperimentConfig(gaits=("canter" if gait == "canter_assisted" else gait,), trials=args.trials,
                                   seed=args.seed, distance_m=args.distance, physics_hz=hz)
            w0, c0 = time.perf_counter(), time.process_time()
            trials = [run_trial(cfg, gait, k, assist=assist) for k in range(1, args.trials + 1)]
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            sim = sum(t.sim_time_s for t in trials)
            ov = overall(trials)
            per = [(t.rmse_cm, t.max_error_cm) for t in trials]
            if ref is None:
                ref, d = per, (0.0, 0.0)
            else:
                d = tuple(max((abs(a[i] - b[i]) if a[i] is not None and b[i] is not None else np.inf)
                              for a, b in zip(per, ref, strict=True)) for i in (0, 1))
            fmt = lambda v: "-" if v is None else f"{v:.2f}"      # noqa: E731
            print(f"{name:9s} {hz:8.0f} {fmt(ov['rmse_cm']):>8s} {fmt(ov['max_error_cm']):>7s} {d[0]:12.2f} "
                  f"{d[1]:11.2f} {sim / wall:5.1f} {sim / cpu:7.1f}  "
                  + " ".join(f"{fmt(r)}/{fmt(m)}" for r, m in per), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
