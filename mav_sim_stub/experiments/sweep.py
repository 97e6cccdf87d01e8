"""Sweeps: many experiments from one spec file, one result file per trial, one summary.

A spec (TOML, docs/sweeps.md) names values by dotted keys: ``experiment.<field>`` for any
field of :class:`~.config.ExperimentConfig` (the gaits, the path, the seed, the simulated
robot's tolerances, the terrain, line keeping, rotor assist...) and ``gait.<section>.<key>`` for
any key of ``gait.toml`` (checked as the loader checks it). ``[fixed]`` holds the values every
point shares, and either ``[grid]`` (lists: every combination is a point) or ``[random]``
(``samples`` points drawn with ``seed`` from ``{uniform = [lo, hi]}``, ``{log_uniform = [lo,
hi]}``, ``{int = [lo, hi]}`` or ``{choice = [...]}``). A point is one experiment: every trial
of every gait of its configuration.

Each trial is a task (:class:`TrialTask`: a resolved configuration, the gait parameters, the
gait, the trial number) run by a pool (:mod:`.pool`: local processes or Ray) and written to
``OUT/trials/<point>/<path>_<gait>_t<k>.json`` once it is done, atomically. Rerunning a sweep
skips every trial whose file is there, parses, and was made by the same configuration; a file
that does not parse, lacks a field or was made by another configuration is redone, and the
run says how many of each. ``summary.json``, ``summary.md`` and ``summary.png`` then give
every point's figures as the paper computes them (:func:`.metrics.overall`), and, where
points differ only by their seed (robot), the mean and spread over the seeds.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import time
import tomllib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from foundation.errors import MorphoGearError
from foundation.params import GaitParams, ParamsError, gait_with_overrides, load_gait

from .config import PAPER, ExperimentConfig, ExperimentError, experiment_gait_params, sim_robot_at
from .metrics import overall
from .pool import TaskFailed

RESULT_FORMAT = 1
SPEC_VERSION = 1
DISTRIBUTIONS = ("uniform", "log_uniform", "int", "choice")
# config fields that label a configuration without changing what it simulates
_LABEL_FIELDS = ("sim_robot_path", "video")


class SweepError(MorphoGearError, ValueError):
    """A bad sweep spec: ``path`` and ``key`` name the file and the dotted key."""

    def __init__(self, path, key: str | None, message: str):
        self.path, self.key, self.reason = str(path), key, message
        super().__init__(f"{path}: {key}: {message}" if key else f"{path}: {message}")


# ---------------------------------------------------------------------------------------------
# The spec


@dataclass(frozen=True)
class SweepSpec:
    """A parsed spec: the fixed values, and the grid's lists or the random space."""

    path: str
    name: str
    fixed: tuple[tuple[str, Any], ...]
    grid: tuple[tuple[str, tuple], ...] = ()
    random: tuple[tuple[str, tuple[str, Any]], ...] = ()
    samples: int = 0
    sampler_seed: int = 0
    robot: str | None = None      # a sim_robot.toml the points start from (None: the params folder's)

    @property
    def mode(self) -> str:
        return "random" if self.random else "grid"

    @property
    def varied(self) -> tuple[str, ...]:
        """The keys the points differ by, in the spec's order."""
        return tuple(k for k, _ in (self.grid or self.random))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SweepSpec:
        """Read and check a spec file (every point's configuration is built and checked too).

        Raises:
            SweepError: naming the file and the key (unreadable TOML, unknown table or key, a
                grid value that is not a list, an unknown distribution, a point that
                ExperimentConfig or the gait params refuse).
        """
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise SweepError(p, None, "no such file") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise SweepError(p, None, f"not valid TOML: {exc}") from None
        return cls.from_dict(data, p)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], path: str | os.PathLike[str] = "<spec>") -> SweepSpec:
        """A spec from its parsed TOML (see :meth:`load`). Raises: SweepError."""
        if data.get("version") != SPEC_VERSION:
            raise SweepError(path, "version", f"expected version = {SPEC_VERSION}, got {data.get('version')!r}")
        for key in data:
            if key not in ("version", "name", "robot", "fixed", "grid", "random"):
                raise SweepError(path, key, "unknown table (allowed: name, robot, fixed, grid, random)")
        if ("grid" in data) == ("random" in data):
            raise SweepError(path, None, "give exactly one of [grid] and [random]")
        name = data.get("name", Path(str(path)).stem)
        if not isinstance(name, str):
            raise SweepError(path, "name", f"expected a string, got {name!r}")
        robot = data.get("robot")
        if robot is not None:
            if not isinstance(robot, str) or not robot:
                raise SweepError(path, "robot", f"expected the path of a sim_robot.toml, got {robot!r}")
            robot = str(Path(str(path)).parent / robot)       # an absolute path stays itself
            try:
                sim_robot_at(robot)
            except ParamsError as exc:
                raise SweepError(path, "robot", str(exc)) from None
        fixed = _flatten(path, "fixed", data.get("fixed", {}), leaf=lambda v: not isinstance(v, dict))
        for k, _ in fixed:
            _check_key(path, f"fixed.{k}", k)
        grid: list[tuple[str, tuple]] = []
        random: list[tuple[str, tuple[str, Any]]] = []
        samples, seed = 0, 0
        if "grid" in data:
            for k, v in _flatten(path, "grid", data["grid"], leaf=lambda v: not isinstance(v, dict)):
                _check_key(path, f"grid.{k}", k)
                if not isinstance(v, list) or not v:
                    raise SweepError(path, f"grid.{k}", f"expected a non-empty list of values, got {v!r}")
                grid.append((k, tuple(v)))
        else:
            table = dict(data["random"])
            samples, seed = table.pop("samples", None), table.pop("seed", 0)
            if not (isinstance(samples, int) and samples >= 1):
                raise SweepError(path, "random.samples", f"expected a whole number >= 1, got {samples!r}")
            if not isinstance(seed, int):
                raise SweepError(path, "random.seed", f"expected a whole number, got {seed!r}")
            # a distribution is a table of non-tables ({uniform = [lo, hi]}); a table of tables is a dotted key
            is_dist = lambda v: isinstance(v, dict) and not any(isinstance(x, dict) for x in v.values())  # noqa: E731
            for k, v in _flatten(path, "random", table, leaf=lambda v: not isinstance(v, dict) or is_dist(v)):
                _check_key(path, f"random.{k}", k)
                random.append((k, _distribution(path, f"random.{k}", v)))
            if not random:
                raise SweepError(path, "random", "no key to draw")
        dup = {k for k, _ in fixed} & {k for k, _ in (grid or random)}
        if dup:
            raise SweepError(path, sorted(dup)[0], "both fixed and varied")
        spec = cls(path=str(path), name=name, fixed=tuple(fixed), grid=tuple(grid), random=tuple(random),
                   samples=samples, sampler_seed=seed, robot=robot)
        spec.points()          # every point builds and checks its configuration now
        return spec

    def assignments(self) -> list[dict[str, Any]]:
        """Every point's varied values, in order (the grid's product, or the random draws)."""
        if self.grid:
            keys = [k for k, _ in self.grid]
            return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(v for _, v in self.grid))]
        rng = np.random.default_rng(np.random.SeedSequence([int(self.sampler_seed), 0x5EE9]))
        out = []
        for _ in range(self.samples):
            out.append({k: _draw(rng, d) for k, d in self.random})
        return out

    def points(self) -> list[Point]:
        """Every point, its configuration resolved and checked. Raises: SweepError."""
        return [make_point(dict(self.fixed), a, source=self.path, robot=self.robot) for a in self.assignments()]

    def base_point(self) -> Point:
        """The fixed values alone on the spec's robot: what every point changes further."""
        return make_point(dict(self.fixed), {}, source=self.path, robot=self.robot)


