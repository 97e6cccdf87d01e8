"""The paper's readings side by side: eq. 6's canter segment and eq. 4's hip yaw, in lockstep.

Runs the lockstep experiment's trials (``mav_sim_stub.experiments.run_trial``: the companion's program on the simulated clock, the same seeds,
robot errors, placements and floors as ``morphogear experiment --gait G --trials N --seed S``,
open loop, 1 m straight line, theta1_init 30 deg, the experiments' default walk axis and
simulated robot) once per reading of the paper that
``params_data/gait.toml`` can select, everything else the file's:

* canter ``ground_segment``: ``paper`` (eq. 6) and ``centred``;
* trot and gallop ``eq4_yaw``: ``literal`` and ``support_leg``.

Prints, per reading and seed: the paper's figures as ``morphogear experiment`` prints its
"overall" line (the mean of the per-trial cross-track RMSEs, the largest max), the RMSE pooled
over all trials' samples, the distance each trial covered
(min-max, m), and the walk's plan (whole steps and the partial step).

    .venv/bin/python bench/gait_variants.py [--gaits canter,trot,gallop] [--trials 7] [--seeds 0,1]
        [--out docs/results/gait_variants.md]

With ``--out`` the table is also written to a Markdown file that names the command, the commit
and the date (docs/gait.md points at the one in docs/results/).
"""

from __future__ import annotations

import argparse
import datetime
import math
import shlex
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


from foundation.params import load_gait, load_robot, with_overrides  # noqa: E402
from mav_sim_stub.experiments import ExperimentConfig, experiment_gait_params, overall, run_trial  # noqa: E402
from modes.walk.engine import GaitEngine, WalkCommand  # noqa: E402
from modes.walk.equations import canter_height_m, canter_segment_start_m  # noqa: E402
from morphogear.commands.results_cmd import commit_label  # noqa: E402

READINGS = {
    "canter": ("canter", "ground_segment", ("paper", "centred")),
    "trot": ("trot", "eq4_yaw", ("literal", "support_leg")),
    "gallop": ("gallop", "eq4_yaw", ("literal", "support_leg")),
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gaits", default="canter,trot,gallop")
    ap.add_argument("--trials", type=int, default=7)
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--out", type=Path, help="also write the table to this Markdown file, with the command, commit and date")
    args = ap.parse_args()
    lines: list[str] = []
    if args.out is not None:
        commit = commit_label()     # the code that runs, not what the tree holds when the run ends

    def say(line: str) -> None:
        print(line, flush=True)
        lines.append(line)

    robot, base = load_robot(), load_gait()
    seeds = [int(s) for s in args.seeds.split(",")]
    g, t1 = robot.leg_geometry, math.radians(30.0)
    say(f"theta1_init 30 deg: eq. 5 H = {canter_height_m(t1, g.femur_m, g.tibia_m) * 1000:.1f} mm, "
        f"eq. 6 x0 = {canter_segment_start_m(t1, g.femur_m, g.tibia_m) * 1000:.1f} mm")
    say(f"lockstep, open loop, 1 m straight, walk axis {ExperimentConfig().walk_axis}, {args.trials} trials per "
        "seed; RMSE (mean of the trials') and max as morphogear experiment prints them, and the RMSE pooled over "
        "all samples")
    say(f"{'gait':7s} {'reading':22s} {'seed':>4s} {'RMSE cm':>8s} {'max cm':>7s} {'pooled':>9s} "
        f"{'covered m':>11s}  plan")
    for gait in args.gaits.split(","):
        table, key, values = READINGS[gait]
        for value in values:
            gp = with_overrides(base, **{table: with_overrides(getattr(base, table), **{key: value})})
            s = GaitEngine(robot, experiment_gait_params(30.0, gp)).prepare(WalkCommand(gait, 0.0, 1.0)).summary
            plan = f"{s['full_steps']} x {s['step_m'] * 1000:.0f} mm + {s['partial_step_m'] * 1000:.0f} mm"
            for seed in seeds:
                cfg = ExperimentConfig(gaits=(gait,), trials=args.trials, seed=seed)
                trials = [run_trial(cfg, gait, k, robot=robot, gait_params=gp) for k in range(1, args.trials + 1)]
                ov = overall(trials)
                pooled = ov["pooled_rmse_cm"] if ov["pooled_rmse_cm"] is not None else math.nan
                covered = [t.progress_m for t in trials]
                say(f"{gait:7s} {key + '=' + value:22s} {seed:4d} {ov['rmse_cm'] or math.nan:8.1f} "
                    f"{ov['max_error_cm'] or math.nan:7.1f} {pooled:9.1f} "
                    f"{min(covered):5.2f}-{max(covered):4.2f}  {plan}; {ov['completed']}/{len(trials)} completed")
    if args.out is not None:
        command = "bench/gait_variants.py " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        when = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(f"# The paper's readings side by side\n\nWritten by `{command}` at commit {commit} "
                            f"on {when}.\n\n```\n" + "\n".join(lines) + "\n```\n")
        print(f"written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
