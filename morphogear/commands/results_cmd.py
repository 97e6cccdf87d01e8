"""``morphogear results``: regenerate the project's figures into ``docs/results/``.

Every figure the documentation points at comes from here, never typed by hand: the paper's
protocol (Tables I-IV, the companion with line keeping off), line keeping and calibration side
by side, the rotor-assisted canter, the calibration in simulation, the lockstep runner's speed,
the identification of the simulated robot against the paper's tables (its held-out
comparison), a sweep example and, with ``--demo``, the demo's path picture. Each part writes its own folder (its
``results.md``, ``results.json`` and plots, as ``morphogear experiment`` writes them), and
``index.md`` lists them with the command that made each, the date and the commit.

    morphogear results [--out docs/results] [--only paper,compare,assist,calibration,speed,identify,sweep] [--demo]
    make results
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

PARTS = ("paper", "compare", "assist", "calibration", "speed", "identify", "sweep")
# the trial files of the identification and the sweep example (hundreds of small JSON files,
# resumable) stay out of docs/: only their reports are copied there
CACHE = Path("runs") / "results-cache"
REPO = Path(__file__).resolve().parents[2]      # a source checkout's root (bench/ is there)
SWEEP_EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "sweeps" / "servo_stiffness.toml"
# the identification behind the bundled robot: it starts from the 1200 Hz friction-spread fit's
# robot (docs/results/identify_walk_axis_fit_1200/, copied into the examples so that the run does
# not depend on what docs/results/ holds) and fits ten values at the prediction's physics rate,
# the trot and the gallop walking along a leg's axis
IDENTIFY_START = Path(__file__).resolve().parents[1] / "examples" / "sim_robots" / "walk_axis_fit_1200.toml"
IDENTIFY_ARGS = ("--fit", "servo_saturation_error_deg,servo_damping_ratio,hip_yaw_zero_sigma_deg,backlash_deg,"
                          "com_forward_m,com_right_m,friction_mid,placement_yaw_sigma_deg,friction_trial_spread,"
                          "friction_patch_sigma",
                 "--walk-axis", "paper", "--candidates", "24", "--startup", "4", "--fit-physics-hz", "1200")


def _as_typed(path: Path) -> Path:
    """``path`` relative to the working folder when it is under it (the path a reader types)."""
    try:
        return path.relative_to(Path.cwd())
    except ValueError:
        return path


def register(sub) -> None:
    p = sub.add_parser("results", help="regenerate the figures the docs point at (docs/results/)",
                       description="Run the experiments, the calibration and the speed bench whose figures the "
                                   "documentation cites, into one folder with an index naming the command, the date "
                                   "and the commit of each. Takes about half an hour (a few minutes with --quick). "
                                   "Needs the [sim] extra.")
    p.add_argument("--out", default="docs/results", help="where the results go")
    p.add_argument("--only", default=",".join(PARTS),
                   help=f"comma-separated parts to run, from {', '.join(PARTS)}")
    p.add_argument("--trials", type=int, default=7, help="trials per gait and setting (the paper's 7)")
    p.add_argument("--seed", type=int, default=0, help="the experiments' robot and trials")
    p.add_argument("--quick", action="store_true",
                   help="a smoke run: 1 trial of 0.42 m per setting (the figures mean nothing)")
    p.add_argument("--demo", action="store_true",
                   help="also run 'morphogear demo' (real time, about 2 min) for its path picture")
    p.add_argument("--workers", type=int, default=2,
                   help="local processes for the trials of the experiments, identify and the sweep (1: the "
                        "experiments' trials one after the other; their results are the same either way)")
    p.set_defaults(func=run)


CODE_PATHS = tuple(f":/{p}" for p in ("foundation", "modes", "companion", "mav_sim_stub", "morphogear", "bench",
                                         "pyproject.toml"))


def commit_label() -> str:
    """The checkout's commit (short), marked when the code has uncommitted changes (the
    packages, the params and the benches: not the results a run is writing); an installed
    package's version when there is no git."""
    here = Path(__file__).resolve().parent
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True,
                             timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", *CODE_PATHS],
                               cwd=here, capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        sha, dirty = "", ""
    if not sha:
        from importlib.metadata import version

        return f"package {version('morphogear')}"
    return sha + (" (with uncommitted changes)" if dirty else "")


