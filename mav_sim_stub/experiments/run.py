"""Running experiments: every trial of every gait, the variants side by side, the rotor-assist
sweeps; each writes ``results.json``, ``results.md`` and its plots into its output folder."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from foundation.params import GaitParams, RobotParams

from .config import (
    ASSIST_SUFFIX,
    ASSIST_VARIANTS,
    DEFAULT_VARIANTS,
    PAPER,
    PLAN_LABEL,
    TARGETS,
    VARIANT_OF,
    ExperimentConfig,
    ExperimentError,
    experiment_gait_params,
    variant_config,
    variant_label,
)
from .metrics import assist_summary, overall, planned_path_error, pose_error_summary
from .pool import TaskFailed
from .report import (
    comparison_markdown,
    config_json,
    plot_assist,
    plot_trajectories,
    results_markdown,
    trial_json,
)
from .trial import TrialResult, run_trial


class _Job(NamedTuple):
    """One trial to run: what :func:`.trial.run_trial` takes (``video``: the GIF to render, or None)."""

    cfg: ExperimentConfig
    gait: str
    trial: int
    robot: RobotParams
    gait_params: GaitParams
    video: Path | None
    assist: float | None


def _run_job(job: _Job, log: Callable[[str], None] | None = None) -> TrialResult:
    return run_trial(job.cfg, job.gait, job.trial, robot=job.robot, gait_params=job.gait_params,
                     video_path=job.video, log=log, assist=job.assist)


def _trial_task(task: tuple[int, _Job]) -> TrialResult:
    """One trial in a pool's worker: ``(index, job)``, a job without a video (a trial with one
    runs in the caller's process: :meth:`_Trials.run`)."""
    return _run_job(task[1])


class _Trials:
    """Runs a batch of trials one after the other, or on ``pool`` (a :mod:`.pool` pool: local
    processes or Ray). Each trial draws its own seeds from (seed, gait, path, trial), so the
    results are the same either way; they come back in the batch's order, and ``done(job,
    result)`` is called as each finishes (in the order they finish on a pool). A trial that
    renders a video runs in this process either way.

    Raises (from :meth:`run`): ExperimentError: a trial raised on the pool (a bug: the trial
    runner never raises for what happens in the world), with the trial and the traceback.
    """

    def __init__(self, pool, log: Callable[[str], None]):
        self.pool, self.log = pool, log

    def run(self, jobs: list[_Job], done: Callable[[_Job, TrialResult], None]) -> list[TrialResult]:
        got: dict[int, TrialResult] = {}
        # here: every trial without a pool (or with a single one), else those that render a
        # video (its GIF lands in this machine's output folder, a Ray worker may be another
        # machine, and its lines reach this log)
        on_pool = self.pool is not None and len(jobs) > 1
        for i, job in enumerate(jobs):
            if not on_pool or job.video is not None:
                got[i] = _run_job(job, self.log)
                done(job, got[i])
        rest = [(i, job) for i, job in enumerate(jobs) if i not in got]
        if rest:
            for (i, job), outcome in self.pool.run(_trial_task, rest):
                if isinstance(outcome, TaskFailed):
                    raise ExperimentError(f"trial {job.trial} of {job.gait} raised on the pool: {outcome.error}\n"
                                          f"{outcome.traceback}")
                got[i] = outcome
                done(job, outcome)
        return [got[i] for i in range(len(jobs))]

    def batched(self, keys: list, jobs_of: Callable[[object], list[_Job]],
                done: Callable[[_Job, TrialResult], None]) -> Callable[[object], list[TrialResult]]:
        """The trials of every key, for the caller to take key by key: ``get(key)`` runs that
        key's trials when asked, one after the other (so the lines of a key's trials come just
        before its summary); on a pool every key's trials go at once, when the first is asked
        for, so the workers stay busy across keys."""
        if len(set(keys)) != len(keys):
            raise ExperimentError(f"listed twice: {sorted({k for k in keys if keys.count(k) > 1}, key=str)}")
        if self.pool is None:
            return lambda key: self.run(jobs_of(key), done)
        cache: dict = {}

        def get(key):
            if not cache:
                jobs = [(key_, job) for key_ in keys for job in jobs_of(key_)]
                results = self.run([job for _, job in jobs], done)
                for (key_, _), r in zip(jobs, results, strict=True):
                    cache.setdefault(key_, []).append(r)
            return cache[key]

        return get


