"""System identification: the simulated robot's uncertain physics fitted to the paper's Tables I
and II, then Tables III and IV predicted as held-out data (docs/identification.md).
``fit_tables`` fits other tables (by their numerals) and holds out the rest; fitting I, II and
IV asks whether one robot of the model reaches all three.

**What is fitted** (:data:`PARAMETERS`, each within a physical range): the spread of the joint
zero errors (hip yaw; hip pitch and knee), the hip yaws' backlash, the servos' stiffness (the
position error at which their torque saturates) and damping ratio, the floor's friction, the
battery's share of the frame's mass and the mocap's noise. ``fit`` picks which of them the
optimiser moves; the others keep the starting robot's values (``sim_robot.toml``).

**What a seed is.** The paper's seven trials per table are seven walks of one robot, which
differ by where it was placed and by noise. Here a seed is one robot: its joint zero errors and
its play drawn from the spreads being fitted; its seven trials draw their placement, floor
friction, start within the play and mocap noise. A candidate is scored on every fit seed, so
the fitted spreads describe robots like the paper's rather than one lucky draw.

**The score** of a candidate on one seed and one table: the squared distance between the
logarithms of the sorted per-trial RMSEs, simulated and the paper's (the 2-Wasserstein distance
of their log distributions), plus the same for the per-trial maxima; the objective is its mean
over the fit tables and seeds. A trial without figures (it fell, was refused) counts as 100 cm.

**How.** Optuna's TPE sampler (seeded) proposes candidates one at a time (ask/tell); each
candidate's trials are a sweep's tasks (:mod:`.sweep`: one result file per trial, on the local
pool or Ray), so an interrupted fit resumes where it stopped: the sampler, given the same
scores, proposes the same candidates, whose trials are then on file. The fit may run the
physics at a lower rate (``fit_physics_hz``); the best candidate's fit tables are then rerun at
the held-out rate and both printed, the check that the rate does not move the fitted figures.

**The held-out test**: the best candidate walks the held-out tables (by default III, the gallop,
and IV, the right angle), and the fitted ones again, on ``predict_seeds`` robots at ``predict_physics_hz`` (the default 1200 Hz):
per table the Overall RMSE and max as the paper computes them, their mean over the robots,
the robots' spread and a bootstrap interval (robots, then trials within each, resampled),
against the paper's; the target is each held-out Overall figure within 25 % of the paper's.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from foundation.params import load_gait
from foundation.sim_robot_params import SimRobotParams

from .config import (
    PAPER,
    WALK_AXES,
    ExperimentConfig,
    ExperimentError,
    check_walk_axis,
    experiment_gait_params,
    sim_robot_fields,
    walk_axis_text,
)
from .sweep import RunReport, point_figures, point_for, run_tasks

# the paper's tables by their numerals, in the paper's order
TABLES = {PAPER[t]["table"]: t for t in (("straight", "trot"), ("straight", "canter"), ("straight", "gallop"),
                                         ("right-angle", "trot"))}
DEFAULT_FIT_TABLES = ("I", "II")      # the straight trot and canter; the gallop and the right angle held out
MISSING_CM = 100.0            # a trial without figures, in the score
MISSING_DISTANCE_FRACTION = 0.1   # ... and its distance walked, as a fraction of the commanded
TARGET_FRACTION = 0.25        # held-out Overall figures within 25 % of the paper's


@dataclass(frozen=True)
class Parameter:
    """One fitted quantity: its range, whether it is searched on a log scale, its unit, and
    how it sets an :class:`ExperimentConfig`."""

    name: str
    low: float
    high: float
    log: bool
    unit: str
    why: str

    def apply(self, cfg_kw: dict, value: float) -> None:
        """Set ``value`` into the keyword arguments of an ExperimentConfig (in place)."""
        if self.name == "friction_mid":        # the trials' spread about it kept, in friction units
            lo, hi = _friction_range(cfg_kw)
            half = round(0.5 * (hi - lo), 6)
            cfg_kw["friction_range"] = (round(value - half, 6), round(value + half, 6))
        elif self.name == "friction_trial_spread":     # the middle kept
            lo, hi = _friction_range(cfg_kw)
            mid = 0.5 * (lo + hi)
            cfg_kw["friction_range"] = (round(mid * (1.0 - value), 6), round(mid * (1.0 + value), 6))
        elif self.name == "battery_share":
            m, a, _ = cfg_kw["frame_mass_share"]
            cfg_kw["frame_mass_share"] = (m, a, value)
        elif self.name in COM_AXES:
            com = list(cfg_kw["com_offset_m"])
            com[COM_AXES[self.name]] = value
            cfg_kw["com_offset_m"] = tuple(com)
        else:
            cfg_kw[self.name] = value

    def read(self, cfg: ExperimentConfig) -> float:
        """This quantity's value in ``cfg``."""
        if self.name == "friction_mid":
            return 0.5 * (cfg.friction_range[0] + cfg.friction_range[1])
        if self.name == "friction_trial_spread":
            lo, hi = cfg.friction_range
            return (hi - lo) / (hi + lo)
        if self.name == "battery_share":
            return cfg.frame_mass_share[2]
        if self.name in COM_AXES:
            return float(cfg.com_offset_m[COM_AXES[self.name]])
        return float(getattr(cfg, self.name))