def run(args) -> int:
    from mav_sim_stub.experiments.pool import LocalPool, PoolError

    workers = getattr(args, "workers", 2)
    try:
        pool = LocalPool(workers)         # refuses a count below 1; spawns nothing until used
        if workers == 1:
            pool = None                   # the experiments' trials one after the other
    except PoolError as exc:
        print(f"morphogear results: {exc}", file=sys.stderr)
        return 2
    try:
        return _run(args, pool)
    finally:
        if pool is not None:
            pool.close()


def _run(args, pool) -> int:
    from mav_sim_stub.experiments import ExperimentConfig, run_comparison, run_experiment

    wflag = f" --workers {pool.workers}" if pool is not None else ""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    parts = [x.strip() for x in args.only.split(",") if x.strip()]
    bad = [x for x in parts if x not in PARTS]
    if bad:
        print(f"morphogear results: unknown part(s) {bad}: choose from {', '.join(PARTS)}", file=sys.stderr)
        return 2
    commit = commit_label()          # the code that runs: read at the start, not after the runs
    trials = 1 if args.quick else args.trials
    dist = {"distance_m": 0.42} if args.quick else {}
    steps = {"right_angle_steps": 1} if args.quick else {}
    seed = args.seed
    quick = " --distance 0.42" if args.quick else ""
    rows: list[dict] = []
    t_all = time.monotonic()

    def log(s):
        print(s, flush=True)

    def done(title: str, folder: str, command: str, note: str = "") -> None:
        rows.append({"title": title, "folder": folder, "command": command, "note": note,
                     "finished": time.strftime("%Y-%m-%d %H:%M:%S")})
        print(f"== {title}: {out / folder} ({time.monotonic() - t_all:.0f} s so far)", flush=True)

    if "paper" in parts:
        run_experiment(ExperimentConfig(trials=trials, seed=seed, **dist), out / "paper_straight", log=log, pool=pool)
        done("The paper's protocol, straight line (Tables I-III)", "paper_straight",
             f"morphogear experiment --gait all --trials {trials} --seed {seed}{quick}{wflag} --out {out / 'paper_straight'}")
        run_experiment(ExperimentConfig(gaits=("trot",), path="right-angle", trials=trials, seed=seed, **steps),
                       out / "paper_right_angle", log=log, pool=pool)
        done("The paper's protocol, right angle (Table IV)", "paper_right_angle",
             f"morphogear experiment --gait trot --path right-angle --trials {trials} --seed {seed}"
             f"{' --steps 1' if args.quick else ''}{wflag} --out {out / 'paper_right_angle'}")
    cal_file = out / "calibration" / f"calibration_sim_seed{seed}.toml"
    if "calibration" in parts or "compare" in parts:
        _calibrate(out / "calibration", cal_file, seed, log)
        done("The hip-yaw calibration in simulation", "calibration",
             f"morphogear calibrate --sim --seed {seed} --from-zero --file {cal_file}")
    if "compare" in parts:
        from foundation.params import load_calibration, load_robot

        cal = load_calibration(cal_file, load_robot().leg_names)
        offsets = tuple(tuple(float(v) for v in row) for row in cal.offsets_rad)
        variants = ("open", "closed", "closed-ticks", "calibrated", "calibrated-closed", "calibrated-closed-odometry")
        run_comparison(ExperimentConfig(trials=trials, seed=seed, **dist), out / "compare_straight", variants,
                       calibration_rad=offsets, calibration_source=f"{cal.source}, {cal_file.name}", log=log,
                       pool=pool)
        done("Line keeping and calibration side by side, straight line", "compare_straight",
             f"morphogear experiment --gait all --trials {trials} --seed {seed}{quick}{wflag} --compare {','.join(variants)} "
             f"--calibrated {cal_file} --out {out / 'compare_straight'}")
        ra = ("open", "closed", "closed-ticks", "calibrated-closed")
        run_comparison(ExperimentConfig(gaits=("trot",), path="right-angle", trials=trials, seed=seed, **steps),
                       out / "compare_right_angle", ra, calibration_rad=offsets,
                       calibration_source=f"{cal.source}, {cal_file.name}", log=log, pool=pool)
        done("Line keeping and calibration side by side, right angle", "compare_right_angle",
             f"morphogear experiment --gait trot --path right-angle --trials {trials} --seed {seed}{wflag} --compare "
             f"{','.join(ra)} --calibrated {cal_file} --out {out / 'compare_right_angle'}")
    if "assist" in parts:
        run_experiment(ExperimentConfig(gaits=("canter",), trials=trials, seed=seed, assist=(0.0, 0.2, 0.4), **dist),
                       out / "assist_canter", log=log, pool=pool)
        done("The rotor-assisted canter", "assist_canter",
             f"morphogear experiment --gait canter --assist 0,0.2,0.4 --trials {trials} --seed {seed}{quick}{wflag} "
             f"--out {out / 'assist_canter'}")
    if "speed" in parts:
        _speed(out / "speed", args.quick, log)
        done("The lockstep runner's speed", "speed",
             f"python bench/sim_rtf.py{' --distance 0.42' if args.quick else ''}")
    if "identify" in parts:
        command = _identify(out / "identify", args.quick, getattr(args, "workers", 2), log)
        done("The simulated robot identified against Tables I-II, Tables III-IV held out", "identify", command)
    if "sweep" in parts:
        command = _sweep(out / "sweep_example", args.quick, getattr(args, "workers", 2), log)
        done("A sweep: the servos' stiffness and the trot's and gallop's path error", "sweep_example", command)
    if args.demo:
        _demo(out, log)
        done("The demo mission", "demo", "morphogear demo")
    _index(out, rows, args, commit)
    print(f"wrote {out / 'index.md'} ({time.monotonic() - t_all:.0f} s)")
    return 0