def _flatten(path, table: str, raw, leaf: Callable[[Any], bool], prefix: str = "") -> list[tuple[str, Any]]:
    if not isinstance(raw, dict):
        raise SweepError(path, table, f"expected a table, got {raw!r}")
    out = []
    for k, v in raw.items():
        key = f"{prefix}{k}"
        if leaf(v):
            out.append((key, v))
        else:
            out += _flatten(path, table, v, leaf, key + ".")
    return out


EXPERIMENT_FIELDS = tuple(f.name for f in dataclasses.fields(ExperimentConfig))


def _check_key(path, where: str, key: str) -> None:
    head, _, rest = key.partition(".")
    if head == "experiment":
        if rest not in EXPERIMENT_FIELDS:
            raise SweepError(path, where, f"unknown experiment field (allowed: {', '.join(EXPERIMENT_FIELDS)})")
    elif head == "gait":
        if rest in ("common.theta1_init_deg", "common.theta1_init_rad"):
            raise SweepError(path, where, "the experiment sets the standing angle: use experiment.theta1_init_deg")
        if rest.count(".") != 1:
            raise SweepError(path, where, "expected gait.<section>.<key> (gait.toml's names)")
    else:
        raise SweepError(path, where, "a key starts with experiment. (ExperimentConfig's fields) or gait. "
                                      "(gait.toml's sections and keys)")


