"""The experiments' reports: tables laid out like the paper's Tables I-IV, the variants side by
side, the rotor-assist sweeps, and the plots (the paper's Figs. 5-9 as PNGs)."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from foundation.params import GaitParams
from foundation.sim_robot_params import PLACEMENT_YAW_SIGMA_DEG

from .config import (
    LOOP_LABELS,
    PAPER,
    TARGETS,
    VARIANT_OF,
    ExperimentConfig,
    reference_path,
    walk_axis_text,
)
from .trial import SHORT_FRACTION, TrialResult


def _short_text(ov: dict) -> str:
    """' (N short)' when N completed trials walked less than SHORT_FRACTION of the path, else ''."""
    return f" ({ov['short']} short)" if ov.get("short") else ""


def _outcome(t: dict) -> str:
    """A trial's outcome cell: completed (short: the share of the path it walked), or why not."""
    if t["status"] != "completed":
        return f"{t['status']}: {t['reason']}"
    if t.get("short") and t.get("commanded_m"):
        return f"completed, short ({100 * t['progress_m'] / t['commanded_m']:.0f} % of the {t['commanded_m']:.2f} m)"
    return "completed"


def _fmt_pe(pe: dict | None) -> str:
    return "-" if not pe else f"{pe['rms']:.1f} / {pe['max']:.1f}"


def comparison_markdown(comp: dict) -> str:
    cfg = comp["config"]
    lines = ["# MorphoGear walking: open loop, closed loop, calibrated and the paper side by side", "",
             f"Seed {cfg['seed']}, {cfg['trials']} trials per gait and variant, the same robot (joint zero errors: hip "
             f"yaw sigma {cfg['hip_yaw_zero_sigma_deg']:g} deg, pitch/knee {cfg['pitch_knee_zero_sigma_deg']:g} deg; "
             f"backlash {cfg['backlash_deg']:g} deg on {', '.join(cfg['backlash_joints'])}), the same placements, "
             "floors and mocap noise in every variant. Closed loop: per-cycle corrections (the companion's LineKeeper, "
             "GaitEngine.correct); '+ body trim within cycles' adds the body trim set at every pose (LineKeeper's "
             "BodyTrimController, GaitEngine.trim). Error: cross-track distance of the true body path (mocap) from the line.", ""]
    if any(row.get("walk_assist") is not None for row in comp["variants"]):
        lines += ["Rotor assist (variants '..., rotor assist F'): the FC stub rides along in GUIDED_NOGPS, spins up "
                  "before the gait and down after it stands, holds the body level while the rotors carry F of the "
                  "weight (params_data/assist.toml); in the other variants it rides along disarmed (their trials sample "
                  "for sample). Sway: RMS of roll and of pitch about their own mean over the walk, combined; "
                  "energy: the FC battery model's V x I over the walk per metre walked.", ""]
    if comp.get("calibration_source"):
        lines += [f"Calibration ({comp['calibration_source']}, morphogear calibrate), hip yaw, deg: "
                  f"`{[round(r[0], 3) for r in comp['calibration_deg']]}`", ""]
    keys = []
    for row in comp["variants"]:
        for r in row["runs"]:
            if (r["path"], r["gait"]) not in keys:
                keys.append((r["path"], r["gait"]))
    for path, gait in keys:
        paper = PAPER.get((path, gait))
        target = TARGETS.get((path, gait))
        assisted = any(row.get("walk_assist") is not None for row in comp["variants"])
        extra_h = " roll/pitch sway RMS, deg | energy, Wh/m |" if assisted else ""
        extra_s = "---|---|" if assisted else ""
        extra_e = " - | - |" if assisted else ""
        lines += [f"## {path}, {gait}", "",
                  "| variant | RMSE, cm | max, cm | distance, m | completed | estimator error vs truth, cm (RMS / max) |" + extra_h,
                  "|---|---|---|---|---|---|" + extra_s]
        if paper:
            lines.append(f"| paper (Table {paper['table']}, open loop) | {paper['overall'][0]:.1f} | {paper['overall'][1]:.1f} "
                         "| 1 | 7/7 | - |" + extra_e)
        if target:
            tmax = f"<= {target[1]:g}" if target[1] else "-"
            lines.append(f"| target (issue 7) | <= {target[0]:g} | {tmax} | | | |" + (" | |" if assisted else ""))
        for row in comp["variants"]:
            for r in row["runs"]:
                if (r["path"], r["gait"]) != (path, gait):
                    continue
                ov = r["overall"]
                pe = r.get("pose_error_cm")
                n = ov["completed"] + ov.get("failed", 0)
                dist = "-" if ov.get("mean_progress_m") is None else f"{ov['mean_progress_m']:.2f}"
                more = (f" {_fmt(ov.get('sway_rms_deg'), 2)} | {_fmt(ov.get('wh_per_m'), 3)} |" if assisted else "")
                lines.append(f"| {row['label']} | {_fmt(ov['rmse_cm'])} | {_fmt(ov['max_error_cm'])} | {dist} | "
                             f"{ov['completed']}/{n}{_short_text(ov)} | {_fmt_pe(pe)} |" + more)
        lines.append("")
    return "\n".join(lines) + "\n"


