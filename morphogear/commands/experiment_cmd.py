"""``morphogear experiment``: the paper's walking experiments, walked by the companion's own
program in the lockstep simulator (mav_sim_stub.experiments).

Writes ``results.json``, ``results.md`` (tables laid out like the paper's Tables I-IV with the
paper's figures beside ours) and PNG trajectory plots to ``--out``; ``--video`` adds a GIF of
the first trial of each gait when offscreen rendering (OSMesa) is available.
"""

from __future__ import annotations

import sys

from morphogear.commands.common import add_walk_axis_option
from morphogear.commands.sweep_cmd import add_pool_options


def register(sub) -> None:
    p = sub.add_parser(
        "experiment", help="run the paper's walking experiments in simulation",
        description="Walk the simulated MorphoGear with the paper's protocol (1 m straight line, or 4 trot "
        "steps forward then 4 to the right) and report the cross-track errors. Each trial runs the "
        "companion's own program (supervisor, gait engine, estimator, line keeping, rotor assist) on the "
        "simulated clock against the FC stub and the MuJoCo world; the protocol reaches it as WALK, "
        "WALK_TO and ROTOR_ASSIST commands from a client script, as on the robot. The simulated robot (its "
        "joint-error spreads, servo stiffness and damping, mass split and centre of mass, floor friction, mocap noise) is "
        "params_data/sim_robot.toml's, identified by 'morphogear identify'; the run prints which robot it simulates.")
    p.add_argument("--gait", default="all", choices=("trot", "canter", "gallop", "all"), help="the gait(s) to walk")
    p.add_argument("--path", default="straight", choices=("straight", "right-angle"), help="the paper's straight line or its right angle")
    p.add_argument("--trials", type=int, default=7, help="trials per gait (paper: 7)")
    p.add_argument("--seed", type=int, default=0, help="seed of the robot's errors and of the trials")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--distance", type=float, default=1.0, help="straight-line length, m (paper: 1)")
    p.add_argument("--steps", type=int, default=4, help="right-angle: steps per leg (paper: 4)")
    p.add_argument("--theta1-init-deg", type=float, default=30.0, help="standing femur angle (paper: 30)")
    p.add_argument("--hip-yaw-zero-sigma-deg", type=float, default=None,
                   help="calibration error, hip yaw (default: the simulated robot's, params_data/sim_robot.toml)")
    p.add_argument("--zero-sigma-deg", type=float, default=None,
                   help="calibration error, hip pitch and knee (default: the simulated robot's)")
    p.add_argument("--backlash-deg", type=float, default=None,
                   help="backlash per joint, 0 = none (default: the simulated robot's)")
    p.add_argument("--backlash-joints", default=None, choices=("hip_yaw", "all"),
                   help="joints with live backlash, all = 12 joints, ~25%% slower physics (default: the simulated "
                        "robot's)")
    p.add_argument("--hip-yaw-servo", choices=("MX-28", "MX-64", "MX-106"), default=None,
                   help="what-if: put this MX model on every hip yaw (default: the servo map in params)")
    p.add_argument("--closed-loop", nargs="?", const="cycles", choices=("cycles", "ticks", "walk-to"), default=None,
                   help="beyond the paper: the companion keeps each walk on its line from its ground estimate "
                   "(its line keeping, as morphogear companion --line-keeping): per-cycle corrections (cycles, "
                   "default), those plus the body trim within each cycle (ticks); or each leg of the path is a "
                   "WALK_TO, which also walks on until there (walk-to; it replaces the former 'steps', a "
                   "command re-aimed every step)")
    add_walk_axis_option(p)
    p.add_argument("--terrain", choices=("plane", "bumps"), default="plane",
                   help="floor: flat (the paper's lab) or a seeded heightfield with bumps")
    p.add_argument("--assist", type=_fractions, default=(), metavar="LIST",
                   help="rotor-assist sweep, comma-separated weight fractions (e.g. 0,0.2,0.4): each trial sends "
                   "ROTOR_ASSIST first, and the companion switches the FC stub to GUIDED_NOGPS, arms and spins "
                   "the rotors up to carry that share of the weight while the FC holds the body level; reports "
                   "sway and battery energy per metre too. The canter runs both plans on the same trials: the "
                   "paper's and the straight-body canter_assisted (refused below params_data/assist.toml "
                   "straight_canter_min_weight_fraction); a level above max_weight_fraction is refused by the "
                   "companion, and its row says so")
    p.add_argument("--calibrated", nargs="?", const="", default=None, metavar="FILE",
                   help="apply the joint zero corrections of morphogear calibrate (default file: "
                   "params_data/calibration_sim_seed<SEED>.toml; it must be for this seed's robot)")
    p.add_argument("--pose-source", choices=("mocap", "estimator", "odometry"), default="mocap",
                   help="what reaches the companion: the mocap at 50 Hz (default; its estimator fuses it with leg "
                   "odometry and the FC's yaw, and 'estimator' says the same), or nothing (odometry: its estimate "
                   "is leg odometry and the FC's yaw alone)")
    p.add_argument("--pose-delay-ms", type=float, default=0.0, metavar="MS",
                   help="the mocap reaches the companion this much after it was taken (a mocap system's and a "
                        "network's latency; default 0). bench/trim_latency.py sweeps it")
    p.add_argument("--physics-hz", type=float, default=None, metavar="HZ",
                   help="the world's physics rate (default 1200, foundation/rates.py); a whole multiple of the "
                        "FC's 400 Hz loop")
    p.add_argument("--compare", nargs="?", const="default", default=None, metavar="LIST",
                   help="run variants side by side on the same seeds into OUT/<variant>/ and one results.md: "
                   "comma-separated from open, closed, closed-estimator, closed-odometry, closed-ticks, "
                   "closed-ticks-odometry, calibrated, "
                   "calibrated-closed, calibrated-closed-odometry, each also as <variant>-assist<F> (walked with "
                   "the rotors carrying F of the weight, e.g. closed-assist0.4; the table then has sway and "
                   "energy) (default: open, closed, calibrated, calibrated-closed, calibrated-closed-odometry)")
    p.add_argument("--video", action="store_true", help="render trial 1 of each gait to a GIF (needs libosmesa6)")
    add_pool_options(p, default_workers=1)
    p.epilog = ((p.epilog or "") + "With --workers N (N > 1) or --ray, each gait's trials run side by side on that pool: "
                "the results are the same as one after the other (every trial draws its own seeds), and the "
                "trials' lines come as they finish.")
    p.set_defaults(func=run)