def _distribution(path, where: str, v) -> tuple[str, Any]:
    if not (isinstance(v, dict) and len(v) == 1 and next(iter(v)) in DISTRIBUTIONS):
        raise SweepError(path, where, f"expected one of {{{' | '.join(d + ' = ...' for d in DISTRIBUTIONS)}}}, got {v!r}")
    kind, arg = next(iter(v.items()))
    if kind == "choice":
        if not isinstance(arg, list) or not arg:
            raise SweepError(path, where, f"choice: expected a non-empty list, got {arg!r}")
        return kind, tuple(arg)
    if not (isinstance(arg, list) and len(arg) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                           for x in arg) and arg[0] <= arg[1]):
        raise SweepError(path, where, f"{kind}: expected [low, high] with low <= high, got {arg!r}")
    if kind == "log_uniform" and arg[0] <= 0:
        raise SweepError(path, where, f"log_uniform: low must be > 0, got {arg[0]!r}")
    if kind == "int" and not all(isinstance(x, int) for x in arg):
        raise SweepError(path, where, f"int: expected whole numbers, got {arg!r}")
    return kind, (arg[0], arg[1])


def _draw(rng, dist: tuple[str, Any]):
    kind, arg = dist
    if kind == "choice":
        return arg[int(rng.integers(len(arg)))]
    lo, hi = arg
    if kind == "int":
        return int(rng.integers(lo, hi + 1))
    if kind == "log_uniform":
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
    return float(rng.uniform(lo, hi))


# ---------------------------------------------------------------------------------------------
# Points and tasks


@dataclass(frozen=True)
class Point:
    """One experiment of a sweep: its varied values, its resolved configuration and gait params."""

    id: str
    values: tuple[tuple[str, Any], ...]      # the varied keys only
    config: ExperimentConfig
    gait_params: GaitParams = field(repr=False)

    def tasks(self) -> list[TrialTask]:
        return [TrialTask(self.id, self.config, self.gait_params, g, k)
                for g in self.config.gaits for k in range(1, self.config.trials + 1)]


@dataclass(frozen=True)
class TrialTask:
    """One trial: what a worker needs and nothing it must look up (a Ray node may have other
    params files than the driver)."""

    point_id: str
    config: ExperimentConfig
    gait_params: GaitParams
    gait: str
    trial: int

    @property
    def file_name(self) -> str:
        return f"{self.config.path}_{self.gait}_t{self.trial}.json"