def run_experiment(cfg: ExperimentConfig, out_dir: str | Path, *, log: Callable[[str], None] = print,
                   robot: RobotParams | None = None, pool=None) -> dict:
    """Run every trial, write results.json, results.md and the PNG plots; return the results.

    ``pool``: run each gait's trials on it (:func:`.pool.make_pool`: local processes or Ray; the
    caller closes it); the results are the same as one after the other (None)."""
    return _run_experiment(cfg, out_dir, log, robot, _Trials(pool, log))


def _run_experiment(cfg: ExperimentConfig, out_dir: str | Path, log: Callable[[str], None],
                    robot: RobotParams | None, runner: _Trials) -> dict:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    robot = cfg.robot(robot)
    gp = experiment_gait_params(cfg.theta1_init_deg)
    errors = cfg.error_model().draw(cfg.seed)
    servo_map = {j: robot.servo(robot.legs[0].name, j).model for j in ("hip_yaw", "hip_pitch", "knee")}
    label = cfg.sim_robot_label()
    log(f"robot: {label}")
    log(f"servos: {servo_map}; errors: hip-yaw zero sigma {cfg.hip_yaw_zero_sigma_deg:g} deg, "
        f"pitch/knee {cfg.pitch_knee_zero_sigma_deg:g} deg, backlash {cfg.backlash_deg:g} deg on {', '.join(cfg.backlash_joints)}; "
        f"servo saturation at {cfg.servo_saturation_error_deg:g} deg, damping ratio {cfg.servo_damping_ratio:g}; "
        f"centre of mass {1000 * cfg.com_offset_m[0]:g} mm forward, {1000 * cfg.com_offset_m[1]:g} mm right")
    results: dict = {"servos": servo_map, "robot": label, "config": config_json(cfg), "robot_errors_deg": {
        "legs": list(robot.leg_names),
        "zero_offset": np.degrees(errors.zero_offset_rad).round(3).tolist(),
        "backlash": np.degrees(errors.play_rad).round(3).tolist()}, "runs": []}
    t_all = time.perf_counter()
    sim_all = 0.0
    if cfg.assist:
        return _run_assist(cfg, out, results, robot, gp, log, t_all, runner)

    def done(job, r):
        gait, k = job.gait, job.trial
        m = (f"RMSE {r.rmse_cm:5.1f} cm, max {r.max_error_cm:5.1f} cm, progress {r.progress_m:5.2f} m"
             if r.rmse_cm is not None else f"NO METRICS: {r.reason}")
        if r.rmse_cm is not None and r.sway.get("rms_deg") is not None:
            m += f", sway {r.sway['rms_deg']:.2f} deg rms, {r.energy['wh_per_m']:.3f} Wh/m"
        log(f"[{cfg.path} {gait}] trial {k}/{cfg.trials}: {m}  "
            f"({r.sim_time_s:.1f} s simulated in {r.wall_time_s:.2f} s, {r.real_time_factor:.0f}x)")

    def jobs_of(gait):
        return [_Job(cfg, gait, k, robot, gp, out / f"video_{cfg.path}_{gait}.gif" if (cfg.video and k == 1) else None,
                     cfg.walk_assist) for k in range(1, cfg.trials + 1)]

    by_gait = runner.batched(list(cfg.gaits), jobs_of, done)
    for gait in cfg.gaits:
        trials = by_gait(gait)
        for r in trials:                      # trial by trial, in order: the total's rounding as ever
            sim_all += r.sim_time_s
        ov = overall(trials) if cfg.walk_assist is None else assist_summary(trials)
        log(f"[{cfg.path} {gait}] overall: " + (f"RMSE {ov['rmse_cm']:.1f} cm, max {ov['max_error_cm']:.1f} cm"
                                                 if ov["rmse_cm"] is not None else "no completed trial")
            + (f", sway {ov['sway_rms_deg']:.2f} deg rms, {ov['wh_per_m']:.3f} Wh/m" if ov.get("sway_rms_deg") is not None else "")
            + f"; {ov['completed']}/{len(trials)} completed, {ov['fell']} fell")
        plot = plot_trajectories(out, cfg, gait, trials, gp)
        results["runs"].append({"path": cfg.path, "gait": gait, "overall": ov,
                                "paper": PAPER.get((cfg.path, gait)),
                                "trials": [trial_json(t) for t in trials], "plot": plot.name if plot else None})
    return _write_results(out, results, sim_all, t_all, log)