def _friction_range(cfg_kw: dict) -> tuple[float, float]:
    """The trials' floor-friction range in ``cfg_kw``, else the experiments' default robot's."""
    return tuple(cfg_kw["friction_range"]) if "friction_range" in cfg_kw else ExperimentConfig().friction_range


COM_AXES = {"com_forward_m": 0, "com_right_m": 1}    # the fitted parts of ExperimentConfig.com_offset_m
PARAMETERS = {p.name: p for p in (
    Parameter("servo_saturation_error_deg", 1.0, 8.0, True, "deg",
              "the servos' stiffness: the position error at which the torque saturates (kp = stall / it); "
              "an MX's factory P gain reaches full PWM within a few degrees"),
    Parameter("servo_damping_ratio", 0.3, 1.5, False, "",
              "the servos' damping ratio with the armature alone (their D term and friction)"),
    Parameter("hip_yaw_zero_sigma_deg", 0.0, 3.0, False, "deg",
              "spread of the hip-yaw zero errors (horns set by eye on a 14.4 deg spline)"),
    Parameter("pitch_knee_zero_sigma_deg", 0.0, 1.5, False, "deg", "spread of the hip-pitch and knee zero errors"),
    Parameter("backlash_deg", 0.0, 2.0, False, "deg",
              "play per hip yaw (the MX gear train's 0.33 deg plus the printed brackets')"),
    Parameter("friction_mid", 0.4, 1.2, False, "",
              "the floor's friction under the feet, the middle of the trials' draws (their spread about it "
              "kept unless friction_trial_spread is fitted too)"),
    Parameter("friction_trial_spread", 0.0, 0.6, False, "",
              "how far one trial's floor friction strays from the next: each trial draws it uniformly within "
              "friction_mid x (1 +- this) (the floor swept or not, the rubber tips worn or dusty; the paper "
              "states neither)"),
    Parameter("friction_patch_sigma", 0.0, 0.6, False, "",
              "the grip's log-normal spread from one 0.1 m floor tile to the next (dust, the floor, the "
              "rubber tips): each footfall meets a grip of its own"),
    Parameter("battery_share", 0.10, 0.25, False, "",
              "the 8000 mAh battery's share of the frame's mass (0.7-1.8 kg of its 7.2 kg)"),
    Parameter("mocap_position_sigma_m", 0.0001, 0.002, True, "m", "the mocap's position noise per axis"),
    Parameter("com_forward_m", -0.04, 0.04, False, "m",
              "the robot's centre of mass ahead of the hips' centre (the battery's mount, the payload)"),
    Parameter("com_right_m", -0.04, 0.04, False, "m", "the robot's centre of mass right of the hips' centre"),
    Parameter("placement_yaw_sigma_deg", 0.0, 3.0, False, "deg",
              "the spread of each trial's starting heading (the robot set down by hand; the paper gives "
              "its start position's spread, not its heading's)"),
)}
DEFAULT_FIT = ("servo_saturation_error_deg", "servo_damping_ratio", "hip_yaw_zero_sigma_deg", "backlash_deg",
               "friction_mid")