def make_point(fixed: Mapping[str, Any], varied: Mapping[str, Any], *, source="<spec>",
               base_gait: GaitParams | None = None, robot: str | None = None) -> Point:
    """A point from dotted keys (``fixed`` and ``varied`` together; ``varied`` names the point),
    on the robot of the ``sim_robot.toml`` at ``robot`` (None: the params folder's).

    Raises:
        SweepError: ExperimentConfig or the gait params refuse a value (naming the keys).
    """
    values = {**fixed, **varied}
    exp = {k.partition(".")[2]: _tupled(v) for k, v in values.items() if k.startswith("experiment.")}
    gait = {k.partition(".")[2]: v for k, v in values.items() if k.startswith("gait.")}
    names = ", ".join(f"{k} = {v!r}" for k, v in varied.items()) or "the fixed values"
    try:
        cfg = ExperimentConfig.for_sim_robot(sim_robot_at(robot), **exp) if robot else ExperimentConfig(**exp)
    except (ExperimentError, TypeError, ValueError) as exc:
        raise SweepError(source, ", ".join(k for k in values if k.startswith("experiment.")) or None,
                         f"at {names}: {exc}") from None
    try:
        gp = experiment_gait_params(cfg.theta1_init_deg, gait_with_overrides(base_gait or load_gait(), gait, source))
    except ParamsError as exc:
        raise SweepError(source, exc.key, f"at {names}: {exc.reason}") from None
    return point_for(cfg, gp, varied)


def point_for(cfg: ExperimentConfig, gp: GaitParams, values: Mapping[str, Any] | None = None) -> Point:
    """The point that runs ``cfg`` with ``gp``; its id is a hash of both (not of ``values``,
    which only label it), so the same experiment reached from two specs shares its files."""
    key = {"config": config_key(cfg), "gait": _gait_key(gp)}
    pid = hashlib.sha1(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:10]
    return Point(pid, tuple((values or {}).items()), cfg, gp)


def _tupled(v):
    return tuple(_tupled(x) for x in v) if isinstance(v, list) else v


def config_key(cfg: ExperimentConfig) -> dict:
    """The configuration as JSON, less its labels: equal keys simulate the same thing."""
    d = json.loads(json.dumps(dataclasses.asdict(cfg), default=list))
    for k in _LABEL_FIELDS:
        d.pop(k, None)
    return d


def _gait_key(gp: GaitParams) -> dict:
    d = dataclasses.asdict(gp)
    d.pop("path", None)
    return json.loads(json.dumps(d))


def run_task(task: TrialTask) -> dict:
    """Run one trial (in a worker) and return its record: what the result file holds."""
    from .report import trial_json
    from .trial import run_trial

    r = run_trial(task.config, task.gait, task.trial, gait_params=task.gait_params, assist=task.config.walk_assist)
    rec = trial_json(r)
    rec["cross_track_m"] = [round(float(x), 6) for x in r.cross_track_m]
    return {"format": RESULT_FORMAT, "point_id": task.point_id, "gait": task.gait, "trial": task.trial,
            "config": config_key(task.config), "gait_params": _gait_key(task.gait_params), "result": rec}


# ---------------------------------------------------------------------------------------------
# Running, resuming


@dataclass
class RunReport:
    """What :func:`run_tasks` did: records by task, and the counts behind them."""

    records: dict[tuple[str, str, int], dict] = field(default_factory=dict)   # (point, gait, trial) -> record
    skipped: int = 0          # done already, file valid
    redone: dict[str, int] = field(default_factory=lambda: {"corrupt": 0, "stale": 0})
    ran: int = 0
    failed: list[TaskFailed] = field(default_factory=list)
    wall_s: float = 0.0


def task_path(out: Path, task: TrialTask) -> Path:
    return out / "trials" / task.point_id / task.file_name


