"""The error's shape within a trial: how much of a straight walk's cross-track error is the body's
swing each cycle and how much is drift, simulated against what the paper's tables imply.

A trial's max over its RMSE tells the shape apart without the trace: 1.4 for an even swing, 1.7
for an error that grows in proportion to the distance walked, 2.2 for one that grows with its
square, more for one that comes late or in a few events. The paper gives each trial's RMSE and max (Tables I-IV), so its ratios
are known; the traces are not.

Part 1 (always): the ratio per table, the paper's seven trials against the simulated trials of
every prediction robot of each identification report named (default: every
``docs/results/identify*/results.json``).

Part 2 (``--walk``): straight walks of the experiments' default robot (``sim_robot.toml``) or
of it with ``--set`` values (fields of ``ExperimentConfig``), the gait file's values or
``--gait-set`` ones (``trot.lift_height_m=0.02``), or of ``--sim-robot FILE`` (a fit's robot),
``--trials`` trials on ``--seed``,
in lockstep (``mav_sim_stub.experiments.run_trial``, as ``morphogear experiment`` runs them,
open loop, 1 m). Per trial: RMSE, max and their ratio; the **swing**, the RMS of the sideways
offset about its mean over one gait cycle; the **drift**, the largest magnitude of that
one-cycle mean; the largest tilt of the body; and the share of the swing feet's time they
touch the ground.

    .venv/bin/python bench/error_shape.py [--reports A.json,B.json] [--walk] [--gaits trot,gallop]
        [--trials 3] [--seed 0] [--set servo_saturation_error_deg=1.0 --set com_offset_m=0,0]
        [--gait-set trot.lift_height_m=0.02] [--set walk_axis=paper]
        [--sim-robot docs/results/identify_walk_axis_placement/sim_robot.toml]
"""

from __future__ import annotations

import argparse
import glob
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from foundation.params import load_gait, with_overrides  # noqa: E402
from foundation.sim_robot_params import load_sim_robot  # noqa: E402
from mav_sim_stub.experiments import ExperimentConfig, run_trial  # noqa: E402
from mav_sim_stub.experiments.config import MOCAP_HZ, experiment_gait_params  # noqa: E402
from mav_sim_stub.experiments.identify import _ratio_cell, max_over_rmse  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def _value(text: str):
    """A --set value: a number, numbers (``0,0``) or a word (``paper``)."""
    parts = [p for p in text.split(",") if p]
    try:
        nums = [float(p) for p in parts]
    except ValueError:
        return text
    return tuple(nums) if len(nums) > 1 or text.endswith(",") else nums[0]


def _reports(arg: str | None) -> list[Path]:
    if arg:
        return [Path(p) for p in arg.split(",")]
    return sorted(Path(p) for p in glob.glob(str(ROOT / "docs/results/identify*/results.json")))


def swing_and_drift(lateral_m: np.ndarray, cycle_samples: int) -> tuple[float, float]:
    """The RMS of ``lateral_m`` about its one-cycle moving mean, and that mean's largest magnitude (m)."""
    k = max(1, min(cycle_samples, len(lateral_m)))
    mean = np.convolve(lateral_m, np.ones(k) / k, mode="valid")
    centre = lateral_m[k // 2: k // 2 + len(mean)]
    return float(np.sqrt(np.mean((centre - mean) ** 2))), float(np.max(np.abs(mean)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--reports", help="identification reports (results.json), comma-separated "
                                      "(default: every docs/results/identify*/results.json)")
    ap.add_argument("--walk", action="store_true", help="also walk the straight line and split each trial's error")
    ap.add_argument("--gaits", default="trot,canter,gallop", help="the gaits --walk walks (default: %(default)s)")
    ap.add_argument("--trials", type=int, default=3, help="trials per gait (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="the robot (default: %(default)s)")
    ap.add_argument("--sim-robot", metavar="FILE",
                    help="the sim_robot.toml --walk simulates (a fit's; default: the experiments' default robot)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="an ExperimentConfig field for --walk (a vector as 0,0); repeatable")
    ap.add_argument("--gait-set", action="append", default=[], metavar="GAIT.KEY=VALUE",
                    help="a gait.toml value for --walk (trot.lift_height_m=0.02); repeatable")
    args = ap.parse_args()

    print("max / RMSE within a trial, median (min-max): the paper's seven trials | the simulated trials")
    for path in _reports(args.reports):
        res = json.loads(path.read_text())
        cells = []
        for key, pred in res["prediction"].items():
            sim, paper = max_over_rmse(pred, key)
            cells.append(f"Table {pred['table']} {_ratio_cell(paper)} | {_ratio_cell(sim)}")
        print(f"{path.parent.name}: " + "; ".join(cells))
    if not args.walk:
        return 0

    over = {}
    for item in args.set:
        name, _, text = item.partition("=")
        over[name] = _value(text)
    gp = load_gait()
    for item in args.gait_set:
        name, _, text = item.partition("=")
        section, _, key = name.partition(".")
        gp = with_overrides(gp, **{section: with_overrides(getattr(gp, section), **{key: float(text)})})
    robot = load_sim_robot(args.sim_robot) if args.sim_robot else None
    print(f"\nstraight 1 m, open loop, seed {args.seed}, {args.trials} trials, "
          + (f"robot {args.sim_robot}, " if robot else "the default robot, ")
          + (f"with {over}" if over else "as it is")
          + (f", gait {', '.join(args.gait_set)}" if args.gait_set else ", the gait file's values"))
    print(f"{'gait':7s} {'trial':>5s} {'RMSE':>6s} {'max':>6s} {'ratio':>6s} {'swing':>6s} {'drift':>6s} "
          f"{'tilt':>6s} {'touch':>6s}   (cm; tilt deg; touch: swing feet on the ground)")
    for gait in args.gaits.split(","):
        kw = dict(gaits=(gait,), trials=args.trials, seed=args.seed, **over)
        cfg = ExperimentConfig.for_sim_robot(robot, **kw) if robot else ExperimentConfig(**kw)
        cycle_s = getattr(experiment_gait_params(cfg.theta1_init_deg, gp), gait).cycle_s
        rows = []
        for k in range(args.trials):
            t = run_trial(cfg, gait, k, gait_params=gp)
            if t.rmse_cm is None:
                print(f"{gait:7s} {k:5d} {t.status}: {t.reason}")
                continue
            lateral = np.asarray(t.trajectory_ne_m, dtype=float)[:, 1]
            swing, drift = swing_and_drift(lateral, int(round(cycle_s * MOCAP_HZ)))
            rows.append((t.rmse_cm, t.max_error_cm, 100 * swing, 100 * drift))
            print(f"{gait:7s} {k:5d} {t.rmse_cm:6.2f} {t.max_error_cm:6.2f} {t.max_error_cm / t.rmse_cm:6.2f} "
                  f"{100 * swing:6.2f} {100 * drift:6.2f} {t.max_tilt_deg:6.1f} {t.swing_foot_contact_fraction:6.2f}",
                  flush=True)
        if rows:
            a = np.array(rows)
            print(f"{gait:7s} {'mean':>5s} {a[:, 0].mean():6.2f} {a[:, 1].mean():6.2f} "
                  f"{(a[:, 1] / a[:, 0]).mean():6.2f} {a[:, 2].mean():6.2f} {a[:, 3].mean():6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