def _fractions(text: str) -> tuple[float, ...]:
    import argparse
    import math

    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not vals or any(not math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"expected comma-separated finite numbers, got {text!r}")
    return vals


def _prepare_gl() -> None:
    # Must run before anything imports mujoco (importing mav_sim_stub.physics does): MuJoCo and
    # PyOpenGL pick their GL platform at import time.
    import os

    os.environ.setdefault("MUJOCO_GL", "osmesa")
    if os.environ["MUJOCO_GL"] == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


def run(args) -> int:
    if args.video:
        _prepare_gl()
        from mav_sim_stub.physics.video import video_unavailable_reason

        why = video_unavailable_reason()
        if why:
            print(f"morphogear experiment: --video unavailable: {why}; running without video",
                  file=sys.stderr)
            args.video = False
    from mav_sim_stub.experiments import GAITS, ExperimentConfig, ExperimentError, run_experiment
    from mav_sim_stub.experiments.pool import PoolError

    gaits = GAITS if args.gait == "all" else (args.gait,)
    if args.path == "right-angle" and args.gait == "all":
        print("morphogear experiment: the paper walks the right angle with the trot only; running trot",
              file=sys.stderr)
        gaits = ("trot",)
    from mav_sim_stub.experiments import DEFAULT_VARIANTS, run_comparison

    try:
        cal, source = _calibration(args)
        cfg = _config(args, gaits, ExperimentConfig)
        if args.compare is not None:
            variants = DEFAULT_VARIANTS if args.compare == "default" else tuple(
                v.strip() for v in args.compare.split(",") if v.strip())
            if cal is None and any(v.startswith("calibrated") for v in variants):
                cal, source = _calibration(args, required=True)
        if cal is not None and args.compare is None:
            import dataclasses

            cfg = dataclasses.replace(cfg, calibration_rad=cal, calibration_source=source)
        pool = _pool(args)
    except (ExperimentError, PoolError) as exc:
        print(f"morphogear experiment: {exc}", file=sys.stderr)
        return 2
    log = lambda s: print(s, flush=True)      # noqa: E731
    try:
        if args.compare is not None:
            run_comparison(cfg, args.out, variants, calibration_rad=cal, calibration_source=source, log=log,
                           pool=pool)
        else:
            run_experiment(cfg, args.out, log=log, pool=pool)
    except ExperimentError as exc:
        print(f"morphogear experiment: {exc}", file=sys.stderr)
        return 2
    finally:
        if pool is not None:
            pool.close()
    return 0