def read_record(path: Path, task: TrialTask) -> tuple[dict | None, str]:
    """The record at ``path`` if it is a finished trial of ``task``: (record, "ok"), else
    (None, why): "missing", "corrupt" (does not parse or lacks a field) or "stale" (made by
    another configuration)."""
    if not path.exists():
        return None, "missing"
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
        res = rec["result"]
        ok = (rec["format"] == RESULT_FORMAT and isinstance(res, dict) and "status" in res
              and "rmse_cm" in res and isinstance(res.get("cross_track_m"), list))
    except (OSError, ValueError, KeyError, TypeError):
        return None, "corrupt"
    if not ok:
        return None, "corrupt"
    if (rec.get("config") != config_key(task.config) or rec.get("gait_params") != _gait_key(task.gait_params)
            or rec.get("gait") != task.gait or rec.get("trial") != task.trial):
        return None, "stale"
    return rec, "ok"


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def run_tasks(tasks: Iterable[TrialTask], out: Path, pool, *, progress: bool = True, desc: str = "trials",
              log: Callable[[str], None] = print) -> RunReport:
    """Run what is not done yet of ``tasks`` on ``pool``, writing each record as it arrives.

    A trial whose file is valid (:func:`read_record`) is skipped; the others run and their
    files are (re)written. Progress goes to a tqdm bar on stderr (``progress``).
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    rep = RunReport()
    todo = []
    for t in tasks:
        rec, why = read_record(task_path(out, t), t)
        if rec is not None:
            rep.records[(t.point_id, t.gait, t.trial)] = rec
            rep.skipped += 1
        else:
            if why in rep.redone:
                rep.redone[why] += 1
            todo.append(t)
    redo = " ".join(f"{n} {why}" for why, n in rep.redone.items() if n)
    log(f"{len(todo) + rep.skipped} trials: {rep.skipped} done already (skipped), {len(todo)} to run"
        + (f" ({redo} file{'s' if sum(rep.redone.values()) > 1 else ''} redone)" if redo else ""))
    bar = tqdm(total=len(todo), desc=desc, unit="trial", disable=not progress or not todo, dynamic_ncols=True)
    try:
        for task, outcome in pool.run(run_task, todo):
            if isinstance(outcome, TaskFailed):
                rep.failed.append(outcome)
                log(f"trial {task.point_id} {task.file_name} raised: {outcome.error}")
            else:
                _write_atomic(task_path(out, task), json.dumps(outcome))
                rep.records[(task.point_id, task.gait, task.trial)] = outcome
                rep.ran += 1
                r = outcome["result"]
                bar.set_postfix_str(f"{task.gait} {r['status']}"
                                    + (f" {r['rmse_cm']:.1f}/{r['max_error_cm']:.1f} cm" if r["rmse_cm"] is not None else ""))
            bar.update(1)
    finally:
        bar.close()
    rep.wall_s = time.perf_counter() - t0
    return rep


# ---------------------------------------------------------------------------------------------
# Summaries


def _trial_view(rec: dict) -> SimpleNamespace:
    r = rec["result"]
    return SimpleNamespace(rmse_cm=r["rmse_cm"], max_error_cm=r["max_error_cm"], mean_lateral_cm=r["mean_lateral_cm"],
                           fell=r["fell"], short=r.get("short", False), progress_m=r["progress_m"],
                           commanded_m=r.get("commanded_m"),
                           cross_track_m=r["cross_track_m"], status=r["status"], reason=r["reason"])


def point_figures(point: Point, records: Mapping[tuple[str, str, int], dict]) -> list[dict]:
    """Per gait of the point: the paper's overall figures over its trials, and the trials'."""
    out = []
    for g in point.config.gaits:
        recs = [records.get((point.id, g, k)) for k in range(1, point.config.trials + 1)]
        have = [r for r in recs if r is not None]
        views = [_trial_view(r) for r in have]
        ov = overall(views) if views else None
        out.append({"path": point.config.path, "gait": g, "trials_expected": point.config.trials,
                    "trials_recorded": len(have), "overall": ov,
                    "per_trial": [(v.rmse_cm, v.max_error_cm) for v in views],
                    "progress_m": [v.progress_m for v in views], "commanded_m": [v.commanded_m for v in views],
                    "statuses": [v.status for v in views]})
    return out


def summarize(points: list[Point], records: Mapping, varied: tuple[str, ...]) -> dict:
    """The summary: every point's figures, and the mean and spread over seeds of the points
    that differ only by ``experiment.seed``."""
    rows = []
    for p in points:
        for f in point_figures(p, records):
            rows.append({"point": p.id, "values": dict(p.values), **f})
    by_seed = []
    if "experiment.seed" in varied:
        groups: dict[str, list[dict]] = {}
        for row in rows:
            rest = {k: v for k, v in row["values"].items() if k != "experiment.seed"}
            key = json.dumps([rest, row["path"], row["gait"]], sort_keys=True, default=str)
            groups.setdefault(key, []).append(row)
        for key, grp in groups.items():
            rest, path, gait = json.loads(key)
            figs = [g["overall"] for g in grp if g["overall"] and g["overall"]["rmse_cm"] is not None]
            agg = {"values": rest, "path": path, "gait": gait, "seeds": [g["values"]["experiment.seed"] for g in grp],
                   "seeds_with_figures": len(figs)}
            for m in ("rmse_cm", "max_error_cm", "mean_max_error_cm", "pooled_rmse_cm"):
                v = [f[m] for f in figs]
                agg[m] = {"mean": float(np.mean(v)), "std": float(np.std(v, ddof=1)) if len(v) > 1 else 0.0,
                          "min": float(np.min(v)), "max": float(np.max(v))} if v else None
            by_seed.append(agg)
    return {"varied": list(varied), "rows": rows, "over_seeds": by_seed}


def _f(v, d: int = 1) -> str:
    return "-" if v is None else f"{v:.{d}f}"


def _val(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def summary_markdown(summary: dict, title: str, header_lines: list[str]) -> str:
    """``summary.md``: a row per point and gait (the paper's figures), then the seed means."""
    varied = summary["varied"]
    lines = [f"# {title}", "", *header_lines, ""]
    lines += ["Figures as the paper computes them (mocap cross-track error, cm): RMSE = mean of the per-trial "
              "RMSEs, max = the largest trial maximum, mean max = mean of the per-trial maxima, pooled = RMSE "
              "over every sample of the trials.", ""]
    head = "| point | " + " | ".join(f"`{k}`" for k in varied) + " | path | gait | RMSE | max | mean max | pooled | trials | outcome |"
    lines += [head, "|" + "---|" * (len(varied) + 9)]
    for row in summary["rows"]:
        ov = row["overall"] or {}
        bad = [s for s in row["statuses"] if s != "completed"]
        outcome = "all completed" if not bad else ", ".join(f"{bad.count(s)} {s}" for s in sorted(set(bad)))
        if ov.get("short"):
            outcome += f", {ov['short']} short"
        lines.append(f"| {row['point']} | " + " | ".join(_val(row["values"].get(k)) for k in varied)
                     + f" | {row['path']} | {row['gait']} | {_f(ov.get('rmse_cm'))} | {_f(ov.get('max_error_cm'))} | "
                       f"{_f(ov.get('mean_max_error_cm'))} | {_f(ov.get('pooled_rmse_cm'))} | "
                       f"{row['trials_recorded']}/{row['trials_expected']} | {outcome} |")
    papers = sorted({(r["path"], r["gait"]) for r in summary["rows"]} & set(PAPER))
    if papers:
        lines += ["", "The paper's Overall figures for comparison: " + "; ".join(
            f"{p} {g} (Table {PAPER[(p, g)]['table']}) {PAPER[(p, g)]['overall'][0]:g} / {PAPER[(p, g)]['overall'][1]:g} cm"
            for p, g in papers) + "."]
    if summary["over_seeds"]:
        rest = [k for k in varied if k != "experiment.seed"]
        lines += ["", "## Over seeds (one robot per seed)", "",
                  "Mean +- standard deviation over the seeds (min-max), cm.", "",
                  "| " + " | ".join(f"`{k}`" for k in rest) + (" | " if rest else "")
                  + "path | gait | seeds | RMSE | max | mean max |", "|" + "---|" * (len(rest) + 6)]
        for a in summary["over_seeds"]:
            def ms(m, a=a):
                x = a[m]
                return "-" if x is None else f"{x['mean']:.2f} +- {x['std']:.2f} ({x['min']:.1f}-{x['max']:.1f})"
            lines.append("| " + " | ".join(_val(a["values"].get(k)) for k in rest) + (" | " if rest else "")
                         + f"{a['path']} | {a['gait']} | {len(a['seeds'])} | {ms('rmse_cm')} | {ms('max_error_cm')} | "
                           f"{ms('mean_max_error_cm')} |")
    return "\n".join(lines) + "\n"


def plot_summary(summary: dict, path: Path, title: str) -> Path | None:
    """One panel per varied key: each point's Overall RMSE (filled) and max (open) against the
    key's value, a colour per path and gait, the paper's figures as dashed lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    varied = [k for k in summary["varied"]] or ["point"]
    fig, axes = plt.subplots(1, len(varied), figsize=(4.2 * len(varied), 3.6), squeeze=False)
    series = sorted({(r["path"], r["gait"]) for r in summary["rows"]})
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, key in zip(axes[0], varied, strict=True):
        categorical = False
        for i, (pth, g) in enumerate(series):
            c = colours[i % len(colours)]
            rows = [r for r in summary["rows"] if (r["path"], r["gait"]) == (pth, g) and r["overall"]
                    and r["overall"]["rmse_cm"] is not None]
            xs = [r["values"].get(key, r["point"]) for r in rows]
            if any(not isinstance(x, (int, float)) or isinstance(x, bool) for x in xs):
                categorical = True
                xs = [str(x) for x in xs]
            ax.plot(xs, [r["overall"]["rmse_cm"] for r in rows], "o", color=c, label=f"{pth} {g} RMSE")
            ax.plot(xs, [r["overall"]["max_error_cm"] for r in rows], "o", mfc="none", color=c, label=f"{pth} {g} max")
            if (pth, g) in PAPER:
                for v in PAPER[(pth, g)]["overall"]:
                    ax.axhline(v, color=c, ls="--", lw=0.8)
        ax.set_xlabel(key)
        ax.set_ylabel("cross-track error, cm")
        if categorical:
            ax.tick_params(axis="x", rotation=30)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"{title}: RMSE (filled) and max (open); the paper's dashed", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


@dataclass
class SweepResult:
    points: list[Point]
    report: RunReport
    summary: dict
    out: Path


def run_sweep(spec: SweepSpec, out_dir: str | os.PathLike[str], pool, *, progress: bool = True,
              log: Callable[[str], None] = print) -> SweepResult:
    """Run (or resume) a sweep into ``out_dir``: the trial files, ``summary.json``, ``summary.md``
    and ``summary.png``. Trials that raised are listed in the summary and rerun next time."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    points = spec.points()
    tasks = [t for p in points for t in p.tasks()]
    log(f"sweep {spec.name!r} ({spec.path}): {spec.mode}, {len(points)} points, {len(tasks)} trials, on {pool.description}")
    rep = run_tasks(tasks, out, pool, progress=progress, desc=spec.name, log=log)
    summary = summarize(points, rep.records, spec.varied)
    summary.update({"spec": spec.path, "name": spec.name, "mode": spec.mode, "pool": pool.description,
                    "trials": len(tasks), "skipped": rep.skipped, "ran": rep.ran, "redone": rep.redone,
                    "failed": [{"point": f.task.point_id, "trial": f.task.file_name, "error": f.error} for f in rep.failed],
                    "wall_s": rep.wall_s, "fixed": {k: v for k, v in spec.fixed},
                    "robot": spec.base_point().config.sim_robot_label()})
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    header = [f"`morphogear sweep {spec.path}`: {spec.mode}, {len(points)} points, {len(tasks)} trials "
              f"({rep.ran} run, {rep.skipped} done already) on {pool.description}, {rep.wall_s:.0f} s.",
              "", "Fixed: " + (", ".join(f"`{k} = {v!r}`" for k, v in spec.fixed) or "nothing") + ".",
              "", f"Robot: {summary['robot']}; the varied keys change it further."]
    if rep.failed:
        header += ["", f"**{len(rep.failed)} trials raised** (rerun the sweep to retry them): "
                   + "; ".join(f"{f.task.point_id}/{f.task.file_name}: {f.error}" for f in rep.failed)]
    (out / "summary.md").write_text(summary_markdown(summary, f"Sweep {spec.name}", header)
                                    + "\n![each point's figures against the varied keys](summary.png)\n")
    plot_summary(summary, out / "summary.png", f"sweep {spec.name}")
    log(f"wrote {out / 'summary.md'}, summary.json, summary.png ({rep.ran} trials run, {rep.skipped} skipped, "
        f"{len(rep.failed)} raised, {rep.wall_s:.0f} s)")
    return SweepResult(points, rep, summary, out)