def plot_assist(out: Path, gait: str, runs: list[dict], cfg: ExperimentConfig) -> Path:
    """Error, sway and energy against assist, every plan of ``gait`` on the same axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    styles = ("-", "--", ":")
    base = None
    for n, run in enumerate(runs):
        rows, ls, lab = run["levels"], styles[n % len(styles)], run["plan"]
        a = [r["assist"] for r in rows]

        def col(key, rows=rows):
            return [np.nan if r["summary"].get(key) is None else r["summary"][key] for r in rows]

        axes[0].plot(a, col("rmse_cm"), "o" + ls, color=f"C{n}", label=f"RMSE, {lab}")
        axes[0].plot(a, col("max_error_cm"), "s" + ls, color=f"C{n}", alpha=0.45, label=f"max, {lab}")
        pl = run.get("planned") or {}
        if pl.get("rmse_cm") is not None:
            axes[0].axhline(pl["rmse_cm"], color=f"C{n}", lw=0.8, ls="-.", label=f"planned path RMSE {pl['rmse_cm']:.1f}, {lab}")
        axes[1].plot(a, col("roll_rms_deg"), "o" + ls, color=f"C{n}", alpha=0.5, label=f"roll RMS, {lab}")
        axes[1].plot(a, col("pitch_rms_deg"), "s" + ls, color=f"C{n}", alpha=0.5, label=f"pitch RMS, {lab}")
        axes[1].plot(a, col("sway_rms_deg"), "^" + ls, color="k" if n == 0 else f"C{n}", label=f"combined, {lab}")
        axes[2].plot(a, col("wh_per_m"), "o" + ls, color=f"C{n}", label=lab)
        if n == 0:
            base = col("sway_rms_deg")[0]
    paper = PAPER.get((cfg.path, gait))
    if paper:
        axes[0].axhline(paper["overall"][0], color="gray", ls=":", label=f"paper RMSE {paper['overall'][0]} (unassisted)")
    if gait == "canter":
        axes[0].axhline(2.0, color="red", lw=0.8, ls=":", label="target RMSE 2 cm (issue 8)")
    t7 = TARGETS.get((cfg.path, gait)) if cfg.closed_loop else None
    if t7:
        axes[0].axhline(t7[0], color="red", lw=0.8, ls="--", label=f"target RMSE {t7[0]:g} cm (issue 7)")
    if base is not None and np.isfinite(base):
        axes[1].axhline(base / 3.0, color="red", lw=0.8, ls=":", label="target: combined / 3 of unassisted")
    if any(run["gait"] in VARIANT_OF for run in runs):
        for ax in axes:
            ax.axvline(cfg.straight_canter_min, color="C1", lw=0.8, ls=":",
                       label=f"straight plan refused below {cfg.straight_canter_min:g}")
    axes[0].set_ylabel("cross-track error, cm")
    axes[0].set_title("path error")
    axes[1].set_ylabel("sway, deg")
    axes[1].set_title("body sway")
    axes[2].set_ylabel("battery energy, Wh per m walked")
    axes[2].set_title("energy")
    for ax in axes:
        ax.set_xlabel("rotor assist, fraction of weight")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    where = f"straight {cfg.distance_m:g} m" if cfg.path == "straight" else f"right angle, {cfg.right_angle_steps} steps per leg"
    loop = ", " + LOOP_LABELS[cfg.closed_loop_mode] if cfg.closed_loop else ", open loop"
    fig.suptitle(f"rotor-assisted {gait}, {where}{loop}, {cfg.trials} trials per level (seed {cfg.seed})")
    fig.tight_layout()
    path = out / f"assist_{gait}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def assist_markdown(results: dict) -> list[str]:
    lines: list[str] = []
    runs = results.get("assist", [])
    # the unassisted baseline of each gait (its own plan at 0): sway reductions are against it
    baseline = {r["gait"]: r["levels"][0]["summary"] for r in runs if r["gait"] == r.get("base_gait", r["gait"])}
    for run in runs:
        paper = run["paper"]
        base = baseline.get(run.get("base_gait", run["gait"]), run["levels"][0]["summary"])
        where = {"straight": "straight line", "right-angle": "right angle"}[run.get("path", "straight")]
        loop = ", closed loop" if results["config"].get("closed_loop") else ""
        lines += [f"## Rotor-assisted {run['gait']} ({run.get('plan', run['gait'])}), {where}{loop}", "",
                  "Walk window: first gait command (after the spin-up) to standing again (before the spin-down). "
                  "Sway: RMS of roll and of pitch about their own mean over the walk (truth at 100 Hz); "
                  "peak-to-peak is the range; 'sway vs unassisted' is against the unassisted "
                  f"{run.get('base_gait', run['gait'])} (its own plan at 0). Energy: the FC battery model's V x I over the walk window, "
                  "per metre walked (idle avionics + servo current included; 0 = rotors off). "
                  "Thrust: mean and peak of all rotors over the walk, as a share of the weight.", "",
                  "| assist (weight fraction) | RMSE, cm | max, cm | distance, m | roll / pitch RMS, deg | "
                  "roll / pitch p2p, deg | sway vs unassisted | energy, Wh/m | mean power, W | thrust mean / peak, of weight | completed |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        if paper:
            lines.append(f"| paper (unassisted, Table {paper['table']}) | {paper['overall'][0]:.1f} | {paper['overall'][1]:.1f} "
                         "| 1 m | - | - | - | - | - | - | 7/7 |")
        t7 = run.get("target_issue7")
        if t7:
            lines.append(f"| target (issue 7) | <= {t7[0]:g} | {'-' if t7[1] is None else f'<= {t7[1]:g}'} "
                         "| | | | | | | | |")
        for row in run["levels"]:
            s = row["summary"]
            if s.get("sway_rms_deg") is None:
                why = f" (refused: {s['refused_reason']})" if s.get("refused") else ""
                lines.append(f"| {row['assist']:.2f} | - | - | - | - | - | - | - | - | - | "
                             f"{s['completed']}/{len(row['trials'])}{why} |")
                continue
            red = (base["sway_rms_deg"] / s["sway_rms_deg"]) if base.get("sway_rms_deg") else None
            is_base = row["assist"] == 0 and s is base
            label = f"{row['assist']:.2f}" + (" (unassisted)" if row["assist"] == 0 else "")
            mt = s.get("mean_thrust_weight_fraction")
            lines.append(
                f"| {label} | {_fmt(s['rmse_cm'])} | {_fmt(s['max_error_cm'])} | {s['mean_progress_m']:.2f} | "
                f"{s['roll_rms_deg']:.2f} / {s['pitch_rms_deg']:.2f} | {s['roll_p2p_deg']:.1f} / {s['pitch_p2p_deg']:.1f} | "
                f"{'-' if red is None else ('baseline' if is_base else f'{red:.1f}x lower')} | {s['wh_per_m']:.3f} | {s['mean_power_w']:.0f} | "
                f"{'-' if mt is None else f'{mt:.2f}'} / {s['peak_thrust_weight_fraction']:.2f} | "
                f"{s['completed']}/{len(row['trials'])}{_short_text(s)} |")
        pl = run.get("planned")
        if pl and pl.get("rmse_cm") is not None:
            lines.append(f"| gait engine's planned path (no physics) | {pl['rmse_cm']:.1f} | {pl['max_error_cm']:.1f} "
                         "| - | - | - | - | - | - | - | - |")
        lines += ["", f"![error, sway and energy against assist]({run['plot']})", ""]
    lines += _side_by_side(runs, baseline)
    return lines


def _side_by_side(runs: list[dict], baseline: dict) -> list[str]:
    """Per assist level, every plan of a gait in one row, against the issue's targets."""
    lines: list[str] = []
    by_gait: dict[str, list[dict]] = {}
    for r in runs:
        by_gait.setdefault(r.get("base_gait", r["gait"]), []).append(r)
    for gait, plans in by_gait.items():
        if len(plans) < 2:
            continue
        base = baseline.get(gait) or {}
        paper = plans[0]["paper"]
        head = "| assist | " + " | ".join(
            f"{p['gait']}: RMSE / max, cm | {p['gait']}: sway, deg (x lower) | {p['gait']}: Wh/m" for p in plans) + " |"
        lines += [f"## {gait}: the plans side by side", "",
                  "Targets (issue 8): RMSE <= 2 cm and sway at least 3x lower than the unassisted "
                  f"{gait} (combined roll/pitch RMS {_fmt(base.get('sway_rms_deg'), 2)} deg). "
                  + (f"Paper, unassisted: RMSE {paper['overall'][0]} cm, max {paper['overall'][1]} cm. " if paper else "")
                  + "A cell 'refused' is the gait engine refusing the plan at that assist.", "",
                  head, "|---|" + "---|---|---|" * len(plans)]
        for i, row0 in enumerate(plans[0]["levels"]):
            cells = [f"{row0['assist']:.2f}"]
            for p in plans:
                s = p["levels"][i]["summary"]
                if s.get("sway_rms_deg") is None:
                    cells += ["refused" if s.get("refused") else "-", "-", "-"]
                    continue
                red = base["sway_rms_deg"] / s["sway_rms_deg"] if base.get("sway_rms_deg") else None
                ok_r = "met" if s["rmse_cm"] <= 2.0 else "not met"
                ok_s = "" if red is None else (f" ({red:.1f}x, {'met' if red >= 3.0 else 'not met'})"
                                               if row0["assist"] > 0 else " (baseline)")
                cells += [f"{_fmt(s['rmse_cm'])} / {_fmt(s['max_error_cm'])} ({ok_r})",
                          f"{s['sway_rms_deg']:.2f}{ok_s}", f"{s['wh_per_m']:.3f}"]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _patch_text(cfg: dict) -> str:
    sigma = cfg.get("friction_patch_sigma", 0.0)
    return f" (the grip varying by a log-normal spread of {sigma:g} from one floor tile to the next)" if sigma else ""