# ---------------------------------------------------------------------------------------------
# Variants side by side (same seeds, same robot, same errors)

def run_comparison(cfg: ExperimentConfig, out_dir: str | Path, variants=DEFAULT_VARIANTS, *,
                   calibration_rad=None, calibration_source: str = "",
                   log: Callable[[str], None] = print, pool=None) -> dict:
    """Run every variant on the same seeds (each into ``out_dir/<variant>/``) and write one
    ``results.md`` / ``results.json`` with them side by side, the paper and the targets.
    ``pool``: as :func:`run_experiment`'s."""
    if cfg.assist:
        raise ExperimentError("--compare has no assist sweep: name the assisted variants in the list instead "
                              f"(e.g. closed{ASSIST_SUFFIX}0.4), or sweep one variant with --assist and "
                              "--closed-loop / --pose-source / --calibrated")
    import dataclasses

    out = Path(out_dir)
    cfgs = [(v, variant_config(cfg, v, calibration_rad, calibration_source)) for v in variants]
    if any(c.walk_assist is not None for _, c in cfgs):
        # the FC rides along disarmed in the others (sample for sample their plain trials) so
        # that every row has its sway and energy
        cfgs = [(v, c if c.walk_assist is not None else dataclasses.replace(c, walk_assist=0.0)) for v, c in cfgs]
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for v, c in cfgs:
        log(f"=== variant {v}: {variant_label(v)}")
        res = _run_experiment(c, out / v, log, None, _Trials(pool, log))
        rows.append({"variant": v, "label": variant_label(v), "walk_assist": c.walk_assist, "runs": [
            {k: r[k] for k in ("path", "gait", "overall", "plot")} | {
                "pose_error_cm": pose_error_summary(r["trials"])} for r in res["runs"]]})
    comp = {"config": config_json(cfg), "calibration_source": calibration_source,
            "calibration_deg": None if calibration_rad is None else np.degrees(np.asarray(calibration_rad)).round(4).tolist(),
            "variants": rows}
    (out / "results.json").write_text(json.dumps(comp, indent=2))
    (out / "results.md").write_text(comparison_markdown(comp))
    log(f"wrote {out / 'results.md'}")
    return comp


