"""``morphogear sweep SPEC.toml``: a grid or random search of lockstep experiments
(mav_sim_stub.experiments.sweep; docs/sweeps.md).

One result file per trial under ``--out`` (a rerun skips the trials done and says so), then
``summary.md``, ``summary.json`` and ``summary.png``. The trials run on a local process pool
(``--workers N``) or on Ray (``--ray`` starts a local one; ``--ray ADDRESS`` joins a cluster).
"""

from __future__ import annotations

import sys


def add_pool_options(p, default_workers: int = 2) -> None:
    """``--workers N`` and ``--ray [ADDRESS]``, as sweep, identify and experiment spell them."""
    p.add_argument("--workers", type=int, default=default_workers,
                   help="processes of the local pool, or CPUs of the local Ray that --ray starts "
                        f"(default {default_workers})")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="run the trials on Ray: without ADDRESS a local Ray of --workers CPUs started (and stopped) "
                        "by the command, with one an existing cluster ('auto', 'ray://HOST:10001'); by default "
                        "(no --ray) the local process pool (needs the [ray] extra)")


def register(sub) -> None:
    p = sub.add_parser("sweep", help="run a grid or random search of experiments from a spec file",
                       description="Run every point of a sweep spec (TOML: [fixed] values and a [grid] or [random] "
                                   "of dotted keys, experiment.<ExperimentConfig field> or gait.<section>.<key>; "
                                   "docs/sweeps.md) with the lockstep experiments, one result file per trial. "
                                   "Rerunning skips the trials already done (a corrupt or stale file is redone). "
                                   "Writes summary.md, summary.json and summary.png.")
    p.add_argument("spec", help="the sweep spec (TOML)")
    p.add_argument("--out", default=None, help="output folder (default: runs/sweep-<spec name>)")
    add_pool_options(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar (the log lines stay)")
    p.add_argument("--check", action="store_true", help="check the spec and list its points; run nothing")
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from mav_sim_stub.experiments.pool import PoolError, make_pool
    from mav_sim_stub.experiments.sweep import SweepError, SweepSpec, run_sweep

    try:
        spec = SweepSpec.load(args.spec)
    except SweepError as exc:
        print(f"morphogear sweep: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{Path(args.spec).stem}"
    if args.check:
        points = spec.points()
        trials = sum(len(p.tasks()) for p in points)
        robot = spec.base_point().config.sim_robot_label()
        print(f"{spec.path}: {spec.mode}, {len(points)} points, {trials} trials; robot: {robot}")
        for p in points:
            print(f"  {p.id}: " + (", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v!r}"
                                             for k, v in p.values) or "(fixed values)")
                  + f"  [{', '.join(p.config.gaits)} on {p.config.path}, {p.config.trials} trials]")
        return 0
    try:
        pool = make_pool(args.workers, ray=args.ray is not None, address=args.ray or None)
    except PoolError as exc:
        print(f"morphogear sweep: {exc}", file=sys.stderr)
        return 2
    with pool:
        res = run_sweep(spec, out, pool, progress=not args.no_progress, log=lambda s: print(s, flush=True))
    if res.report.failed:
        print(f"morphogear sweep: {len(res.report.failed)} trials raised (listed in {out / 'summary.md'}); "
              "rerun to retry them", file=sys.stderr)
        return 1
    return 0
