"""Rank identification candidates by their fit tables' Overall figures instead of the fit's score.

``morphogear identify`` scores a candidate by the distance of its per-trial RMSEs and maxima to
the paper's (docs/identification.md). The target of the held-out tables is stated in Overall
figures (the mean of the per-trial RMSEs, the largest trial maximum). This script reads the
candidates of identification reports (``results.json``) and ranks them, on the tables they were
fitted to, by the mean over fit robots, tables and the two figures of (ln(simulated / paper))^2
of those Overall figures. It reads only what the fit walked: no held-out figure enters.

    python bench/overall_rank.py [--reports A/results.json,B/results.json] [--top 15] [--show FOLDER#N]
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mav_sim_stub.experiments.config import PAPER  # noqa: E402


def overall_distance(figures: dict) -> tuple[float, dict] | None:
    """The Overall-figure distance of one candidate's fit figures, and its figures by table; None
    when a fit robot's table has no figures (a fall, a refusal)."""
    parts, by_table = [], {}
    for key, per_seed in figures.items():
        path, gait = key.split("/")
        paper_rmse, paper_max = PAPER[(path, gait)]["overall"]
        if any(s is None or s.get("rmse_cm") is None for s in per_seed):
            return None
        for s in per_seed:
            parts.append(math.log(s["rmse_cm"] / paper_rmse) ** 2)
            parts.append(math.log(s["max_error_cm"] / paper_max) ** 2)
        by_table[key] = tuple(sum(s[f] for s in per_seed) / len(per_seed) for f in ("rmse_cm", "max_error_cm"))
    return sum(parts) / len(parts), by_table


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--reports", help="identification reports, comma-separated (default: every "
                                      "docs/results/identify_walk_axis*/results.json)")
    ap.add_argument("--top", type=int, default=15, help="candidates printed (default: %(default)s)")
    ap.add_argument("--show", default="", metavar="FOLDER#N,...",
                    help="also print the rank of these candidates (identify_walk_axis_mixed#1: that report's first)")
    args = ap.parse_args()
    paths = ([Path(p) for p in args.reports.split(",")] if args.reports else
             sorted(Path(p) for p in glob.glob(str(ROOT / "docs/results/identify_walk_axis*/results.json"))))
    rows, tables = [], None
    for path in paths:
        res = json.loads(path.read_text())
        for cand in res["candidates"]:
            figs = cand.get("figures") or {}
            if tables is None:
                tables = sorted(figs)
            if sorted(figs) != tables:
                continue                    # another run's fit tables: not comparable
            got = overall_distance(figs)
            if got is not None:
                rows.append((got[0], cand["score"], f"{path.parent.name}#{cand['index']}", got[1], cand["values"]))
    rows.sort(key=lambda r: r[0])
    print(f"{len(rows)} candidates of {len(paths)} reports, fit tables {', '.join(tables or [])}; "
          "Overall distance (mean of ln(sim/paper)^2), the fit's score, the candidate, its Overall figures "
          "(mean over fit robots) and its play / hip-yaw spread, deg")
    for dist, sc, name, by_table, values in rows[:args.top]:
        figs = "; ".join(f"{k.split('/')[1]} {r:.2f}/{m:.2f}" for k, (r, m) in by_table.items())
        play, hy = values.get("backlash_deg"), values.get("hip_yaw_zero_sigma_deg")
        extra = " ".join(f"{n} {v:.2f}" for n, v in (("play", play), ("hip-yaw", hy)) if v is not None)
        print(f"{dist:.4f}  score {sc:.3f}  {name:48s} {figs}  {extra}")
    shown = [n for n in args.show.split(",") if n]
    for rank, (dist, sc, name, _, _) in enumerate(rows, 1):
        if name in shown:
            print(f"{name}: rank {rank} of {len(rows)}, Overall distance {dist:.4f}, score {sc:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
