"""Where a walk's cross-track error comes from: the squared error of each trial split by the gait
engine's state (starting / walking / stopping / standing after the stop) and, while walking, by
phase within the cycle (tenths). Runs the lockstep experiment's trials (``run_trial``) with a
tap on the driver's ticks and the runner's log; prints the shares of the pooled mean square.

    PYTHONPATH=. python bench/xt_breakdown.py --gait trot --seed 0 --trials 7 --closed-loop ticks
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def _perpendicular_m(points_ne: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance of each point from the (unbounded) line through its nearest segment: the part of
    the cross-track error that is across the path, not past a segment's end."""
    p = np.asarray(points_ne, dtype=float)
    best = np.full(len(p), np.inf)
    out = np.zeros(len(p))
    for a, b in zip(polyline[:-1], polyline[1:], strict=True):
        ab = b - a
        t = (p - a) @ ab / (ab @ ab)
        d = np.linalg.norm(p - (a + np.clip(t, 0.0, 1.0)[:, None] * ab), axis=1)
        rel = p - a
        perp = np.abs(ab[0] * rel[:, 1] - ab[1] * rel[:, 0]) / np.linalg.norm(ab)
        take = d < best
        best[take], out[take] = d[take], perp[take]
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gait", default="trot")
    ap.add_argument("--path", default="straight")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trials", type=int, default=7)
    ap.add_argument("--terrain", default="plane", choices=("plane", "bumps"))
    ap.add_argument("--closed-loop", default="ticks", choices=("open", "cycles", "ticks"))
    ap.add_argument("--json", default=None, help="also write the per-sample table here")
    ap.add_argument("--set", action="append", default=[], metavar="ATTR=VALUE",
                    help="research: set a GaitEngine attribute (a float, or None) on every engine")
    a = ap.parse_args(argv)

    from mav_sim_stub import experiment as ex
    from mav_sim_stub.physics import LockstepRunner
    from mav_sim_stub.physics.gait_driver import GaitDriver

    ticks: list[tuple[float, str, float, int]] = []
    logs: list = []
    orig_tick, orig_run = GaitDriver.tick, LockstepRunner.run

    def tick(self, time_s):
        out = orig_tick(self, time_s)
        lo = self.last_output
        ticks.append((time_s, "settle", 0.0, 0) if lo is None else (time_s, lo.state, lo.phase, lo.cycle))
        return out

    def run(self, *args, **kw):
        r = orig_run(self, *args, **kw)
        logs.append(r)
        return r

    GaitDriver.tick, LockstepRunner.run = tick, run
    if a.set:
        from modes.walk.engine import GaitEngine

        sets = [(k, None if v == "None" else float(v)) for k, v in (x.split("=", 1) for x in a.set)]
        orig_init = GaitEngine.__init__

        def init(self, *args, **kw):
            orig_init(self, *args, **kw)
            for k, v in sets:
                if not hasattr(self, k):
                    raise SystemExit(f"GaitEngine has no attribute {k!r}")
                setattr(self, k, v)

        GaitEngine.__init__ = init
    cfg = ex.ExperimentConfig(gaits=(a.gait,), path=a.path, trials=a.trials, seed=a.seed,
                              closed_loop=a.closed_loop != "open",
                              closed_loop_mode="cycles" if a.closed_loop == "open" else a.closed_loop,
                              terrain=a.terrain)
    gp = ex.experiment_gait_params(cfg.theta1_init_deg)
    robot = cfg.robot()
    rows = []
    for k in range(1, a.trials + 1):
        ticks.clear()
        logs.clear()
        r = ex.run_trial(cfg, a.gait, k, robot=robot, gait_params=gp)
        log = logs[-1]
        tt = np.array([x[0] for x in ticks])
        t = log.mocap_time_s
        keep = t >= cfg.settle_s - 1e-9
        ref = ex.reference_path(cfg.path, cfg.distance_m, cfg.right_angle_steps * gp.common.step_length_m)
        ne = log.mocap_ned_m[keep][:, :2]
        xt = ex.cross_track_m(ne, ref)
        lat = ex.signed_lateral_m(ne, ref)
        perp = _perpendicular_m(ne, ref)
        idx = np.clip(np.searchsorted(tt, t[keep], side="right") - 1, 0, len(tt) - 1)
        seen_walk = False
        for j, i in enumerate(idx):
            _, st, ph, cyc = ticks[i]
            if st == "walking":
                seen_walk = True
            if st == "standing":
                st = "standing (after stop)" if seen_walk else "standing (before)"
            rows.append((k, float(t[keep][j]), st, float(ph), int(cyc), float(xt[j]), float(lat[j]),
                         float(perp[j]), float(ne[j, 0]), float(ne[j, 1])))
        if r.rmse_cm is None:
            print(f"trial {k}: {r.status}: {r.reason}")
            continue
        print(f"trial {k}: RMSE {r.rmse_cm:.2f} cm, max {r.max_error_cm:.2f} cm")
    xt = np.array([r[5] for r in rows])
    total = float(np.sum(xt ** 2))
    print(f"pooled RMSE {100 * np.sqrt(np.mean(xt ** 2)):.2f} cm, max {100 * xt.max():.2f} cm, {len(xt)} samples")
    out = {"states": {}, "phases": {}}
    perp = np.minimum(np.array([r[7] for r in rows]), xt)
    print(f"of the sum of squares: {100 * np.sum(perp ** 2) / total:.1f} % across the line (perpendicular), "
          f"{100 * (1 - np.sum(perp ** 2) / total):.1f} % beyond its ends (along the line, past the start or the end)")
    print("\nby engine state: share of sum sq (of it: across / beyond the ends) | share of samples | RMS cm | "
          "max cm (max across)")
    for st in dict.fromkeys(r[2] for r in rows):
        m = np.array([r[2] == st for r in rows])
        s = float(np.sum(xt[m] ** 2))
        sp = float(np.sum(perp[m] ** 2))
        out["states"][st] = {"share_sq": s / total, "share_across": sp / total, "share_beyond": (s - sp) / total,
                             "share_n": float(m.mean()),
                             "rms_cm": 100 * float(np.sqrt(np.mean(xt[m] ** 2))), "max_cm": 100 * float(xt[m].max()),
                             "max_across_cm": 100 * float(perp[m].max())}
        o = out["states"][st]
        print(f"  {st:24s} {100 * s / total:5.1f} % ({100 * o['share_across']:4.1f} / {100 * o['share_beyond']:4.1f}) | "
              f"{100 * m.mean():5.1f} % | {o['rms_cm']:.2f} | {o['max_cm']:.2f} ({o['max_across_cm']:.2f})")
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
    print("\nwalking, by cycle: share (across / beyond the ends) | RMS cm")
    cyc = np.array([r[4] for r in rows])
    for c in sorted(set(cyc[wm])):
        m = wm & (cyc == c)
        s, sp = float(np.sum(xt[m] ** 2)), float(np.sum(perp[m] ** 2))
        print(f"  cycle {c}: {100 * s / total:5.1f} % ({100 * sp / total:4.1f} / {100 * (s - sp) / total:4.1f}) | "
              f"{100 * np.sqrt(np.mean(xt[m] ** 2)):.2f}")
    print("\nper trial: where the maximum is (state, phase), and the stop's share")
    for k in range(1, a.trials + 1):
        rr = [r for r in rows if r[0] == k]
        x = np.array([r[5] for r in rr])
        i = int(np.argmax(x))
        sm = sum(r[5] ** 2 for r in rr if r[2] == "stopping")
        print(f"  trial {k}: max {100 * x[i]:.2f} cm in {rr[i][2]} (t={rr[i][1]:.2f} s, phase {rr[i][3]:.2f}, "
              f"north {rr[i][8]:.3f} m, east {100 * rr[i][9]:+.2f} cm), "
              f"stop share {100 * sm / np.sum(x ** 2):.0f} %, end lateral {100 * rr[-1][6]:+.2f} cm")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f)
    return out


if __name__ == "__main__":
    main()