def _identify(folder: Path, quick: bool, workers: int, log) -> str:
    """``morphogear identify`` (its defaults; --quick: a two-candidate smoke run) with its trial
    files in the cache, its report copied into ``folder``; returns the command."""
    import argparse
    import shutil

    from morphogear.commands import identify_cmd

    p = argparse.ArgumentParser()
    identify_cmd.register(p.add_subparsers())
    cache = CACHE / ("identify-quick" if quick else "identify")
    argv = ["identify", "--out", str(cache), "--workers", str(workers), "--no-progress",
            "--start", str(_as_typed(IDENTIFY_START)), *IDENTIFY_ARGS]
    if quick:
        argv += ["--candidates", "2", "--startup", "1", "--trials", "1", "--distance", "0.42", "--steps", "1",
                 "--fit-seeds", "0", "--predict-seeds", "0", "--bootstrap", "20"]
    args = p.parse_args(argv)
    args.report_path = str(folder / "results.md")
    if args.func(args) != 0:
        raise RuntimeError("morphogear identify failed")
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("results.md", "results.json", "identify.png", "sim_robot.toml"):
        shutil.copyfile(cache / name, folder / name)
    log((folder / "results.md").read_text()[-3000:])
    return identify_cmd.command_line(args)


def _sweep(folder: Path, quick: bool, workers: int, log) -> str:
    """``morphogear sweep`` of the example spec (--quick: one short trial per point), its trial
    files in the cache, its summary copied into ``folder``; returns the command."""
    import shutil

    from mav_sim_stub.experiments.pool import LocalPool
    from mav_sim_stub.experiments.sweep import SweepSpec, run_sweep

    spec = SweepSpec.load(_as_typed(SWEEP_EXAMPLE))
    if quick:
        import dataclasses

        spec = dataclasses.replace(spec, fixed=tuple({**dict(spec.fixed), "experiment.trials": 1,
                                                      "experiment.distance_m": 0.42}.items()))
    cache = CACHE / ("sweep-quick" if quick else "sweep")
    with LocalPool(workers) as pool:
        run_sweep(spec, cache, pool, progress=False, log=log)
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("summary.md", "summary.json", "summary.png"):
        shutil.copyfile(cache / name, folder / name)
    shutil.copyfile(folder / "summary.md", folder / "results.md")
    rel = "morphogear/examples/sweeps/servo_stiffness.toml"
    return f"morphogear sweep {rel} --workers {workers}" + (" (--quick: 1 trial of 0.42 m per point)" if quick else "")


