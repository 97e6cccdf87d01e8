"""How much rotor assist the straight-body canter needs: the sweep behind
``params/assist.toml`` ``straight_canter_min_weight_fraction``.

Runs the experiment's trials (the companion's program in lockstep; the same seeds, robot errors, placements and floors as
``morphogear experiment --gait canter --assist ...``) of the straight-body canter plan
(``canter_assisted``) at every level of ``--levels``, with the companion's minimum lowered to the
smallest level asked for above 0 (``straight_canter_min_override``: a research run, never the
product's default; the companion refuses the plan with no rotors at all), and the
unassisted paper canter as the baseline. Prints per level: pooled cross-track RMSE / max, the
body sway (combined roll/pitch RMS) and how much lower it is than the unassisted paper canter's,
the worst tilt, the mean and peak rotor thrust as a share of the weight, and the energy per
metre; then the lowest level that meets both targets of issue 8 (RMSE <= 2 cm, sway >= 3x lower)
with the rotors carrying at least the share commanded.

    python bench/assisted_canter_min.py [--levels 0,0.05,0.1,0.125,0.15,0.2]
        [--trials 7] [--seed 0] [--spin-min 0.05]

``--spin-min`` overrides the FC's MOT_SPIN_MIN for the run (default: assist.toml's). With it
every armed rotor gives at least MOT_SPIN_MIN x max thrust, so all levels below
6 x MOT_SPIN_MIN x max thrust / weight fly the same thrust.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from foundation.params import load_robot  # noqa: E402
from mav_sim_stub.experiments import ExperimentConfig, assist_summary, run_trial  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--levels", default="0,0.05,0.1,0.125,0.15,0.2")
    ap.add_argument("--trials", type=int, default=7)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--spin-min", type=float, default=None)
    args = ap.parse_args()
    levels = [float(v) for v in args.levels.split(",")]
    over = (("MOT_SPIN_MIN", args.spin_min),) if args.spin_min is not None else ()
    cfg = ExperimentConfig(gaits=("canter",), trials=args.trials, seed=args.seed, assist=tuple(levels),
                           straight_canter_min_override=min((v for v in levels if v > 0), default=0.05),
                           fc_param_overrides=over)
    robot = load_robot()
    spin = args.spin_min if args.spin_min is not None else cfg.assist_params.fc_params["MOT_SPIN_MIN"]
    floor = robot.rotors.count * spin * robot.rotors.max_thrust_n / (robot.body.mass_kg * 9.80665)
    print(f"MOT_SPIN_MIN {spin:g}: armed rotors give at least {floor:.3f} of the weight; "
          f"{args.trials} trials per level, seed {args.seed}")

    def summary(gait, a):
        trials = [run_trial(cfg, gait, k, robot=robot, assist=a) for k in range(1, args.trials + 1)]
        s = assist_summary(trials)
        s["max_tilt_deg"] = max(t.max_tilt_deg for t in trials)
        s["fell"] = sum(t.fell for t in trials)
        done = [t for t in trials if t.energy.get("mean_thrust_weight_fraction") is not None]
        s["mean_thrust"] = float(np.mean([t.energy["mean_thrust_weight_fraction"] for t in done])) if done else None
        return s

    base = summary("canter", 0.0)
    print(f"paper canter, unassisted: RMSE {base['rmse_cm']:.2f} cm, max {base['max_error_cm']:.1f} cm, "
          f"sway {base['sway_rms_deg']:.2f} deg, tilt <= {base['max_tilt_deg']:.1f} deg")
    print("| assist | RMSE, cm | max, cm | sway, deg | x lower | tilt max, deg | thrust mean / peak | Wh/m | completed | fell |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    lowest = None
    for a in levels:
        s = summary("canter_assisted", a)
        if s.get("sway_rms_deg") is None:
            print(f"| {a:.3f} | - | - | - | - | - | - | - | {s['completed']}/{args.trials} | {s['fell']} |")
            continue
        red = base["sway_rms_deg"] / s["sway_rms_deg"]
        mt = s["mean_thrust"] or 0.0
        print(f"| {a:.3f} | {s['rmse_cm']:.2f} | {s['max_error_cm']:.1f} | {s['sway_rms_deg']:.2f} | {red:.2f} | "
              f"{s['max_tilt_deg']:.1f} | {mt:.3f} / {s['peak_thrust_weight_fraction']:.2f} | {s['wh_per_m']:.3f} | "
              f"{s['completed']}/{args.trials} | {s['fell']} |", flush=True)
        meets = (s["completed"] == args.trials and s["rmse_cm"] <= 2.0 and red >= 3.0 and a > 0
                 and a >= floor - 1e-9)
        if meets and lowest is None:
            lowest = a
    print(f"lowest level meeting RMSE <= 2 cm and sway >= 3x with the rotors carrying the share commanded "
          f"(>= the spin-min floor {floor:.3f}): {lowest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