@dataclass(frozen=True)
class IdentifyConfig:
    """One identification run (the defaults are ``morphogear identify``'s)."""

    fit: tuple[str, ...] = DEFAULT_FIT
    candidates: int = 12
    startup: int = 6              # random candidates before TPE models the scores
    fit_seeds: tuple[int, ...] = (0, 1)
    predict_seeds: tuple[int, ...] = (0, 1, 2)
    trials: int = 7
    distance_m: float = 1.0       # the straight line (the paper's 1 m; shorter only for smoke runs)
    right_angle_steps: int = 4
    fit_physics_hz: float | None = 400.0
    predict_physics_hz: float | None = None      # None: the default rate (foundation.rates)
    sampler_seed: int = 0
    bootstrap: int = 2000
    fit_tables: tuple[str, ...] = DEFAULT_FIT_TABLES      # the paper's tables fitted (numerals); the rest held out
    distance_weight: float = 0.0  # the weight of the distance walked in the score (distance_score); 0: errors only
    walk_axis: str = WALK_AXES[0]     # which way each gait walks (config.WALK_AXES; "paper")
    recheck: int = 0              # the K best at the fit's rate walked again at the prediction's; the best there wins

    def __post_init__(self):
        bad_t = [t for t in self.fit_tables if t not in TABLES]
        if bad_t or not self.fit_tables or len(set(self.fit_tables)) != len(self.fit_tables):
            raise ExperimentError(f"fit_tables: expected distinct numerals from {', '.join(TABLES)}, got "
                                  f"{list(self.fit_tables)}")
        if len(self.fit_tables) == len(TABLES):
            raise ExperimentError("fit_tables: every table fitted leaves nothing to predict; hold out at least one "
                                  f"of {', '.join(TABLES)}")
        bad = [p for p in self.fit if p not in PARAMETERS]
        if bad or not self.fit or len(set(self.fit)) != len(self.fit):
            raise ExperimentError(f"fit: expected distinct names from {', '.join(PARAMETERS)}, got {list(self.fit)}")
        for name in ("candidates", "trials", "bootstrap"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ExperimentError(f"{name} must be a whole number >= 1, got {v!r}")
        if not (isinstance(self.startup, int) and 1 <= self.startup <= self.candidates):
            raise ExperimentError(f"startup must be in [1, candidates], got {self.startup!r}")
        if not (isinstance(self.distance_weight, (int, float)) and math.isfinite(self.distance_weight)
                and self.distance_weight >= 0):
            raise ExperimentError(f"distance_weight must be a finite number >= 0, got {self.distance_weight!r}")
        check_walk_axis(self.walk_axis)
        if not (isinstance(self.recheck, int) and 0 <= self.recheck <= self.candidates):
            raise ExperimentError(f"recheck must be a whole number in [0, candidates], got {self.recheck!r}")
        if self.recheck and self.fit_physics_hz == self.predict_physics_hz:
            raise ExperimentError("recheck walks the best candidates again at the prediction's physics rate; "
                                  "the fit already runs at it")
        for name in ("fit_seeds", "predict_seeds"):
            v = getattr(self, name)
            if not v or len(set(v)) != len(v):
                raise ExperimentError(f"{name} must be distinct seeds, at least one, got {list(v)}")

    @property
    def fitted_tables(self) -> tuple[tuple[str, str], ...]:
        """The fitted tables as (path, gait), in the paper's order."""
        return tables_of(self.fit_tables)

    @property
    def held_out_tables(self) -> tuple[tuple[str, str], ...]:
        return tables_of(self.fit_tables, held_out=True)


def tables_of(numerals, held_out: bool = False) -> tuple[tuple[str, str], ...]:
    """The tables named by ``numerals`` (or, ``held_out``, the others) as (path, gait), in the
    paper's order."""
    return tuple(t for n, t in TABLES.items() if (n in numerals) != held_out)


def tables_label(tables) -> str:
    """'Tables I and II', 'Table IV', 'Tables I, II and IV'."""
    names = [PAPER[t]["table"] for t in tables]
    if len(names) == 1:
        return f"Table {names[0]}"
    return f"Tables {', '.join(names[:-1])} and {names[-1]}"


def table_score(sim: list[tuple[float | None, float | None]], paper: list[tuple[float, float]]) -> float:
    """The squared log-quantile distance of per-trial (RMSE, max) pairs (see the module doc).

    ``sim`` may hold another number of trials than ``paper``: its quantiles are interpolated
    at the paper's plotting positions.
    """
    def col(pairs, i):
        return np.sort([MISSING_CM if p[i] is None else max(float(p[i]), 1e-3) for p in pairs])

    total = 0.0
    for i in (0, 1):
        s, p = np.log(col(sim, i)), np.log(col(paper, i))
        if len(s) != len(p):
            q = (np.arange(len(p)) + 0.5) / len(p)
            s = np.quantile(s, q)
        total += float(np.mean((s - p) ** 2))
    return total


def _paper_pairs(table) -> list[tuple[float, float]]:
    return [tuple(x) for x in PAPER[table]["trials"]]


def _table_config(base_kw: dict, table: tuple[str, str], seed: int, trials: int, physics_hz) -> ExperimentConfig:
    path, gait = table
    return ExperimentConfig(**{**base_kw, "gaits": (gait,), "path": path, "seed": seed, "trials": trials,
                               "physics_hz": physics_hz})


def _protocol(icfg: IdentifyConfig) -> dict:
    return {"distance_m": icfg.distance_m, "right_angle_steps": icfg.right_angle_steps, "walk_axis": icfg.walk_axis}


def candidate_kw(start: Mapping, values: Mapping[str, float]) -> dict:
    """ExperimentConfig keyword arguments of the starting robot with a candidate's values set."""
    kw = dict(start)
    order = list(PARAMETERS)       # friction_mid before friction_trial_spread, whatever the fit's order
    for name, v in sorted(values.items(), key=lambda item: order.index(item[0])):
        PARAMETERS[name].apply(kw, float(v))
    return kw


def evaluate(kw: dict, tables, seeds, trials: int, physics_hz, out: Path, pool, *, log, progress: bool,
             desc: str) -> tuple[dict, RunReport]:
    """Run ``tables`` x ``seeds`` for one robot (``kw``); per (table, seed): the paper's figures."""
    gp0 = load_gait()
    points = {}
    for table in tables:
        for s in seeds:
            cfg = _table_config(kw, table, s, trials, physics_hz)
            points[(table, s)] = point_for(cfg, experiment_gait_params(cfg.theta1_init_deg, gp0),
                                           {"table": "/".join(table), "seed": s})
    rep = run_tasks([t for p in points.values() for t in p.tasks()], out, pool, progress=progress, desc=desc, log=log)
    figs = {key: point_figures(p, rep.records)[0] for key, p in points.items()}
    return figs, rep


def distance_score(fig: Mapping) -> float:
    """The mean squared logarithm of each trial's distance walked over the distance commanded
    (the paper's walks covered their metre: a robot that slips short of it is unlike the
    paper's). A trial without figures counts as :data:`MISSING_DISTANCE_FRACTION` of it."""
    terms = [math.log(MISSING_DISTANCE_FRACTION if f is None else max(f, MISSING_DISTANCE_FRACTION)) ** 2
             for f in _walked_fractions(fig)]
    return float(np.mean(terms)) if terms else math.log(MISSING_DISTANCE_FRACTION) ** 2


def _walked_fractions(fig: Mapping) -> list[float | None]:
    """Each trial's distance walked over distance commanded; None for a trial without figures
    (or without a commanded distance on record)."""
    return [w / c if r is not None and c is not None and c > 0 else None
            for (r, _), w, c in zip(fig["per_trial"], fig["progress_m"], fig["commanded_m"], strict=True)]


def _walked_fraction(fig: Mapping) -> float:
    """The mean over a table's completed trials of distance walked over distance commanded."""
    v = [f for f in _walked_fractions(fig) if f is not None]
    return float(np.mean(v)) if v else 0.0


def score(figs: Mapping, tables, seeds, distance_weight: float = 0.0) -> tuple[float, dict]:
    """The objective (mean over tables and seeds) and its parts by table and seed: the errors'
    :func:`table_score`, plus ``distance_weight`` times :func:`distance_score`."""
    parts = {}
    for t in tables:
        for s in seeds:
            part = table_score(figs[(t, s)]["per_trial"], _paper_pairs(t))
            if distance_weight:
                part += distance_weight * distance_score(figs[(t, s)])
            parts[f"{t[0]}/{t[1]}/{s}"] = part
    return float(np.mean(list(parts.values()))), parts


def _overall_over_seeds(figs: Mapping, table, seeds, rng, n_boot: int) -> dict:
    """A table's Overall figures per robot, their mean, spread and a bootstrap interval."""
    per = []
    for s in seeds:
        ov = figs[(table, s)]["overall"]
        per.append({"seed": s, "rmse_cm": ov["rmse_cm"] if ov else None, "max_error_cm": ov["max_error_cm"] if ov else None,
                    "mean_max_error_cm": ov["mean_max_error_cm"] if ov else None,
                    "completed": ov["completed"] if ov else 0, "per_trial": figs[(table, s)]["per_trial"]})
    out = {"per_seed": per}
    for m in ("rmse_cm", "max_error_cm", "mean_max_error_cm"):
        v = [p[m] for p in per if p[m] is not None]
        out[m] = {"mean": float(np.mean(v)), "std": float(np.std(v, ddof=1)) if len(v) > 1 else 0.0,
                  "min": float(min(v)), "max": float(max(v))} if v else None
    # bootstrap: robots resampled, then each robot's trials; the statistic is the mean over robots
    trials = [[t for t in p["per_trial"] if t[0] is not None] for p in per]
    trials = [t for t in trials if t]
    if trials:
        boot = np.zeros((n_boot, 2))
        for b in range(n_boot):
            rs, ms = [], []
            for i in rng.integers(0, len(trials), len(trials)):
                tt = trials[i]
                pick = [tt[j] for j in rng.integers(0, len(tt), len(tt))]
                rs.append(np.mean([x[0] for x in pick]))
                ms.append(max(x[1] for x in pick))
            boot[b] = (np.mean(rs), np.mean(ms))
        lo, hi = np.percentile(boot, [2.5, 97.5], axis=0)
        out["bootstrap95"] = {"rmse_cm": [float(lo[0]), float(hi[0])], "max_error_cm": [float(lo[1]), float(hi[1])]}
    paper = PAPER[table]["overall"]
    out["paper"] = {"rmse_cm": paper[0], "max_error_cm": paper[1],
                    "mean_max_error_cm": float(np.mean([t[1] for t in PAPER[table]["trials"]]))}
    out["relative_error"] = {m: (out[m]["mean"] - out["paper"][m]) / out["paper"][m] if out[m] else None
                             for m in ("rmse_cm", "max_error_cm")}
    out["within_target"] = all(r is not None and abs(r) <= TARGET_FRACTION for r in out["relative_error"].values())
    return out


def run_identify(icfg: IdentifyConfig, out_dir, pool, *, start: SimRobotParams, log: Callable[[str], None] = print,
                 progress: bool = True) -> dict:
    """Fit, check the rate, predict the held-out tables; write ``results.json``, ``results.md``,
    ``identify.png`` and ``sim_robot.toml`` (the fitted robot) into ``out_dir``; return the results.

    ``start``: the robot the fit starts from (its values are the first candidate, and the
    values not fitted stay its).
    """
    import optuna

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fit_tables, held_tables = icfg.fitted_tables, icfg.held_out_tables
    t_all = time.perf_counter()
    start_kw = {**sim_robot_fields(start), "sim_robot_path": start.path, **_protocol(icfg)}
    base_cfg = ExperimentConfig(**start_kw)
    log(f"identify: fit {', '.join(icfg.fit)} to {tables_label(fit_tables)} on seeds {list(icfg.fit_seeds)} "
        f"({icfg.trials} trials each, physics {_hz(icfg.fit_physics_hz)}), {icfg.candidates} candidates "
        f"on {pool.description}; starting robot {start.source}")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=icfg.sampler_seed, n_startup_trials=icfg.startup, multivariate=True)
    study = optuna.create_study(direction="minimize", sampler=sampler)
    dists = {n: optuna.distributions.FloatDistribution(PARAMETERS[n].low, PARAMETERS[n].high, log=PARAMETERS[n].log)
             for n in icfg.fit}
    first = {n: min(max(PARAMETERS[n].read(base_cfg), PARAMETERS[n].low), PARAMETERS[n].high) for n in icfg.fit}
    study.enqueue_trial(first)
    fit_dir = out / "fit"
    cands = []
    counts = {"ran": 0, "on_file": 0}          # trials run by this invocation, and found on file

    def count(rep: RunReport) -> None:
        counts["ran"] += rep.ran
        counts["on_file"] += rep.skipped
    for i in range(icfg.candidates):
        trial = study.ask(dists)
        values = {n: float(trial.params[n]) for n in icfg.fit}
        kw = candidate_kw(start_kw, values)
        figs, rep = evaluate(kw, fit_tables, icfg.fit_seeds, icfg.trials, icfg.fit_physics_hz, fit_dir, pool,
                             log=lambda s: None, progress=progress, desc=f"candidate {i + 1}/{icfg.candidates}")
        count(rep)
        if rep.failed:
            raise RuntimeError(f"candidate {i + 1}: {len(rep.failed)} trials raised, e.g. {rep.failed[0].error}")
        loss, parts = score(figs, fit_tables, icfg.fit_seeds, icfg.distance_weight)
        study.tell(trial, loss)
        tabs = {f"{t[0]}/{t[1]}": [figs[(t, s)]["overall"] for s in icfg.fit_seeds] for t in fit_tables}
        cands.append({"index": i + 1, "values": values, "score": loss, "score_parts": parts,
                      "ran": rep.ran, "skipped": rep.skipped,
                      "figures": {k: [{"rmse_cm": o["rmse_cm"], "max_error_cm": o["max_error_cm"]} for o in v]
                                  for k, v in tabs.items()},
                      "walked_fraction": {"/".join(t): [_walked_fraction(figs[(t, s)]) for s in icfg.fit_seeds]
                                          for t in fit_tables}})
        best = min(cands, key=lambda c: c["score"])
        log(f"candidate {i + 1}/{icfg.candidates}: score {loss:.3f} (best {best['score']:.3f} at {best['index']}); "
            + ", ".join(f"{n} {v:.4g}" for n, v in values.items()) + "; "
            + "; ".join(f"{k.split('/')[1] if k.startswith('straight/') else k} " + ", ".join(f"{o['rmse_cm']:.1f}/{o['max_error_cm']:.1f}" for o in v)
                        for k, v in cands[-1]["figures"].items())
            + " cm; walked " + ", ".join(f"{x:.2f}" for v in cands[-1]["walked_fraction"].values() for x in v)
            + f" of the distance ({rep.ran} run, {rep.skipped} on file)")
    best = min(cands, key=lambda c: c["score"])
    pred_dir = out / "predict"
    recheck = None
    if icfg.recheck:
        # the fit's rate ranks near candidates differently from the prediction's: walk the K best
        # again on the fit tables and seeds at the prediction's rate, and keep the best there
        recheck = []
        for c in sorted(cands, key=lambda c: c["score"])[:icfg.recheck]:
            figs_hi, rep_hi = evaluate(candidate_kw(start_kw, c["values"]), fit_tables, icfg.fit_seeds, icfg.trials,
                                       icfg.predict_physics_hz, pred_dir, pool, log=lambda s: None,
                                       progress=progress, desc=f"recheck candidate {c['index']}")
            count(rep_hi)
            if rep_hi.failed:
                raise RuntimeError(f"recheck of candidate {c['index']}: {len(rep_hi.failed)} trials raised, e.g. "
                                   f"{rep_hi.failed[0].error}")
            s_hi = score(figs_hi, fit_tables, icfg.fit_seeds, icfg.distance_weight)[0]
            recheck.append({"index": c["index"], "score": c["score"], "score_predict_rate": s_hi})
            log(f"recheck at {_hz(icfg.predict_physics_hz)}: candidate {c['index']} scores {s_hi:.3f} "
                f"({c['score']:.3f} at {icfg.fit_physics_hz:g} Hz)")
        chosen = min(recheck, key=lambda r: r["score_predict_rate"])["index"]
        best = next(c for c in cands if c["index"] == chosen)
        log(f"recheck: candidate {chosen} is the best of the {len(recheck)} at {_hz(icfg.predict_physics_hz)}")
    # the spread of the fitted values: the candidates whose score is within one standard error
    # (over the fit's tables and seeds) of the best's
    se = float(np.std(list(best["score_parts"].values()), ddof=1) / math.sqrt(len(best["score_parts"])))
    near = [c for c in cands if c["score"] <= best["score"] + se]
    spread = {n: {"min": min(c["values"][n] for c in near), "max": max(c["values"][n] for c in near)} for n in icfg.fit}
    fitted_kw = candidate_kw(start_kw, best["values"])
    log(f"best: candidate {best['index']}, score {best['score']:.3f} (+- {se:.3f}); {len(near)} candidates within "
        "one standard error give the spread: " + ", ".join(
            f"{n} {best['values'][n]:.4g} [{spread[n]['min']:.4g}, {spread[n]['max']:.4g}]" for n in icfg.fit))

    # the rate check and the prediction, at the held-out rate, on the prediction seeds
    rate_check = None
    if icfg.fit_physics_hz != icfg.predict_physics_hz:
        figs_hi, rep_hi = evaluate(fitted_kw, fit_tables, icfg.fit_seeds, icfg.trials, icfg.predict_physics_hz,
                                   pred_dir, pool, log=log, progress=progress, desc="rate check")
        count(rep_hi)
        figs_lo, _ = evaluate(fitted_kw, fit_tables, icfg.fit_seeds, icfg.trials, icfg.fit_physics_hz, fit_dir, pool,
                              log=lambda s: None, progress=False, desc="rate check")
        rate_check = []
        for t in fit_tables:
            for s in icfg.fit_seeds:
                lo, hi = figs_lo[(t, s)]["overall"], figs_hi[(t, s)]["overall"]
                rate_check.append({"table": "/".join(t), "seed": s,
                                   "fit_rate": {"rmse_cm": lo["rmse_cm"], "max_error_cm": lo["max_error_cm"]},
                                   "predict_rate": {"rmse_cm": hi["rmse_cm"], "max_error_cm": hi["max_error_cm"]}})
        s_lo = score(figs_lo, fit_tables, icfg.fit_seeds, icfg.distance_weight)[0]
        s_hi = score(figs_hi, fit_tables, icfg.fit_seeds, icfg.distance_weight)[0]
        rate_check = {"rows": rate_check, "score_fit_rate": s_lo, "score_predict_rate": s_hi}
        log(f"rate check (best candidate, fit seeds): score {s_lo:.3f} at {icfg.fit_physics_hz:g} Hz, "
            f"{s_hi:.3f} at {_hz(icfg.predict_physics_hz)}; " + "; ".join(
                f"{r['table']} seed {r['seed']}: {r['fit_rate']['rmse_cm']:.2f}/{r['fit_rate']['max_error_cm']:.2f} -> "
                f"{r['predict_rate']['rmse_cm']:.2f}/{r['predict_rate']['max_error_cm']:.2f} cm" for r in rate_check["rows"]))
    tables = tuple(TABLES.values())
    figs, rep = evaluate(fitted_kw, tables, icfg.predict_seeds, icfg.trials, icfg.predict_physics_hz, pred_dir, pool,
                         log=log, progress=progress, desc="prediction")
    count(rep)
    rng = np.random.default_rng(np.random.SeedSequence([icfg.sampler_seed, 0xB007]))
    pred = {"/".join(t): {**_overall_over_seeds(figs, t, icfg.predict_seeds, rng, icfg.bootstrap),
                          "held_out": t in held_tables, "table": PAPER[t]["table"]} for t in tables}
    for key, p in pred.items():
        log(f"{'held out' if p['held_out'] else 'fitted'} Table {p['table']} ({key}): Overall RMSE "
            f"{p['rmse_cm']['mean']:.2f} +- {p['rmse_cm']['std']:.2f} cm (paper {p['paper']['rmse_cm']:g}, "
            f"{100 * p['relative_error']['rmse_cm']:+.0f} %), max {p['max_error_cm']['mean']:.2f} +- "
            f"{p['max_error_cm']['std']:.2f} cm (paper {p['paper']['max_error_cm']:g}, "
            f"{100 * p['relative_error']['max_error_cm']:+.0f} %)"
            + (f": {'within' if p['within_target'] else 'NOT within'} {100 * TARGET_FRACTION:.0f} %" if p["held_out"] else ""))
    fitted = ExperimentConfig(**fitted_kw)
    res = {"config": dataclasses.asdict(icfg), "start": {"path": start.path, "source": start.source},
           "parameters": {n: dataclasses.asdict(PARAMETERS[n]) for n in icfg.fit},
           "candidates": cands, "best": best, "standard_error": se, "near_best": [c["index"] for c in near],
           "spread": spread, "fitted": {f: _jsonable(getattr(fitted, f)) for f in sim_robot_fields(start)},
           "sim_robot_label": fitted.sim_robot_label(),
           "rate_check": rate_check, "recheck": recheck, "prediction": pred,
           "target_met": all(p["within_target"] for p in pred.values() if p["held_out"]),
           "wall_s": time.perf_counter() - t_all, "trials_run": counts["ran"], "trials_on_file": counts["on_file"],
           "pool": pool.description}
    return res


