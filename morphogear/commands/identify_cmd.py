"""``morphogear identify``: fit the simulated robot's uncertain physics to the paper's Tables I and
II, predict Tables III and IV as held-out data (mav_sim_stub.experiments.identify;
docs/identification.md).

Writes ``results.md`` (the fitted values, their spread, the rate check, predicted against
measured, the command), ``results.json``, ``identify.png`` and the fitted ``sim_robot.toml``
(with the command, commit and date that made it) into ``--out``; ``--save`` also writes that
file into the params folder, where it becomes the experiments' default robot.
"""

from __future__ import annotations

import sys

from morphogear.commands.common import add_params_option, add_walk_axis_option
from morphogear.commands.sweep_cmd import add_pool_options


def _names(text: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in text.split(",") if x.strip())


def _numerals(text: str) -> tuple[str, ...]:
    return tuple(t.strip().upper() for t in text.split(",") if t.strip())


def _ints(text: str) -> tuple[int, ...]:
    import argparse

    try:
        return tuple(int(x) for x in _names(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers, got {text!r}") from None


def register(sub) -> None:
    from mav_sim_stub.experiments.identify import (
        DEFAULT_FIT,
        DEFAULT_FIT_TABLES,
        PARAMETERS,
        TABLES,
    )

    p = sub.add_parser("identify", help="fit the simulated robot to the paper's Tables I-II, predict III-IV",
                       description="System identification: Optuna's TPE proposes values of the simulated robot's "
                                   "uncertain physics, each candidate walks the paper's straight trot and canter "
                                   "(Tables I-II; --fit-tables picks others) on every fit seed (one robot per "
                                   "seed), and its score is the distance of the per-trial RMSEs and maxima to the "
                                   "paper's. The best candidate then predicts the gallop and the right angle "
                                   "(Tables III-IV, held out) at the default physics rate. One result file per "
                                   "trial: a rerun resumes.")
    p.add_argument("--out", default="runs/identify", help="output folder (the report, the trial files)")
    p.add_argument("--fit", type=_names, default=DEFAULT_FIT, metavar="LIST",
                   help=f"the parameters to fit, comma-separated from {', '.join(PARAMETERS)} (default: "
                        f"{','.join(DEFAULT_FIT)}); the others keep the starting robot's values")
    p.add_argument("--fit-tables", type=_numerals, default=DEFAULT_FIT_TABLES, metavar="LIST",
                   help=f"the paper's tables the score fits, comma-separated numerals from {', '.join(TABLES)} "
                        f"(default: {','.join(DEFAULT_FIT_TABLES)}); the others are held out and predicted. "
                        "I,II,IV asks whether one robot of the model reaches the right angle's errors as well")
    p.add_argument("--distance-weight", type=float, default=0.0, metavar="W",
                   help="add W times the distance term to the score: the mean squared log of each fit trial's "
                        "distance walked over the distance commanded (the paper's walks covered their metre; "
                        "a robot that slips short of it is unlike the paper's); 0: the errors only")
    p.add_argument("--candidates", type=int, default=12, help="candidates the optimiser tries")
    p.add_argument("--recheck", type=int, default=0, metavar="K",
                   help="walk the K best candidates again on the fit tables and seeds at the prediction's physics "
                        "rate and keep the best there (the fit's faster rate ranks near candidates differently); "
                        "0: the best at the fit's rate")
    p.add_argument("--startup", type=int, default=6, help="random candidates before TPE models the scores")
    p.add_argument("--fit-seeds", type=_ints, default=(0, 1), metavar="LIST",
                   help="the robots each candidate walks (default: 0,1)")
    p.add_argument("--predict-seeds", type=_ints, default=(0, 1, 2), metavar="LIST",
                   help="the robots of the prediction (default: 0,1,2)")
    p.add_argument("--trials", type=int, default=7, help="trials per table and robot (the paper's 7)")
    add_walk_axis_option(p)
    p.add_argument("--distance", type=float, default=1.0, help="straight-line length, m (the paper's 1)")
    p.add_argument("--steps", type=int, default=4, help="right angle: steps per leg (the paper's 4)")
    p.add_argument("--fit-physics-hz", type=float, default=400.0,
                   help="the physics rate of the fit (the held-out prediction runs at --predict-physics-hz)")
    p.add_argument("--predict-physics-hz", type=float, default=None,
                   help="the physics rate of the rate check and the prediction (default: the default 1200 Hz)")
    p.add_argument("--sampler-seed", type=int, default=0, help="the optimiser's seed")
    p.add_argument("--bootstrap", type=int, default=2000, help="bootstrap resamples of the held-out spread")
    add_params_option(p)
    p.add_argument("--start", metavar="FILE", default=None,
                   help="the sim_robot.toml the fit starts from (its values are the first candidate; the values "
                        "not fitted stay its); default: the params folder's, the experiments' default robot")
    p.add_argument("--save", action="store_true",
                   help="also write the fitted sim_robot.toml into the params folder (--params, else "
                        "$MORPHOGEAR_PARAMS, else a source checkout's bundled params): the experiments' default robot")
    add_pool_options(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bars (the log lines stay)")
    p.set_defaults(func=run)


def command_line(args) -> str:
    """The command that reproduces this run, every setting spelled out."""
    import shlex

    from mav_sim_stub.experiments.identify import DEFAULT_FIT_TABLES

    parts = ["morphogear", "identify", "--fit", ",".join(args.fit)]
    if tuple(args.fit_tables) != DEFAULT_FIT_TABLES:
        parts += ["--fit-tables", ",".join(args.fit_tables)]
    if args.distance_weight:
        parts += ["--distance-weight", f"{args.distance_weight:g}"]
    parts += ["--walk-axis", args.walk_axis]     # spelled out whatever the default
    if args.recheck:
        parts += ["--recheck", str(args.recheck)]
    parts += ["--candidates", str(args.candidates),
             "--startup", str(args.startup), "--fit-seeds", ",".join(map(str, args.fit_seeds)),
             "--predict-seeds", ",".join(map(str, args.predict_seeds)), "--trials", str(args.trials),
             "--fit-physics-hz", f"{args.fit_physics_hz:g}", "--sampler-seed", str(args.sampler_seed),
             "--bootstrap", str(args.bootstrap)]
    if args.distance != 1.0 or args.steps != 4:
        parts += ["--distance", f"{args.distance:g}", "--steps", str(args.steps)]
    if args.predict_physics_hz is not None:
        parts += ["--predict-physics-hz", f"{args.predict_physics_hz:g}"]
    if getattr(args, "start", None):
        parts += ["--start", str(args.start)]
    return shlex.join(parts)


def run(args) -> int:
    import json
    import time
    from pathlib import Path

    from foundation.params import ParamsError, check_params_writable
    from foundation.sim_robot_params import SIM_ROBOT_FILE, load_sim_robot, sim_robot_toml
    from mav_sim_stub.experiments import PAPER, ExperimentError
    from mav_sim_stub.experiments.identify import (
        IdentifyConfig,
        identify_markdown,
        plot_identify,
        run_identify,
        sim_robot_values,
    )
    from mav_sim_stub.experiments.pool import PoolError, make_pool
    from morphogear.commands.common import params_dir_of
    from morphogear.commands.results_cmd import commit_label

    try:
        icfg = IdentifyConfig(fit=args.fit, candidates=args.candidates, startup=args.startup,
                              fit_seeds=args.fit_seeds, predict_seeds=args.predict_seeds, trials=args.trials,
                              distance_m=args.distance, right_angle_steps=args.steps,
                              fit_physics_hz=args.fit_physics_hz, predict_physics_hz=args.predict_physics_hz,
                              sampler_seed=args.sampler_seed, bootstrap=args.bootstrap, fit_tables=args.fit_tables,
                              distance_weight=args.distance_weight, walk_axis=args.walk_axis,
                              recheck=args.recheck)
    except ExperimentError as exc:
        print(f"morphogear identify: {exc}", file=sys.stderr)
        return 2
    params = params_dir_of(args)
    try:
        start = load_sim_robot(args.start or params / SIM_ROBOT_FILE)
    except ParamsError as exc:
        print(f"morphogear identify: {exc}", file=sys.stderr)
        return 2
    if args.save:
        check_params_writable(params)
    out = Path(args.out)
    command = command_line(args)
    commit = commit_label()         # the code that runs: read at the start, not after a long run
    try:
        pool = make_pool(args.workers, ray=args.ray is not None, address=args.ray or None)
    except PoolError as exc:
        print(f"morphogear identify: {exc}", file=sys.stderr)
        return 2
    with pool:
        res = run_identify(icfg, out, pool, start=start, log=lambda s: print(s, flush=True),
                           progress=not args.no_progress)
    res["command"] = command
    res["commit"] = commit
    res["date_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    (out / "results.json").write_text(json.dumps(res, indent=2))
    (out / "results.md").write_text(identify_markdown(res, command))
    plot_identify(res, out / "identify.png")
    held = [f"Table {p['table']} {p['rmse_cm']['mean']:.1f}/{p['max_error_cm']['mean']:.1f} cm (paper "
            f"{p['paper']['rmse_cm']:g}/{p['paper']['max_error_cm']:g})" for p in res["prediction"].values() if p["held_out"]]
    fitted_names = [PAPER[t]["table"] for t in icfg.fitted_tables]
    held_names = [PAPER[t]["table"] for t in icfg.held_out_tables]
    prov = {"source": f"identified by morphogear identify (Tables {', '.join(fitted_names)} fitted, "
                      f"{', '.join(held_names)} held out)", "command": command,
            "commit": res["commit"], "date_utc": res["date_utc"], "report": getattr(args, "report_path", None) or str(out / "results.md"),
            "note": f"score {res['best']['score']:.3f}; held out: {'; '.join(held)}; target "
                    f"{'met' if res['target_met'] else 'not met'}"}
    comments = {"servos.saturation_error_deg": "fitted" if "servo_saturation_error_deg" in icfg.fit else "not fitted"}
    for key, field in (("joints.hip_yaw_zero_sigma_deg", "hip_yaw_zero_sigma_deg"),
                       ("joints.pitch_knee_zero_sigma_deg", "pitch_knee_zero_sigma_deg"),
                       ("joints.backlash_deg", "backlash_deg"), ("servos.damping_ratio", "servo_damping_ratio"),
                       ("mass.battery_share", "battery_share"), ("floor.friction_patch_sigma", "friction_patch_sigma"),
                       ("mocap.position_sigma_m", "mocap_position_sigma_m"),
                       ("placement.yaw_sigma_deg", "placement_yaw_sigma_deg")):
        comments[key] = "fitted" if field in icfg.fit else "not fitted"
    friction = {"friction_mid", "friction_trial_spread"} & set(icfg.fit)
    comments["floor.friction_min"] = comments["floor.friction_max"] = (
        "fitted" if len(friction) == 2 else "middle fitted" if "friction_mid" in friction else
        "spread fitted" if friction else "not fitted")
    comments["mass.com_offset_m"] = ("fitted" if {"com_forward_m", "com_right_m"} <= set(icfg.fit) else
                                     "forward fitted" if "com_forward_m" in icfg.fit else
                                     "right fitted" if "com_right_m" in icfg.fit else "not fitted")
    text = sim_robot_toml(sim_robot_values(res["fitted"]), prov, comments)
    (out / SIM_ROBOT_FILE).write_text(text)
    load_sim_robot(out / SIM_ROBOT_FILE)            # what was written reads back
    print(f"wrote {out / 'results.md'}, results.json, identify.png and {out / SIM_ROBOT_FILE}")
    if args.save:
        (params / SIM_ROBOT_FILE).write_text(text)
        print(f"saved the identified robot to {params / SIM_ROBOT_FILE}: the experiments' default robot")
    return 0