def _run_assist(cfg: ExperimentConfig, out: Path, results: dict, robot, gp, log, t_all: float,
                runner: _Trials) -> dict:
    """The rotor-assist sweep: every level of ``cfg.assist`` for every gait, the same trials
    (seeds, robot errors, placement, friction) at each level; 0 is the unassisted baseline (the
    FC rides along disarmed: the trial is the paper protocol's, bit for bit). A gait with an
    assisted variant (the canter: ``canter_assisted``, the straight-body plan) runs it too, on
    the same trials; below ``straight_canter_min_weight_fraction`` the gait engine refuses it
    and the row says so."""
    levels = sorted(set(cfg.assist) | {0.0})
    ap = cfg.assist_params
    results["assist_params"] = {"path": ap.path, "fc": {**ap.fc_params, **dict(cfg.fc_param_overrides)},
                                "spin_up_s": ap.spin_up_s, "spin_down_s": ap.spin_down_s,
                                "stream_rate_hz": ap.stream_rate_hz,
                                "straight_canter_min_weight_fraction": cfg.straight_canter_min}
    results["assist"] = []
    sim_all = 0.0

    def done_assisted(job, r):
        plan, k, a = job.gait, job.trial, job.assist
        m = (f"RMSE {r.rmse_cm:5.1f} cm, max {r.max_error_cm:5.1f} cm, sway {r.sway['rms_deg']:.2f} deg rms, "
             f"{r.energy['wh_per_m']:.3f} Wh/m" if r.rmse_cm is not None and r.sway.get("rms_deg") is not None
             else f"NO METRICS: {r.status}: {r.reason}")
        log(f"[{plan} assist {a:.2f}] trial {k}/{cfg.trials}: {m}  "
            f"({r.sim_time_s:.1f} s simulated in {r.wall_time_s:.2f} s)")

    rows_all = [(plan, a) for gait in cfg.gaits for plan in (gait, *ASSIST_VARIANTS.get(gait, ())) for a in levels]
    by_row = runner.batched(rows_all, lambda row: [_Job(cfg, row[0], k, robot, gp, None, row[1])
                                                   for k in range(1, cfg.trials + 1)], done_assisted)
    for gait in cfg.gaits:
        runs = []
        for plan in (gait, *ASSIST_VARIANTS.get(gait, ())):
            rows = []
            for a in levels:
                trials = by_row((plan, a))
                for r in trials:
                    sim_all += r.sim_time_s
                summ = assist_summary(trials)
                summ["refused"] = sum(t.status == "refused" for t in trials)
                summ["refused_reason"] = next((t.reason for t in trials if t.status == "refused"), "")
                log(f"[{plan} assist {a:.2f}] overall: " + (
                    f"RMSE {summ['rmse_cm']:.1f} cm, max {summ['max_error_cm']:.1f} cm, sway {summ['sway_rms_deg']:.2f} deg rms, "
                    f"{summ['wh_per_m']:.3f} Wh/m" if summ.get("sway_rms_deg") is not None
                    else f"no completed trial ({summ['refused']} refused)"))
                rows.append({"assist": a, "summary": summ, "trials": [trial_json(t) for t in trials]})
            try:
                planned = (planned_path_error(plan, cfg.distance_m, robot, gp, rotor_assist=max(levels),
                                              min_assist=cfg.straight_canter_min if plan in VARIANT_OF else None)
                           if cfg.path == "straight" else {"rmse_cm": None, "max_error_cm": None})
            except ValueError as exc:       # the engine refuses the plan at every swept level
                planned = {"rmse_cm": None, "max_error_cm": None, "refused": str(exc)}
            if planned.get("rmse_cm") is not None:
                log(f"[{plan}] the engine's own planned path: RMSE {planned['rmse_cm']:.1f} cm, "
                    f"max {planned['max_error_cm']:.1f} cm")
            runs.append({"gait": plan, "base_gait": gait, "plan": PLAN_LABEL.get(plan, plan), "path": cfg.path,
                         "paper": PAPER.get((cfg.path, gait)), "levels": rows, "planned": planned,
                         "target_issue7": TARGETS.get((cfg.path, gait)) if cfg.closed_loop else None})
        plot = plot_assist(out, gait, runs, cfg)
        for run in runs:
            run["plot"] = plot.name
        results["assist"] += runs
    return _write_results(out, results, sim_all, t_all, log)


def _write_results(out: Path, results: dict, sim_all: float, t_all: float, log) -> dict:
    """Stamp the run's timing and write results.json and results.md; returns ``results``."""
    wall = time.perf_counter() - t_all
    results["timing"] = {"wall_s": wall, "simulated_s": sim_all, "real_time_factor": sim_all / wall if wall else None}
    (out / "results.json").write_text(json.dumps(results, indent=2))
    (out / "results.md").write_text(results_markdown(results))
    log(f"wrote {out / 'results.json'} and {out / 'results.md'} ({sim_all:.0f} s simulated in {wall:.1f} s)")
    return results