def _pool(args):
    """The pool --workers / --ray ask for, or None: one trial after the other."""
    from mav_sim_stub.experiments.pool import make_pool

    if args.ray is None and args.workers == 1:
        return None
    return make_pool(args.workers, ray=args.ray is not None, address=args.ray or None)


def _calibration(args, required: bool = False):
    """(offsets (4, 3) as nested tuples, source) from --calibrated, or (None, "")."""
    from pathlib import Path

    from foundation.params import default_params_dir, load_calibration
    from mav_sim_stub.experiments import ExperimentError
    from morphogear.commands.calibrate_cmd import sim_calibration_name

    if args.calibrated is None and not required:
        return None, ""
    path = Path(args.calibrated) if args.calibrated else default_params_dir() / sim_calibration_name(args.seed)
    if not path.exists():
        raise ExperimentError(f"no calibration {path}: run morphogear calibrate --sim --seed {args.seed} first")
    from foundation.params import load_robot

    cal = load_calibration(path, load_robot().leg_names)
    want = f"sim seed {args.seed}"
    if cal.source != want:
        raise ExperimentError(f"{path} is a calibration of {cal.source!r}; this experiment's robot is {want!r}")
    return tuple(tuple(float(v) for v in row) for row in cal.offsets_rad), f"{cal.source}, {path.name}"


def _config(args, gaits, ExperimentConfig):
    # the simulated robot's values (params_data/sim_robot.toml) unless an option sets one
    robot = {k: v for k, v in (("hip_yaw_zero_sigma_deg", args.hip_yaw_zero_sigma_deg),
                               ("pitch_knee_zero_sigma_deg", args.zero_sigma_deg),
                               ("backlash_deg", args.backlash_deg)) if v is not None}
    if args.backlash_joints is not None:
        robot["backlash_joints"] = ("hip_yaw", "hip_pitch", "knee") if args.backlash_joints == "all" else ("hip_yaw",)
    return ExperimentConfig(gaits=gaits, path=args.path, trials=args.trials, seed=args.seed,
                           distance_m=args.distance, right_angle_steps=args.steps,
                           theta1_init_deg=args.theta1_init_deg, **robot,
                           hip_yaw_servo=args.hip_yaw_servo, closed_loop=args.closed_loop is not None,
                           closed_loop_mode=args.closed_loop or "cycles", walk_axis=args.walk_axis,
                           terrain=args.terrain, pose_source=args.pose_source,
                           pose_delay_s=args.pose_delay_ms / 1000.0, physics_hz=args.physics_hz,
                           video=args.video, assist=args.assist)
