"""Where a walk's cross-track error comes from: the squared error of each trial split by the gait
engine's state (starting / walking / stopping / standing after the stop) and, while walking, by
phase within the cycle (tenths) and by cycle. Runs the experiment's trials (``run_trial``: the
companion's program in lockstep) with an observer that records the engine's state at every
control tick; prints the shares of the pooled mean square.

    python bench/xt_breakdown.py --gait trot --seed 0 --trials 7 --closed-loop ticks
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


class _Tap:
    """Records (time, engine state, phase, cycle) every control tick, and the sim itself."""

    def __init__(self):
        self.ticks: list[tuple[float, str, float, int]] = []
        self.sim = None

    def __call__(self, sim) -> None:
        self.sim = sim
        st = sim.program.body.engine.status
        self.ticks.append((sim.time_s, st.state, st.phase, st.cycle))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gait", default="trot")
    ap.add_argument("--path", default="straight")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trials", type=int, default=7)
    ap.add_argument("--terrain", default="plane", choices=("plane", "bumps"))
    ap.add_argument("--closed-loop", default="ticks", choices=("open", "cycles", "ticks"))
    ap.add_argument("--json", default=None, help="also write the per-sample table here")
    a = ap.parse_args(argv)

    from mav_sim_stub import experiments as ex

    cfg = ex.ExperimentConfig(gaits=(a.gait,), path=a.path, trials=a.trials, seed=a.seed,
                              closed_loop=a.closed_loop != "open",
                              closed_loop_mode="cycles" if a.closed_loop == "open" else a.closed_loop,
                              terrain=a.terrain)
    gp = ex.experiment_gait_params(cfg.theta1_init_deg)
    ref = ex.reference_path(cfg.path, cfg.distance_m, cfg.right_angle_steps * gp.common.step_length_m)
    rows = []
    for k in range(1, a.trials + 1):
        tap = _Tap()
        r = ex.run_trial(cfg, a.gait, k, gait_params=gp, observe=[tap])
        if r.rmse_cm is None:
            print(f"trial {k}: {r.status}: {r.reason}")
            continue
        print(f"trial {k}: RMSE {r.rmse_cm:.2f} cm, max {r.max_error_cm:.2f} cm")
        tt = np.array([x[0] for x in tap.ticks])
        ne = np.array(r.trajectory_ne_m)
        times, _ = tap.sim.mocap_track(tt[0], tt[-1])
        times = times[-len(ne):]
        xt, lat = ref.cross_track_m(ne), ref.signed_lateral_m(ne)
        idx = np.clip(np.searchsorted(tt, times, side="right") - 1, 0, len(tt) - 1)
        seen_walk = False
        for j, i in enumerate(idx):
            _, st, ph, cyc = tap.ticks[i]
            seen_walk = seen_walk or st == "walking"
            if st == "standing":
                st = "standing (after stop)" if seen_walk else "standing (before)"
            rows.append((k, float(times[j]), st, float(ph), int(cyc), float(xt[j]), float(lat[j]),
                         float(ne[j, 0]), float(ne[j, 1])))
    if not rows:
        return {}
    xt = np.array([r[5] for r in rows])
    total = float(np.sum(xt ** 2))
    print(f"pooled RMSE {100 * np.sqrt(np.mean(xt ** 2)):.2f} cm, max {100 * xt.max():.2f} cm, {len(xt)} samples")
    out = {"states": {}, "phases": {}}
    print("\nby engine state: share of sum sq | share of samples | RMS cm | max cm")
    for st in dict.fromkeys(r[2] for r in rows):
        m = np.array([r[2] == st for r in rows])
        s = float(np.sum(xt[m] ** 2))
        out["states"][st] = {"share_sq": s / total, "share_n": float(m.mean()),
                             "rms_cm": 100 * float(np.sqrt(np.mean(xt[m] ** 2))), "max_cm": 100 * float(xt[m].max())}
        o = out["states"][st]
        print(f"  {st:24s} {100 * s / total:5.1f} % | {100 * m.mean():5.1f} % | {o['rms_cm']:.2f} | {o['max_cm']:.2f}")
    print("\nwalking, by phase tenth: share of total sum sq | RMS cm | mean signed lateral cm")
    wm = np.array([r[2] == "walking" for r in rows])
    ph = np.array([r[3] for r in rows])
    lat = np.array([r[6] for r in rows])
    for b in range(10):
        m = wm & (ph >= b / 10) & (ph < (b + 1) / 10)
        if not m.any():
            continue
        s = float(np.sum(xt[m] ** 2))
        out["phases"][b] = {"share_sq": s / total, "rms_cm": 100 * float(np.sqrt(np.mean(xt[m] ** 2)))}
        print(f"  {b / 10:.1f}-{(b + 1) / 10:.1f}  {100 * s / total:5.1f} % | {out['phases'][b]['rms_cm']:.2f} | "
              f"{100 * float(np.mean(lat[m])):+.2f}")
    print("\nwalking, by cycle: share | RMS cm")
    cyc = np.array([r[4] for r in rows])
    for c in sorted(set(cyc[wm])):
        m = wm & (cyc == c)
        print(f"  cycle {c}: {100 * float(np.sum(xt[m] ** 2)) / total:5.1f} % | {100 * np.sqrt(np.mean(xt[m] ** 2)):.2f}")
    print("\nper trial: where the maximum is (state, phase), and the stop's share")
    for k in sorted({r[0] for r in rows}):
        rr = [r for r in rows if r[0] == k]
        x = np.array([r[5] for r in rr])
        i = int(np.argmax(x))
        sm = sum(r[5] ** 2 for r in rr if r[2] == "stopping")
        print(f"  trial {k}: max {100 * x[i]:.2f} cm in {rr[i][2]} (t={rr[i][1]:.2f} s, phase {rr[i][3]:.2f}, "
              f"north {rr[i][7]:.3f} m, east {100 * rr[i][8]:+.2f} cm), "
              f"stop share {100 * sm / np.sum(x ** 2):.0f} %, end lateral {100 * rr[-1][6]:+.2f} cm")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f)
    return out


if __name__ == "__main__":
    main()