def _hz(v) -> str:
    from foundation.rates import PHYSICS_HZ

    return f"{v:g} Hz" if v is not None else f"{PHYSICS_HZ:g} Hz (the default)"


def _seeds(v) -> str:
    return ", ".join(str(s) for s in v)


def _jsonable(v):
    return list(v) if isinstance(v, tuple) else v


def sim_robot_values(fitted: Mapping) -> dict:
    """``sim_robot.toml``'s sections from an identification's ``fitted`` fields (degrees, SI)."""
    return {"joints": {"hip_yaw_zero_sigma_deg": fitted["hip_yaw_zero_sigma_deg"],
                       "pitch_knee_zero_sigma_deg": fitted["pitch_knee_zero_sigma_deg"],
                       "backlash_deg": fitted["backlash_deg"], "backlash_spread": fitted["backlash_spread"],
                       "backlash_joints": list(fitted["backlash_joints"])},
            "servos": {"saturation_error_deg": fitted["servo_saturation_error_deg"],
                       "damping_ratio": fitted["servo_damping_ratio"]},
            "mass": {**dict(zip(("motors_share", "arms_share", "battery_share"), fitted["frame_mass_share"], strict=True)),
                     "com_offset_m": list(fitted["com_offset_m"])},
            "floor": {"friction_min": fitted["friction_range"][0], "friction_max": fitted["friction_range"][1],
                      **({"friction_patch_sigma": fitted["friction_patch_sigma"]}
                         if fitted.get("friction_patch_sigma") else {})},
            "mocap": {"position_sigma_m": fitted["mocap_position_sigma_m"]},
            **({"placement": {"yaw_sigma_deg": fitted["placement_yaw_sigma_deg"]}}
               if "placement_yaw_sigma_deg" in fitted else {})}


