"""The experiments' metrics, defined once (docs/simulation.md states them for people).

**The error** of a sample is the body's distance across the reference path
(:meth:`modes.walk.path.Polyline.cross_track_m`: the nearest segment, the path's open ends
extended, its corners not), from the 100 Hz mocap over the walk (the first gait command to the
robot standing again).

**Per trial**: RMSE of the trial's errors, its maximum, the mean signed offset (+ right of the
path), and the distance walked along the path.

**Overall, as the paper computes it** (Tables I-IV; checked against its own per-trial figures:
Table I's trials average 1.93 cm, the paper prints 1.9): the Overall RMSE is the *mean of the
per-trial RMSEs*; the Overall max is the *largest trial maximum*; the abstract's maxima are
the *mean of the per-trial maxima*. The RMSE over all trials' samples pooled (always at or
above the mean of the per-trial RMSEs) is kept beside them under its own name, ``pooled_*``.
A trial that fell or was refused has no metrics and is counted apart; one that walked less than
90 % of the commanded distance keeps its metrics and is counted as short (the tables give every
trial's distance).
"""

from __future__ import annotations

import numpy as np

from modes.walk.path import Polyline


def path_errors(points_ne_m, path: Polyline) -> dict:
    """One trial's error figures (cm) from its mocap positions (N, 2) (north, east, m)."""
    p = np.asarray(points_ne_m, dtype=float).reshape(-1, 2)
    if len(p) < 2:
        return {"rmse_cm": None, "max_error_cm": None, "mean_lateral_cm": None, "cross_track_m": np.zeros(0)}
    xt = path.cross_track_m(p)
    lat = path.signed_lateral_m(p)
    return {"rmse_cm": float(np.sqrt(np.mean(xt ** 2)) * 100), "max_error_cm": float(np.max(xt) * 100),
            "mean_lateral_cm": float(np.mean(lat) * 100), "cross_track_m": xt}


def overall(trials) -> dict:
    """The experiment's figures over its trials (see the module doc: the paper's first)."""
    done = [t for t in trials if t.rmse_cm is not None]
    base = {"completed": len(done), "fell": sum(t.fell for t in trials), "failed": len(trials) - len(done),
            "short": sum(t.short for t in done)}
    if not done:
        return {"rmse_cm": None, "max_error_cm": None, "mean_max_error_cm": None,
                "pooled_rmse_cm": None, **base}
    xt = np.concatenate([np.asarray(t.cross_track_m) for t in done])
    return {"rmse_cm": float(np.mean([t.rmse_cm for t in done])),
            "max_error_cm": float(max(t.max_error_cm for t in done)),
            "mean_max_error_cm": float(np.mean([t.max_error_cm for t in done])),
            "pooled_rmse_cm": float(np.sqrt(np.mean(xt ** 2)) * 100),
            "mean_lateral_cm": float(np.mean([t.mean_lateral_cm for t in done])),
            "mean_progress_m": float(np.mean([t.progress_m for t in done])), **base}


def pose_error_summary(trials: list[dict]) -> dict | None:
    """The companion's estimate against the truth over trials (cm): RMS, max, mean at the end."""
    errs = [t["pose_error_cm"] for t in trials if t.get("pose_error_cm")]
    if not errs:
        return None
    return {"rms": float(np.sqrt(np.mean([e["rms"] ** 2 for e in errs]))), "max": float(max(e["max"] for e in errs)),
            "end_mean": float(np.mean([e["end"] for e in errs]))}


def assist_summary(trials) -> dict:
    """One assist level over its trials: the errors (as :func:`overall`), mean sway, energy per
    metre (the walk energy of all completed trials over their distance)."""
    ov = overall(trials)
    done = [t for t in trials if t.rmse_cm is not None and t.sway.get("rms_deg") is not None]
    if not done:
        return {**ov, "sway_rms_deg": None, "roll_p2p_deg": None, "pitch_p2p_deg": None, "wh_per_m": None}
    walked = sum(max(t.progress_m, 0.0) for t in done)
    return {**ov,
            "sway_rms_deg": float(np.mean([t.sway["rms_deg"] for t in done])),
            "roll_rms_deg": float(np.mean([t.sway["roll_rms_deg"] for t in done])),
            "pitch_rms_deg": float(np.mean([t.sway["pitch_rms_deg"] for t in done])),
            "roll_p2p_deg": float(np.mean([t.sway["roll_p2p_deg"] for t in done])),
            "pitch_p2p_deg": float(np.mean([t.sway["pitch_p2p_deg"] for t in done])),
            "wh_per_m": float(sum(t.energy["walk_wh"] for t in done) / walked) if walked > 0 else None,
            "mean_power_w": float(np.mean([t.energy["mean_power_w"] for t in done])),
            "mean_thrust_weight_fraction": float(np.mean([t.energy["mean_thrust_weight_fraction"] for t in done])),
            "peak_thrust_weight_fraction": float(max(t.energy["peak_thrust_weight_fraction"] for t in trials
                                                     if t.energy))}


def planned_path_error(gait: str, distance_m: float, robot, gp, rotor_assist: float = 0.0,
                       min_assist: float | None = None) -> dict:
    """Cross-track RMSE and max (cm) of the path the gait engine itself plans for a straight
    walk (its body displacement, no physics): the part of the error no stabilisation can take
    out, since the stance feet, not the rotors, set where the body goes."""
    from modes.walk.engine import GaitEngine, WalkCommand

    engine = GaitEngine(robot, gp, min_assist_fraction=min_assist)
    engine.command(WalkCommand(gait=gait, direction_rad=0.0, distance_m=distance_m, rotor_assist=rotor_assist))
    pts = []
    for _ in range(200_000):
        out = engine.tick()
        pts.append(out.body_displacement_m[:2].copy())
        if out.state == "standing" and len(pts) > 1:
            break
    e = path_errors(np.array(pts), Polyline([[0.0, 0.0], [distance_m, 0.0]]))
    return {"rmse_cm": e["rmse_cm"], "max_error_cm": e["max_error_cm"]}
