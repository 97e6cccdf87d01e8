"""Benchmark: the running companion walking the paper's right-angle path, WALK against WALK_TO.

The paper's right-angle trial is 4 trot steps forward, then 4 to the right (0.84 m each at
the 0.21 m step). Here real processes walk it in real time: ``morphogear sim`` (the robot with
the joint-zero errors of ``--joint-errors-seed``) streams its truth pose as ATT_POS_MOCAP at
50 Hz, which ``bench/line_keeping_live.py``'s relay records and forwards to the companion's
ground-station endpoint, so the companion's ground estimator fuses it. Each setting is a
command style and a line keeping setting (the companion's ``--line-keeping``, or ``off``):

* ``walk``: two body-frame WALK commands, 0.84 m forward then 0.84 m right, each keeping the
  line from where it began (what a script had before WALK_TO);
* ``walk_to``: two WALK_TO commands to the path's corner and end, computed from the
  companion's estimate as the run starts (``mg_pos_n``/``mg_pos_e``/``mg_pos_yaw``): the second
  line starts at the corner, and each ends within the acceptance radius (``--accept``).

Reported per run and as means, with the ratio against the first setting: the truth's
cross-track RMSE and max against the path polyline (the paper's measure), the truth's distance
from the corner and from the end when each command ended, the legs WALK_TO needed, the time.

    python bench/walk_to_live.py [--runs 2] [--settings walk/off,walk/cycles,walk_to/cycles]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

sys.path.insert(0, str(Path(__file__).resolve().parent))
from line_keeping_live import start_stack  # noqa: E402

from foundation.protocol import CMD_WALK, CMD_WALK_TO, GAITS  # noqa: E402
from modes.walk.path import Polyline  # noqa: E402
from morphogear.commands.demo_cmd import stop_all  # noqa: E402

KEEPING = ("off", "cycles", "ticks", "trim")


def wait_pose(link, timeout_s: float = 10.0) -> tuple[float, float, float]:
    vals: dict[str, float] = {}
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and len(vals) < 3:
        m = link.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=0.5)
        if m is not None and m.get_srcComponent() == 191 and m.name in ("mg_pos_n", "mg_pos_e", "mg_pos_yaw"):
            vals[m.name] = float(m.value)
    if len(vals) < 3:
        raise SystemExit("no ground estimate (mg_pos_*) from the companion")
    return vals["mg_pos_n"], vals["mg_pos_e"], vals["mg_pos_yaw"]


def run_command(link, command: int, params, timeout_s: float, texts: list[str], estimate=None) -> int:
    """Send ``command`` and wait for its final ack (its result, -1 on timeout); the companion's
    STATUSTEXTs go to ``texts``, its estimate (t, north, east) to ``estimate``."""
    link.mav.command_long_send(1, 191, command, 0, *params)
    deadline = time.monotonic() + timeout_s
    pending: dict[str, float] = {}
    while time.monotonic() < deadline:
        m = link.recv_match(type=["COMMAND_ACK", "STATUSTEXT", "NAMED_VALUE_FLOAT"], blocking=True, timeout=0.5)
        if m is None:
            continue
        if m.get_type() == "NAMED_VALUE_FLOAT":
            if estimate is not None and m.get_srcComponent() == 191 and m.name in ("mg_pos_n", "mg_pos_e"):
                pending[m.name] = float(m.value)
                if len(pending) == 2:
                    estimate.append((time.monotonic(), pending["mg_pos_n"], pending["mg_pos_e"]))
                    pending = {}
        elif m.get_type() == "STATUSTEXT":
            if m.get_srcComponent() == 191:
                texts.append(m.text)
        elif m.command == command and m.result != mavlink.MAV_RESULT_IN_PROGRESS:
            return int(m.result)
    return -1


def one_run(setting: str, args, out: Path, run_id: int) -> dict:
    command, keeping = setting.split("/")
    procs, relay, link = start_stack(keeping, args, out, tag=f"{command}-{keeping}-{run_id}")
    try:
        n0, e0, yaw = wait_pose(link)
        leg = args.steps * args.step_m
        fwd, right = np.array([math.cos(yaw), math.sin(yaw)]), np.array([-math.sin(yaw), math.cos(yaw)])
        path = np.array([(n0, e0), (n0, e0) + leg * fwd, (n0, e0) + leg * fwd + leg * right])
        gait = GAITS.index(args.gait)
        texts: list[str] = []
        estimate: list[tuple[float, float, float]] = []
        timeout = 30.0 + leg / 0.03
        t0 = time.monotonic()
        ends = []
        for k, target in enumerate(path[1:]):
            if command == "walk":
                params = (leg, 90.0 * k, gait, 1.0, 0, 0, k + 1)
                result = run_command(link, CMD_WALK, params, timeout, texts, estimate)
            else:
                params = (float(target[0]), float(target[1]), gait, 1.0, args.accept, 0, k + 1)
                result = run_command(link, CMD_WALK_TO, params, timeout, texts, estimate)
            ends.append(time.monotonic())
            if result != mavlink.MAV_RESULT_ACCEPTED:
                raise SystemExit(f"{setting}: command {k + 1} ended with result {result}: {texts[-5:]} (logs in {out})")
        t1 = time.monotonic()
        time.sleep(0.5)
        s = np.array([r for r in relay.samples if t0 <= r[0] <= t1 + 0.5])
        if len(s) < 10:
            raise SystemExit("no truth samples: is the mocap stream up?")
        err = Polyline(path).cross_track_m(s[:, 1:3])     # across the path, its open ends extended
        at = []
        for t_end, target in zip(ends, path[1:], strict=True):
            i = int(np.searchsorted(s[:, 0], t_end))
            at.append(float(np.linalg.norm(s[min(i, len(s) - 1), 1:3] - target)))
        legs = sum(1 for t in texts if "to go from" in t)
        est = np.array(estimate) if estimate else np.zeros((0, 3))
        # the estimate against the truth at the same instants (the truth at 50 Hz, interpolated)
        est_err = [float(np.hypot(n - np.interp(t, s[:, 0], s[:, 1]), e - np.interp(t, s[:, 0], s[:, 2])))
                   for t, n, e in est if s[0, 0] <= t <= s[-1, 0]]
        link.close()
        first = s[:, 0] <= ends[0]
        if args.texts:
            print("\n".join(f"      > {t}" for t in texts if t.startswith("walk")), flush=True)
        return {"rmse": float(np.sqrt(np.mean(err ** 2))), "max": float(err.max()), "corner": at[0],
                "end": at[1], "extra_legs": legs, "seconds": t1 - t0,
                "rmse_legs": (float(np.sqrt(np.mean(err[first] ** 2))), float(np.sqrt(np.mean(err[~first] ** 2)))),
                "track": s[:, 1:3], "path": path,
                "est_err_max": max(est_err) if est_err else math.nan,
                "est_err_rms": float(np.sqrt(np.mean(np.square(est_err)))) if est_err else math.nan}
    finally:
        stop_all(procs)
        relay.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 epilog="Each run starts its own sim and companion (about 45 s a run).")
    ap.add_argument("--settings", default="walk/off,walk/cycles,walk_to/cycles",
                    help="comma-separated COMMAND/KEEPING: COMMAND walk or walk_to, KEEPING off or the "
                         "companion's --line-keeping cycles / ticks / trim; the first is the baseline "
                         "(default walk/off,walk/cycles,walk_to/cycles)")
    ap.add_argument("--runs", type=int, default=2, help="runs per setting (default 2)")
    ap.add_argument("--gait", choices=("trot", "canter", "gallop"), default="trot")
    ap.add_argument("--steps", type=int, default=4, help="gait steps per leg of the path (paper: 4)")
    ap.add_argument("--step-m", type=float, default=0.21, help="step length, m (params/gait.toml: 0.21)")
    ap.add_argument("--accept", type=float, default=0.05, help="WALK_TO acceptance radius, m (default 0.05)")
    ap.add_argument("--hz", type=float, default=50.0, help="the line keeper's rate, --body-trim-hz (default 50)")
    ap.add_argument("--seed", type=int, default=0, help="the sim robot's joint-zero errors (--joint-errors-seed)")
    ap.add_argument("--texts", action="store_true", help="print the companion's walk STATUSTEXTs of each run")
    ap.add_argument("--plot", help="write the tracks here (PNG; default walk_to_live.png in the log folder)")
    args = ap.parse_args()
    settings = args.settings.split(",")
    for st in settings:
        c, _, k = st.partition("/")
        if c not in ("walk", "walk_to") or k not in KEEPING:
            ap.error(f"bad setting {st!r}: COMMAND/KEEPING with COMMAND walk or walk_to, KEEPING one of {KEEPING}")
    out = Path(tempfile.mkdtemp(prefix="walk_to_live-"))
    leg = args.steps * args.step_m
    print(f"right-angle path live: {args.gait}, {leg:.2f} m forward then {leg:.2f} m right, {args.runs} run(s) "
          f"per setting, robot errors of seed {args.seed} (logs in {out})", flush=True)
    table: dict[str, list[dict]] = {}
    for st in settings:
        for i in range(args.runs):
            r = one_run(st, args, out, i)
            table.setdefault(st, []).append(r)
            print(f"  {st:>15}, run {i + 1}: cross-track RMSE {r['rmse'] * 100:5.2f} cm (forward "
                  f"{r['rmse_legs'][0] * 100:.2f}, right {r['rmse_legs'][1] * 100:.2f}), max {r['max'] * 100:5.2f} cm; "
                  f"off the corner {r['corner'] * 100:5.1f} cm, off the end {r['end'] * 100:5.1f} cm; "
                  f"{r['extra_legs']} extra leg(s); estimate off the truth {r['est_err_rms'] * 100:.1f} cm RMS, "
                  f"{r['est_err_max'] * 100:.1f} max; {r['seconds']:.0f} s", flush=True)
    base = np.mean([r["rmse"] for r in table[settings[0]]])
    print("\nsetting            RMSE     max      corner   end      RMSE ratio to the first   (means, cm)")
    for st, runs in table.items():
        m = {k: np.mean([r[k] for r in runs]) for k in ("rmse", "max", "corner", "end")}
        print(f"  {st:>15}  {m['rmse'] * 100:6.2f}  {m['max'] * 100:6.2f}   {m['corner'] * 100:6.1f}   "
              f"{m['end'] * 100:6.1f}   {m['rmse'] / base:5.2f}")
    plot = Path(args.plot) if args.plot else out / "walk_to_live.png"
    plot_tracks(table, plot)
    print(f"\nplot: {plot}")


def plot_tracks(table: dict[str, list[dict]], path: Path) -> None:
    """The path and every run's truth track, from above (east right, north up), in the path's
    own frame (forward up, right to the right) so runs with different start poses overlay."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (st, runs) in enumerate(table.items()):
        for j, r in enumerate(runs):
            p0, p = r["path"][0], r["path"]
            fwd = (p[1] - p0) / np.linalg.norm(p[1] - p0)
            right = (p[2] - p[1]) / np.linalg.norm(p[2] - p[1])
            xy = np.column_stack([(r["track"] - p0) @ right, (r["track"] - p0) @ fwd])
            ax.plot(xy[:, 0] * 100, xy[:, 1] * 100, color=colours[k % len(colours)], lw=1.0,
                    label=f"{st} (RMSE {np.mean([q['rmse'] for q in runs]) * 100:.1f} cm)" if j == 0 else None)
    p = next(iter(table.values()))[0]["path"]
    leg = np.linalg.norm(p[1] - p[0])
    ax.plot([0, 0, leg * 100], [0, leg * 100, leg * 100], "k--", lw=1.0, label="path")
    ax.set_xlabel("right of the start, cm")
    ax.set_ylabel("forward of the start, cm")
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("right-angle path in the running companion (truth)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