def _calibrate(folder: Path, cal_file: Path, seed: int, log) -> None:
    from mav_sim_stub.experiments.calibration import hip_yaw_error_deg, run_calibration

    folder.mkdir(parents=True, exist_ok=True)
    if cal_file.exists():
        cal_file.unlink()
    res = run_calibration(seed, None, save_to=cal_file, source=f"sim seed {seed}")
    lines = [f"# The hip-yaw calibration of the experiments' robot (seed {seed})", "",
             "The companion's own CALIBRATE on the lockstep robot, from no calibration; its result lines:", ""]
    lines += [f"    {x}" for x in res.lines]
    if res.ok and res.result:
        r = res.result
        lines += ["", "| leg | correction, deg | sigma, deg | sim truth, deg | left after, deg |", "|---|---|---|---|---|"]
        from foundation.params import load_robot

        for i, name in enumerate(load_robot().leg_names):
            truth = float(res.true_offsets_rad[i, 0]) * 57.29577951308232
            lines.append(f"| {name} | {r['correction_deg'][i]:+.3f} | {r['sigma_deg'][i]:.3f} | {truth:+.3f} | "
                         f"{truth - r['new_hip_yaw_deg'][i]:+.3f} |")
        lines += ["", f"Hip-yaw zero error, RMS over the legs: "
                      f"{hip_yaw_error_deg(res.true_offsets_rad, r['current_hip_yaw_deg']):.3f} deg before, "
                      f"{hip_yaw_error_deg(res.true_offsets_rad, r['new_hip_yaw_deg']):.3f} deg after."]
    else:
        lines += ["", f"Refused: {res.reason}"]
    (folder / "results.md").write_text("\n".join(lines) + "\n")
    (folder / "results.json").write_text(json.dumps({"ok": res.ok, "reason": res.reason, "lines": res.lines,
                                                     "result": res.result,
                                                     "true_offsets_deg": (res.true_offsets_rad * 57.29577951308232).tolist()},
                                                    indent=2))
    log("\n".join(lines))


def _speed(folder: Path, quick: bool, log) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    bench = REPO / "bench" / "sim_rtf.py"
    if not bench.exists():
        (folder / "results.md").write_text("bench/sim_rtf.py is not in this install (a source checkout has it).\n")
        return
    cmd = [sys.executable, str(bench), *(["--distance", "0.42"] if quick else [])]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
    text = p.stdout + (p.stderr if p.returncode else "")
    (folder / "results.md").write_text(f"# The lockstep runner's speed\n\n`{shlex.join(['python', 'bench/sim_rtf.py', *cmd[2:]])}`"
                                       f" printed (the machine's load is in the figures):\n\n```\n{text}```\n")
    log(text)


def _demo(out: Path, log) -> None:
    """``morphogear demo`` with its logs (joint CSV, tlog, MCAP: megabytes) in the cache; the
    docs keep its printout and its path picture."""
    import shutil

    folder, cache = out / "demo", CACHE / "demo"
    shutil.rmtree(cache, ignore_errors=True)
    folder.mkdir(parents=True, exist_ok=True)
    p = subprocess.run([sys.executable, "-m", "morphogear.cli", "demo", "--out", str(cache)], capture_output=True,
                       text=True, timeout=900)
    printed = p.stdout[-6000:].replace(str(cache.resolve()), str(cache)).replace(f"{REPO}/", "")
    (folder / "results.md").write_text(f"# The demo mission\n\n`morphogear demo` printed (its logs stay in "
                                       f"`{cache}`):\n\n```\n{printed}```\n\n![the demo's path](path.png)\n")
    if (cache / "path.png").exists():
        shutil.copyfile(cache / "path.png", folder / "path.png")
        shutil.copyfile(cache / "path.png", out / "demo_path.png")
    log(p.stdout[-2000:])


def _index(out: Path, rows: list[dict], args, commit: str | None = None) -> None:
    """index.md: what each part is, the command that made it, when, at which commit (``commit``,
    default the checkout's now)."""
    old = out / "index.json"
    kept = json.loads(old.read_text()) if old.exists() else []
    mine = {r["folder"] for r in rows}
    commit = commit or commit_label()
    rows = [dict(r, commit=commit) for r in rows]
    allrows = [r for r in kept if r["folder"] not in mine] + rows
    order = ["paper_straight", "paper_right_angle", "identify", "calibration", "compare_straight",
             "compare_right_angle", "assist_canter", "sweep_example", "speed", "demo"]
    allrows.sort(key=lambda r: order.index(r["folder"]) if r["folder"] in order else 99)
    old.write_text(json.dumps(allrows, indent=2))
    lines = ["# Results", "",
             "Generated by `morphogear results` (`make results`); every figure the documentation points at is "
             "in one of these folders, with the command that made it. Regenerate a part with "
             "`morphogear results --only PART`.", ""]
    if args.quick:
        lines += ["**Smoke run (`--quick`): one short trial per setting; the figures mean nothing.**", ""]
    lines += ["| part | command | made | commit |", "|---|---|---|---|"]
    for r in allrows:
        lines.append(f"| [{r['title']}]({r['folder']}/results.md) | `{r['command']}` | {r['finished']} | {r['commit']} |")
    if (out / "demo_path.png").exists():
        lines += ["", "![the demo's path](demo_path.png)"]
    (out / "index.md").write_text("\n".join(lines) + "\n")