def identify_markdown(res: dict, command: str) -> str:
    """``results.md``: what was fitted to what, the fitted values and their spread, the rate
    check, the held-out comparison, and the command that reproduces it."""
    c = res["config"]
    best = res["best"]
    fit_tables = tables_of(c.get("fit_tables", DEFAULT_FIT_TABLES))
    fitted_what = ", ".join(f"{PAPER[t]['table']} ({t[0]} {t[1]})" for t in fit_tables)
    lines = [f"# The simulated robot identified against the paper's {tables_label(fit_tables)}", "",
             f"`{command}`", "",
             f"Fitted to Tables {fitted_what}: {len(c['fit'])} parameters, "
             f"{c['candidates']} candidates (Optuna TPE, seed {c['sampler_seed']}, {c['startup']} random first; the first "
             f"candidate is the starting robot), each walked on seeds {_seeds(c['fit_seeds'])} ({c['trials']} trials per table "
             f"and seed) with the physics at {c['fit_physics_hz'] or 'the default rate'} Hz. A seed is one robot (its "
             "joint zero errors and play drawn from the spreads); its trials differ by placement, floor friction, start "
             "within the play and mocap noise, as the paper's seven walks of its one robot. Score: the squared distance "
             "of the log sorted per-trial RMSEs and maxima to the paper's"
             + (f", plus {c['distance_weight']:g} x the mean squared log of each trial's distance walked over the "
                "distance commanded" if c.get("distance_weight") else "")
             + ", averaged over tables and seeds (docs/identification.md)."
             + " " + walk_axis_text(c.get("walk_axis")), "",
             f"Starting robot: {res['start']['source']}. Pool: {res['pool']}. This invocation: {res['wall_s'] / 60:.1f} min, "
             f"{res.get('trials_run', '?')} trials run, {res.get('trials_on_file', '?')} found on file (run by an earlier, "
             "interrupted or identical invocation of the same command).", "",
             "## Fitted values", "",
             f"Best: candidate {best['index']}, score {best['score']:.3f} (one standard error {res['standard_error']:.3f}); "
             f"the spread is the range over the {len(res['near_best'])} candidates within one standard error of it.", "",
             "| parameter | range searched | start | fitted | spread | what it is |", "|---|---|---|---|---|---|"]
    first = res["candidates"][0]["values"]
    for n, p in res["parameters"].items():
        rng = f"{p['low']:g}-{p['high']:g}{' (log)' if p['log'] else ''} {p['unit']}".strip()
        lines.append(f"| `{n}` | {rng} | {first[n]:.4g} | **{best['values'][n]:.4g}** | "
                     f"{res['spread'][n]['min']:.4g}-{res['spread'][n]['max']:.4g} | {p['why']} |")
    lines += ["", "Every value of the identified robot (`sim_robot.toml`, the experiments' default robot): `"
              + json.dumps(res["fitted"]) + "`", ""]
    lines += ["## Candidates", "", "| # | score | " + " | ".join(f"`{n}`" for n in c["fit"])
              + " | " + " | ".join(f"{t[0]} {t[1]} RMSE / max by seed, cm" for t in fit_tables)
              + " | distance walked / commanded by table and seed |",
              "|" + "---|" * (len(c["fit"]) + 3 + len(fit_tables))]
    for cd in res["candidates"]:
        f = cd["figures"]
        lines.append(f"| {cd['index']} | {cd['score']:.3f} | " + " | ".join(f"{cd['values'][n]:.4g}" for n in c["fit"])
                     + " | " + " | ".join(", ".join(f"{o['rmse_cm']:.1f} / {o['max_error_cm']:.1f}" for o in f[k])
                                          for k in ("/".join(t) for t in fit_tables))
                     + " | " + "; ".join(", ".join(f"{x:.2f}" for x in v) for v in cd.get("walked_fraction", {}).values())
                     + " |")
    if res.get("recheck"):
        lines += ["", "## The recheck at the prediction's rate", "",
                  f"The {len(res['recheck'])} best candidates at the fit's {c['fit_physics_hz']:g} Hz walked the fit "
                  f"tables again on the fit seeds at {_hz(c['predict_physics_hz'])} (`--recheck`); the best there is the "
                  f"fitted robot: candidate {best['index']}.", "",
                  f"| candidate | score at {c['fit_physics_hz']:g} Hz | at the prediction's rate |", "|---|---|---|"]
        for r in res["recheck"]:
            lines.append(f"| {r['index']} | {r['score']:.3f} | {r['score_predict_rate']:.3f} |")
    rc = res.get("rate_check")
    if rc:
        lines += ["", "## The physics rate", "",
                  f"The best candidate's fit tables at the fit's {c['fit_physics_hz']:g} Hz and at the held-out rate "
                  f"({_hz(c['predict_physics_hz'])}), the same seeds and trials: score "
                  f"{rc['score_fit_rate']:.3f} and {rc['score_predict_rate']:.3f}.", "",
                  "| table | seed | RMSE / max at the fit's rate, cm | at the held-out rate, cm |", "|---|---|---|---|"]
        for r in rc["rows"]:
            lines.append(f"| {r['table']} | {r['seed']} | {r['fit_rate']['rmse_cm']:.2f} / {r['fit_rate']['max_error_cm']:.2f} | "
                         f"{r['predict_rate']['rmse_cm']:.2f} / {r['predict_rate']['max_error_cm']:.2f} |")
    lines += ["", "## Predicted against measured", "",
              f"The fitted robot on seeds {_seeds(c['predict_seeds'])} ({c['trials']} trials each) at "
              f"{_hz(c['predict_physics_hz'])}. Overall figures as the paper computes them (RMSE: mean of "
              "the per-trial RMSEs; max: the largest trial maximum), mean over the robots +- their standard deviation "
              f"(min-max), and a bootstrap 95 % interval of that mean ({c['bootstrap']} resamples of robots, then of "
              f"trials). Target for the held-out tables: within {100 * TARGET_FRACTION:.0f} % of the paper's.", "",
              "| table | | Overall RMSE, cm | paper | error | Overall max, cm | paper | error | mean of maxima, cm (paper) | target |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for key, p in res["prediction"].items():
        b = p.get("bootstrap95", {})

        def cell(m, p=p, b=b):
            x = p[m]
            ci = f"; {b[m][0]:.1f}-{b[m][1]:.1f}" if m in b else ""
            return f"{x['mean']:.2f} +- {x['std']:.2f} ({x['min']:.1f}-{x['max']:.1f}{ci})"
        verdict = ("within" if p["within_target"] else "**missed**") if p["held_out"] else "(fitted)"
        lines.append(f"| {p['table']}: {key} | {'held out' if p['held_out'] else 'fitted'} | {cell('rmse_cm')} | "
                     f"{p['paper']['rmse_cm']:g} | {100 * p['relative_error']['rmse_cm']:+.0f} % | {cell('max_error_cm')} | "
                     f"{p['paper']['max_error_cm']:g} | {100 * p['relative_error']['max_error_cm']:+.0f} % | "
                     f"{p['mean_max_error_cm']['mean']:.1f} ({p['paper']['mean_max_error_cm']:.1f}) | {verdict} |")
    lines += ["", "Per robot (seed): Overall RMSE / max, cm", ""]
    for key, p in res["prediction"].items():
        lines.append(f"- Table {p['table']} ({key}): " + "; ".join(
            f"seed {q['seed']} {q['rmse_cm']:.2f} / {q['max_error_cm']:.2f}" if q["rmse_cm"] is not None
            else f"seed {q['seed']} no figures" for q in p["per_seed"]))
    lines += ["", "## The error's shape within a trial", "",
              "Each trial's max over its RMSE: 1.4 for an even swing, 1.7 for an error that grows in "
              "proportion to the distance walked, 2.2 for one that grows with its square, more for one that "
              "comes late or in a few events. Median (min-max) over the paper's seven trials and over the "
              "simulated trials of every robot.", "",
              "| table | paper | simulated |", "|---|---|---|"]
    for key, p in res["prediction"].items():
        sim, paper = max_over_rmse(p, key)
        lines.append(f"| {p['table']}: {key} | {_ratio_cell(paper)} | {_ratio_cell(sim)} |")
    lines += ["", "**The held-out target is " + ("met" if res["target_met"] else "not met") + ".**", "",
              "![per-trial figures, simulated and the paper's](identify.png)", ""]
    return "\n".join(lines)


def max_over_rmse(pred: Mapping, key: str) -> tuple[list[float], list[float]]:
    """Each trial's max error over its RMSE: the simulated trials of a prediction's every robot,
    and the paper's seven of its table (``key``: "path/gait")."""
    sim = [m / r for q in pred["per_seed"] for r, m in q["per_trial"] if r]
    paper = [m / r for r, m in PAPER[tuple(key.split("/"))]["trials"]]
    return sim, paper


def _ratio_cell(v: list[float]) -> str:
    if not v:
        return "no trials"
    return f"{float(np.median(v)):.1f} ({min(v):.1f}-{max(v):.1f})"


def plot_identify(res: dict, path: Path) -> Path:
    """Per table: every simulated trial's (RMSE, max) by robot, and the paper's seven."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    preds = res["prediction"]
    fig, axes = plt.subplots(1, len(preds), figsize=(4.0 * len(preds), 3.8), squeeze=False)
    for ax, (key, p) in zip(axes[0], preds.items(), strict=True):
        for q in p["per_seed"]:
            pts = np.array([t for t in q["per_trial"] if t[0] is not None], dtype=float).reshape(-1, 2)
            ax.plot(pts[:, 0], pts[:, 1], "o", ms=4, alpha=0.7, label=f"sim seed {q['seed']}")
        paper = np.array(PAPER[tuple(key.split("/"))]["trials"], dtype=float)
        ax.plot(paper[:, 0], paper[:, 1], "kx", ms=7, mew=2, label="paper")
        ax.set_title(f"Table {p['table']}: {key}{' (held out)' if p['held_out'] else ''}", fontsize=9)
        ax.set_xlabel("trial RMSE, cm")
        ax.set_ylabel("trial max error, cm")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