def config_json(cfg: ExperimentConfig) -> dict:
    d = asdict(cfg)
    d["assist"] = list(cfg.assist)
    d["gaits"] = list(cfg.gaits)
    d["friction_range"] = list(cfg.friction_range)
    d["backlash_joints"] = list(cfg.backlash_joints)
    return d


def trial_json(t: TrialResult) -> dict:
    d = asdict(t)
    d.pop("cross_track_m")
    d["trajectory_ne_m"] = [[round(a, 5), round(b, 5)] for a, b in t.trajectory_ne_m[::5]]
    return d


def plot_trajectories(out: Path, cfg: ExperimentConfig, gait: str, trials: list[TrialResult], gp: GaitParams) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ref = reference_path(cfg.path, cfg.distance_m, cfg.right_angle_steps * gp.common.step_length_m).points
    fig, ax = plt.subplots(figsize=(7, 4.5) if cfg.path == "straight" else (6, 6))
    ax.plot(ref[:, 1] * 100 if cfg.path != "straight" else ref[:, 0] * 100,
            ref[:, 0] * 100 if cfg.path != "straight" else ref[:, 1] * 100,
            color="#7fd3ff", lw=4, label="reference")
    for t in trials:
        p = np.asarray(t.trajectory_ne_m)
        if not len(p):
            continue
        lbl = f"trial {t.trial}" + ("" if t.status == "completed" else f" ({t.status})")
        if cfg.path == "straight":
            ax.plot(p[:, 0] * 100, p[:, 1] * 100, lw=1.2, label=lbl)
        else:
            ax.plot(p[:, 1] * 100, p[:, 0] * 100, lw=1.2, label=lbl)
    if cfg.path == "straight":
        ax.set_xlabel("forward (north), cm")
        ax.set_ylabel("sideways (east, + = right), cm")
    else:
        ax.set_xlabel("east (right), cm")
        ax.set_ylabel("north (forward), cm")
        ax.set_aspect("equal")
    loop = LOOP_LABELS[cfg.closed_loop_mode] if cfg.closed_loop else "open loop"
    ax.set_title(f"{gait}, {cfg.path} path: simulated MorphoGear, {loop} (seed {cfg.seed})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    path = out / f"trajectories_{cfg.path}_{gait}.png"
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fmt(x, digits: int = 1) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def results_markdown(results: dict) -> str:
    """The results as tables laid out like the paper's Tables I-IV, the paper's figures beside."""
    cfg = results["config"]
    lines = ["# MorphoGear walking experiments (simulated)", "",
             f"Seed {cfg['seed']}, {cfg['trials']} trials per gait, theta1_init = {cfg['theta1_init_deg']:g} deg, "
             f"path `{cfg['path']}`"
             + (f" ({cfg['distance_m']:g} m)" if cfg["path"] == "straight" else f" ({cfg['right_angle_steps']} steps per leg)")
             + (" on bumpy ground (seeded heightfield, 2-4 cm bumps beyond a flat start pad)" if cfg.get("terrain") == "bumps" else "")
             + ({"cycles": ". Closed loop: each gait cycle corrected from the mocap (the companion's LineKeeper, GaitEngine.correct).",
                 "ticks": ". Closed loop: each gait cycle corrected from the mocap (the companion's LineKeeper, GaitEngine.correct) "
                          "and, within each cycle, a body trim set at every pose (LineKeeper's BodyTrimController, "
                          "GaitEngine.trim; the stance feet push the body back across the line, the trim reached is "
                          "handed over into the next cycle's plan at its boundary).",
                 "walk-to": ". Closed loop: every leg of the path a WALK_TO (the companion keeps the line and walks on "
                            "until it is there)."}[cfg.get("closed_loop_mode", "cycles")]
                if cfg.get("closed_loop") else ". Open loop: the gait engine never sees the mocap.")
             + " " + walk_axis_text(cfg.get("walk_axis")), "",
             "Servos: " + ", ".join(f"{j} {m}" for j, m in results.get("servos", {}).items())
             + (" (hip yaw swapped for this what-if run)" if cfg.get("hip_yaw_servo") else " (params_data/robot.toml)") + ".", "",
             f"Robot: {results.get('robot', 'the configuration given')} (docs/identification.md).", "",
             "Model imperfections (one robot for all trials, drawn from the seed): hip-yaw zero error "
             f"sigma {cfg['hip_yaw_zero_sigma_deg']:g} deg, hip-pitch/knee {cfg['pitch_knee_zero_sigma_deg']:g} deg; "
             f"backlash {cfg['backlash_deg']:g} deg (+-{100 * cfg.get('backlash_spread', 0.4):.0f} %) on "
             f"{', '.join(cfg['backlash_joints'])}; servos saturating at "
             f"{cfg.get('servo_saturation_error_deg', 4.0):g} deg of error, damping ratio {cfg.get('servo_damping_ratio', 0.7):g}; "
             f"frame mass shares (motors, arms, battery) {list(cfg.get('frame_mass_share', (0.25, 0.07, 0.17)))}; "
             "centre of mass {:g} mm forward, {:g} mm right of the hips' centre. ".format(
                 *(1000 * x for x in cfg.get('com_offset_m', (0.0, 0.0)))) +
             f"Per trial: placement ({1000 * cfg.get('placement_sigma_m', 0.003):g} mm, "
             f"{cfg.get('placement_yaw_sigma_deg', PLACEMENT_YAW_SIGMA_DEG):g} deg), start within the play, floor friction "
             f"{cfg['friction_range'][0]:g}-{cfg['friction_range'][1]:g}{_patch_text(cfg)}, mocap noise "
             f"{1000 * cfg.get('mocap_position_sigma_m', 0.0003):g} mm.", "",
             "Drawn zero offsets, deg (rows: " + ", ".join(results["robot_errors_deg"]["legs"])
             + "; columns hip yaw, hip pitch, knee): `" + json.dumps(results["robot_errors_deg"]["zero_offset"]) + "`", ""]
    lines += assist_markdown(results)
    for run in results["runs"]:
        paper = run["paper"]
        title = {"straight": "Straight line", "right-angle": "Right angle"}[run["path"]]
        tab = f" (paper's Table {paper['table']})" if paper else ""
        lines += [f"## {title}, {run['gait']}{tab}", "",
                  "| | RMSE, cm (sim) | Max error, cm (sim) | RMSE, cm (paper) | Max error, cm (paper) | distance covered, m (sim) | outcome |",
                  "|---|---|---|---|---|---|---|"]
        for t in run["trials"]:
            p = paper["trials"][t["trial"] - 1] if paper and t["trial"] <= len(paper["trials"]) else (None, None)
            outcome = _outcome(t)
            lines.append(f"| Trial {t['trial']} | {_fmt(t['rmse_cm'])} | {_fmt(t['max_error_cm'])} | "
                         f"{_fmt(p[0])} | {_fmt(p[1])} | {t['progress_m']:.2f} | {outcome} |")
        ov = run["overall"]
        po = paper["overall"] if paper else (None, None)
        dist = "-" if ov.get("mean_progress_m") is None else f"{ov['mean_progress_m']:.2f} (mean)"
        lines.append(f"| Overall | {_fmt(ov['rmse_cm'])} | {_fmt(ov['max_error_cm'])} | {_fmt(po[0])} | {_fmt(po[1])} | "
                     f"{dist} | {ov['completed']}/{len(run['trials'])} completed{_short_text(ov)}, {ov['fell']} fell |")
        lines.append("")
        if ov.get("short"):
            lines.append(f"Short: a completed trial that walked less than {100 * SHORT_FRACTION:.0f} % of the distance "
                         "commanded; its errors are over the shorter walk.")
        if ov.get("mean_progress_m") is not None:
            lines.append(f"Mean distance covered {ov['mean_progress_m']:.2f} m; mean sideways offset "
                         f"{ov['mean_lateral_cm']:+.1f} cm (+ = right of the line).")
        sw = [t["swing_foot_contact_fraction"] for t in run["trials"]]
        errs = [t["max_tracking_error_deg"] for t in run["trials"] if t["max_tracking_error_deg"]]
        if errs:
            worst = {j: max(e[j] for e in errs) for j in errs[0]}
            lines.append(f"Diagnostics: feet planned in swing were on the ground {100 * float(np.mean(sw)):.0f} % "
                         "of their swing time; worst servo tracking error, deg: "
                         + ", ".join(f"{j} {v:.1f}" for j, v in worst.items()) + ".")
        n_trim = sum(t.get("trims", 0) for t in run["trials"])
        if n_trim:
            lines.append(f"Body trim: {n_trim} trims set, {100 * sum(t['trims_saturated'] for t in run['trials']) / n_trim:.0f} % "
                         f"of them at the bounds the command was checked for; "
                         f"{sum(t['trims_refused'] for t in run['trials'])} refused by the engine (out of the rest of "
                         "the cycle's reach: less was asked instead).")
        if run.get("plot"):
            lines += ["", f"![{run['gait']} trajectories]({run['plot']})"]
        lines.append("")
    tm = results.get("timing", {})
    if tm.get("real_time_factor"):
        lines.append(f"Simulated {tm['simulated_s']:.0f} s in {tm['wall_s']:.1f} s of wall time "
                     f"({tm['real_time_factor']:.1f}x real time).")
    return "\n".join(lines) + "\n"
