"""Soak: the land-and-walk mission again and again, in real time, against the simulated vehicle.

Starts ``morphogear sim`` and ``morphogear companion`` once (real processes, as ``morphogear
demo`` does) and runs ``examples/land_and_walk.toml`` through MAVSDK back to back until
``--minutes`` have passed (the mission under way then is finished, so a run lasts up to one
mission longer). Printed per mission: its result and time, the companion's 200 Hz loop
deadline misses so far, and the resident memory of both processes. At the end: missions
completed / failed (with the failing step and why), deadline misses (total, per minute, share
of ticks), RSS of the companion and the sim at start and end and its slope (MB per hour, a
least-squares fit over samples every 10 s), and every fault the companion reported (its
STATUSTEXTs from the session tlog: servo faults, link losses, battery, refusals).

The pack is made big enough for the run (``SIM_BATT_CAP_AH``/``BATT_CAPACITY`` 100 Ah) so the
battery failsafe, which the fault drills test, does not end the soak by design. Not run in CI.

    python bench/soak.py --minutes 30        # the soak of issue 9
    python bench/soak.py --minutes 3         # a quick check that it works

Figures and logs go to ``--out`` (default runs/soak-<time>/): ``soak.json``, ``sim.log``,
``companion.log``, the companion's tlog and joint CSV under ``logs/``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import re
import socket
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from morphogear.commands.demo_cmd import free_port, start_vehicle, stop_all  # noqa: E402
from morphogear.mission import load_mission, run_mission  # noqa: E402

SAMPLE_S = 10.0
FAULT_WORDS = ("fault", "lost", "battery", "refused", "DENIED", "FAILED", "error", "failed")
LOOP_RX = re.compile(r"loop: ticks (\d+), deadline misses (\d+), servo errors (\d+), bus retries (\d+)")


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def slope_mb_per_h(samples: list[tuple[float, float]]) -> float:
    if len(samples) < 2:
        return 0.0
    n = len(samples)
    mt = sum(t for t, _ in samples) / n
    mv = sum(v for _, v in samples) / n
    den = sum((t - mt) ** 2 for t, _ in samples)
    return 0.0 if den == 0 else sum((t - mt) * (v - mv) for t, v in samples) / den * 3600.0


def last_loop(out: Path) -> tuple[int, int, int, int] | None:
    log = out / "companion.log"
    found = LOOP_RX.findall(log.read_text(errors="replace")) if log.exists() else []
    return tuple(map(int, found[-1])) if found else None


def companion_texts(out: Path) -> list[str]:
    from pymavlink import mavutil

    from tests.e2e.vehicle_harness import TextJoiner

    paths = list((out / "logs").glob("session-*.tlog"))
    if not paths:
        return []
    mlog = mavutil.mavlink_connection(str(paths[0]), robust_parsing=True)
    joiner, texts = TextJoiner(), []
    while True:
        m = mlog.recv_match(type="STATUSTEXT")
        if m is None:
            return texts
        if m.get_srcComponent() == 191 and (t := joiner.take(m)) is not None:
            texts.append(t)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 epilog=__doc__.split("\n\n", 1)[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30.0,
                    help="start missions until this much time has passed (default 30)")
    ap.add_argument("--mission", default=str(REPO / "morphogear" / "examples" / "land_and_walk.toml"),
                    help="mission file (default morphogear/examples/land_and_walk.toml)")
    ap.add_argument("--out", default=None, help="output folder (default runs/soak-<time>)")
    args = ap.parse_args(argv)
    if not args.minutes > 0:
        ap.error("--minutes must be positive")
    steps = load_mission(args.mission)
    out = Path(args.out or REPO / "runs" / time.strftime("soak-%Y%m%d-%H%M%S"))
    out.mkdir(parents=True, exist_ok=True)
    print(f"soak: {args.minutes:g} min of {args.mission} against the simulated vehicle (logs in {out}/)",
          flush=True)
    procs = []
    missions: list[dict] = []
    rss: dict[str, list[tuple[float, float]]] = {"companion": [], "sim": []}
    t_start = time.monotonic()
    try:
        procs, connection = start_vehicle(out, free_port(), free_port(socket.SOCK_DGRAM),
                                          sim_args=("--param", "SIM_BATT_CAP_AH=100",
                                                    "--param", "BATT_CAPACITY=100000"))
        pids = {"sim": procs[0].pid, "companion": procs[1].pid}
        t_up = time.monotonic()

        def sample():
            for name, pid in pids.items():
                v = rss_mb(pid)
                if v is not None:
                    rss[name].append((time.monotonic() - t_up, v))

        async def soak():
            async def sampler():
                while True:
                    sample()
                    await asyncio.sleep(SAMPLE_S)
            task = asyncio.create_task(sampler())
            try:
                while time.monotonic() - t_up < args.minutes * 60.0:
                    if any(p.poll() is not None for p in procs):
                        print("soak: a vehicle process exited; stopping", flush=True)
                        break
                    k = len(missions) + 1
                    t0 = time.monotonic()
                    report = await run_mission(steps, connection, log=lambda *a, **kw: None)
                    dt = time.monotonic() - t0
                    bad = [r for r in report.results if not r.ok]
                    loop = last_loop(out)
                    entry = {"mission": k, "ok": report.ok, "seconds": round(dt, 1),
                             "failed_step": bad[0].step.describe() if bad else "",
                             "error": bad[0].error if bad else "",
                             "steps": len(report.results)}
                    missions.append(entry)
                    sample()
                    print(f"mission {k}: {'ok' if report.ok else 'FAILED'} in {dt:.1f} s"
                          + (f" at '{entry['failed_step']}': {entry['error']}" if bad else "")
                          + (f"; loop deadline misses {loop[1]} of {loop[0]} ticks" if loop else "")
                          + f"; RSS companion {rss['companion'][-1][1]:.1f} MB, sim {rss['sim'][-1][1]:.1f} MB",
                          flush=True)
            finally:
                task.cancel()
        asyncio.run(soak())
    except KeyboardInterrupt:
        print("soak: interrupted", flush=True)
    finally:
        stop_all(procs)
    elapsed_min = (time.monotonic() - t_start) / 60.0
    loop = last_loop(out)
    texts = companion_texts(out)
    faults = [t for t in texts if any(w in t for w in FAULT_WORDS)]
    ok = sum(1 for m in missions if m["ok"])
    result = {
        "minutes": round(elapsed_min, 2), "missions": len(missions), "completed": ok,
        "failed": len(missions) - ok, "mission_runs": missions,
        "loop": None if loop is None else {"ticks": loop[0], "deadline_misses": loop[1],
                                           "servo_errors": loop[2], "bus_retries": loop[3]},
        "rss_mb": {name: {"start": s[0][1] if s else None, "end": s[-1][1] if s else None,
                          "max": max(v for _, v in s) if s else None,
                          "slope_mb_per_h": round(slope_mb_per_h(s), 2), "samples": len(s)}
                   for name, s in rss.items()},
        "faults_reported": faults,
    }
    (out / "soak.json").write_text(json.dumps(result, indent=2))
    print(f"\nsoak: {elapsed_min:.1f} min, missions {len(missions)}: {ok} completed, {len(missions) - ok} failed")
    for m in missions:
        if not m["ok"]:
            print(f"  mission {m['mission']} failed at '{m['failed_step']}': {m['error']}")
    if loop is not None:
        ticks, misses, errors, retries = loop
        print(f"200 Hz loop: {ticks} ticks, {misses} deadline misses ({100.0 * misses / max(ticks, 1):.2f} %, "
              f"{misses / max(elapsed_min, 1e-9):.0f} per minute); servo errors {errors}, bus retries {retries}")
    for name, r in result["rss_mb"].items():
        if r["start"] is not None:
            print(f"RSS {name}: start {r['start']:.1f} MB, end {r['end']:.1f} MB, max {r['max']:.1f} MB, "
                  f"slope {r['slope_mb_per_h']:+.1f} MB/h over {r['samples']} samples")
    print(f"faults and refusals the companion reported: {len(faults)}")
    for t in faults[:20]:
        print(f"  {t}")
    print(f"figures: {out / 'soak.json'}")
    return 0 if missions and ok == len(missions) else 1


if __name__ == "__main__":
    raise SystemExit(main())
