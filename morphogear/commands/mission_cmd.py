"""``morphogear mission run FILE``: run a declarative mission (TOML) through MAVSDK.

Progress goes to stdout, then a summary table; with ``--json`` the progress goes to stderr and
stdout holds one JSON document: the file, whether every step passed, each step's kind,
arguments, result, time and error, and where the vehicle ended (:func:`report_json`).
"""

from __future__ import annotations

import sys

from morphogear.commands.common import add_json_option, note, print_json

DEFAULT_CONNECTION = "udpin://0.0.0.0:14540"


def register(sub) -> None:
    p = sub.add_parser("mission", help="run a declarative mission file",
                       description="Missions for people who do not write Python: a TOML file of steps "
                       "(fly, land, walk, grasp ...), run through MAVSDK and the companion.")
    msub = p.add_subparsers(dest="mission_command", metavar="ACTION", required=True)
    run = msub.add_parser("run", help="run a mission file",
                          description="Run FILE's steps in order, with progress, then print a summary; exit 0 "
                          "when every step passed, 1 when one failed (the run stops there). Step kinds: "
                          "wait_healthy, arm, disarm, takeoff (altitude_m), fly (north_m, east_m), land, rtl, "
                          "walk (distance_m, direction_deg, gait, speed_fraction), walk_path (waypoints, gait, "
                          "speed_fraction, accept_m), turn (yaw_deg), limb (leg, x_m, y_m, z_m), limb_return "
                          "(leg), grasp (leg), release (leg), prepare_takeoff, sleep (seconds). Example: "
                          "land_and_walk.toml ('morphogear examples' prints its path).")
    run.add_argument("file", help="mission TOML file")
    run.add_argument("--connection", default=DEFAULT_CONNECTION,
                     help=f"where the companion's scripts endpoint sends, in either address form "
                          f"(udpin:0.0.0.0:14540 or MAVSDK's udpin://0.0.0.0:14540; tcp:H:P or tcpout://H:P; "
                          f"serial:/dev/ttyUSB0:57600) (default {DEFAULT_CONNECTION})")
    run.add_argument("--check", action="store_true",
                     help="only validate the file (no connection); exit 2 with the line and key of a bad step")
    add_json_option(run, "the steps and their results")
    run.set_defaults(func=run_cmd)


def print_summary(report, file=None) -> None:
    """The table of steps, results and times, and where the vehicle ended (``file``: stdout)."""
    out = file or sys.stdout
    print("\nstep                                          result   time", file=out)
    for r in report.results:
        print(f"  {r.step.describe()[:44]:44} {'ok' if r.ok else 'FAILED':7} {r.seconds:6.1f} s"
              + ("" if r.ok else f"  {r.error}"), file=out)
    if report.final_ned_m is not None:
        n, e, d = report.final_ned_m
        print(f"ended at N {n:.2f} m, E {e:.2f} m, D {d:.2f} m; armed: {report.final_armed}", file=out)


def _plain(value):
    """A step argument as JSON: tuples to lists, floats that are not finite to None."""
    import math

    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def steps_json(steps) -> list[dict]:
    return [{"kind": s.kind, "args": {k: _plain(v) for k, v in s.args.items()}} for s in steps]


def report_json(path: str, steps, report) -> dict:
    """The machine-readable result of a run: ``ok``, ``steps`` (every step of the file, with
    ``result`` "ok", "failed" or "not run", ``seconds`` and ``error``), the final NED position
    in metres and whether the vehicle ended armed."""
    rows = steps_json(steps)
    for row, r in zip(rows, report.results, strict=False):
        row.update(result="ok" if r.ok else "failed", seconds=round(r.seconds, 3), error=r.error or None)
    for row in rows[len(report.results):]:
        row.update(result="not run", seconds=None, error=None)
    final = None
    if report.final_ned_m is not None:
        final = dict(zip(("north_m", "east_m", "down_m"), (round(float(v), 4) for v in report.final_ned_m),
                         strict=True))
    return {"file": path, "ok": report.ok, "steps": rows, "final_ned_m": final, "final_armed": report.final_armed}


def run_cmd(args) -> int:
    import asyncio

    from morphogear.mission import load_mission, run_mission

    steps = load_mission(args.file)
    if args.check:
        if args.json:
            print_json({"file": args.file, "ok": True, "steps": steps_json(steps)})
        else:
            print(f"{args.file}: {len(steps)} steps ok")
        return 0
    note(args, f"{args.file}: {len(steps)} steps ok")
    log = (lambda *a, **k: print(*a, **{**k, "file": sys.stderr})) if args.json else print
    from foundation.addresses import mavsdk_url

    report = asyncio.run(run_mission(steps, mavsdk_url(args.connection), log=log))
    if args.json:
        print_json(report_json(args.file, steps, report))
    else:
        print_summary(report)
    return 0 if report.ok else 1
