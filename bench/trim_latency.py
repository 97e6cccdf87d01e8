"""How late a mocap the companion's line keeping can steer by: the experiment's trials (the
companion's program in lockstep) with the mocap reaching it late (``ExperimentConfig.pose_delay_s``:
a mocap system's and a network's latency), per line-keeping mode and delay, on the same seeded
trials. Prints RMSE / max across the path (cm) and the ratio to the same mode with no delay.

Why: the within-cycle body trim (``--line-keeping ticks``) acts inside a gait cycle, so it can
only use a pose that is fresh against the body's sway; the per-cycle corrections average a
cycle and should not care. This puts the latency into the mocap and nothing else.

    python bench/trim_latency.py                       # trot, 0/20/40/60 ms, seeds 0 and 1
    python bench/trim_latency.py --delays-ms 0,40 --gains k_cross=0.6,k_rate=0.1
"""

from __future__ import annotations

import argparse
import tempfile
import time


def _gains(text: str) -> tuple[tuple[str, float], ...]:
    out = []
    for item in filter(None, text.split(",")):
        name, _, value = item.partition("=")
        out.append((name.strip(), float(value)))
    return tuple(out)


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--gait", default="trot")
    ap.add_argument("--path", default="straight", choices=("straight", "right-angle"))
    ap.add_argument("--seeds", default="0,1", help="comma-separated seeds (default 0,1)")
    ap.add_argument("--trials", type=int, default=7)
    ap.add_argument("--delays-ms", default="0,20,40,60", help="comma-separated delays (default 0,20,40,60)")
    ap.add_argument("--modes", default="cycles,ticks", help="closed-loop modes (default cycles,ticks)")
    ap.add_argument("--gains", default="", help="BodyTrimController gains for ticks, e.g. k_cross=0.6,k_rate=0.1 "
                    "(default: the gait's, modes.walk.follow.TRIM_GAINS)")
    args = ap.parse_args(argv)
    from mav_sim_stub.experiments import ExperimentConfig, run_experiment

    seeds = [int(s) for s in args.seeds.split(",")]
    delays = [float(d) for d in args.delays_ms.split(",")]
    modes = args.modes.split(",")
    gains = _gains(args.gains)
    rows = []
    n = len(seeds) * len(delays) * len(modes)
    t0 = time.monotonic()
    for mode in modes:
        for seed in seeds:
            for d in delays:
                cfg = ExperimentConfig(seed=seed, trials=args.trials, gaits=(args.gait,), path=args.path,
                                       closed_loop=True, closed_loop_mode=mode, pose_delay_s=d / 1000.0,
                                       trim_gains=gains if mode == "ticks" else ())
                with tempfile.TemporaryDirectory() as out:
                    res = run_experiment(cfg, out, log=lambda *a: None)
                o = res["runs"][0]["overall"]
                rows.append({"mode": mode, "seed": seed, "delay_ms": d, "rmse_cm": o["rmse_cm"],
                             "max_cm": o["max_error_cm"], "mean_cm": o["mean_lateral_cm"]})
                print(f"  [{len(rows)}/{n}, {time.monotonic() - t0:.0f} s] {mode} seed {seed} delay {d:g} ms: "
                      f"RMSE {o['rmse_cm']:.2f} cm, max {o['max_error_cm']:.2f} cm, mean lateral {o['mean_lateral_cm']:+.2f} cm",
                      flush=True)
    print(f"\n{args.gait}, {args.path}, {args.trials} trials per cell, mocap pose"
          + (f", ticks gains {args.gains}" if gains else "") + "; RMSE / max cm (x RMSE at 0 ms)\n")
    print("| mode | seed | " + " | ".join(f"{d:g} ms" for d in delays) + " |")
    print("|---|---|" + "---|" * len(delays))
    for mode in modes:
        for seed in seeds:
            cells = [r for r in rows if r["mode"] == mode and r["seed"] == seed]
            base = next((r["rmse_cm"] for r in cells if r["delay_ms"] == 0.0), None)
            txt = []
            for r in cells:
                ratio = f" (x{r['rmse_cm'] / base:.1f})" if base and r["delay_ms"] != 0.0 else ""
                txt.append(f"{r['rmse_cm']:.2f} / {r['max_cm']:.1f}{ratio}")
            print(f"| {mode} | {seed} | " + " | ".join(txt) + " |")
    return rows


if __name__ == "__main__":
    main()
