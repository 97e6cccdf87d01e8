"""``morphogear mission run FILE``: run a declarative mission (TOML) through MAVSDK."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("mission", help="run a declarative mission file",
                       description="Missions for people who do not write Python: a TOML file of steps "
                       "(fly, land, walk, grasp ...), run through MAVSDK and the companion.")
    msub = p.add_subparsers(dest="mission_command", metavar="ACTION", required=True)
    run = msub.add_parser("run", help="run a mission file",
                          description="Run FILE's steps in order, with progress, then print a summary. "
                          "Step kinds: wait_healthy, arm, disarm, takeoff (altitude_m), fly (north_m, east_m), "
                          "land, rtl, walk (distance_m, direction_deg, gait, speed_fraction), turn (yaw_deg), "
                          "limb (leg, x_m, y_m, z_m), limb_return (leg), grasp (leg), release (leg), "
                          "prepare_takeoff, sleep (seconds). Example: examples/land_and_walk.toml.")
    run.add_argument("file", help="mission TOML file")
    run.add_argument("--connection", default="udpin://0.0.0.0:14540",
                     help="MAVSDK connection (default udpin://0.0.0.0:14540, the companion's script endpoint)")
    run.add_argument("--check", action="store_true", help="only validate the file")
    run.set_defaults(func=run_cmd)


def print_summary(report) -> None:
    print("\nstep                                          result   time")
    for r in report.results:
        print(f"  {r.step.describe()[:44]:44} {'ok' if r.ok else 'FAILED':7} {r.seconds:6.1f} s"
              + ("" if r.ok else f"  {r.error}"))
    if report.final_ned_m is not None:
        n, e, d = report.final_ned_m
        print(f"ended at N {n:.2f} m, E {e:.2f} m, D {d:.2f} m; armed: {report.final_armed}")


def run_cmd(args) -> int:
    import asyncio

    from morphogear.mission import load_mission, run_mission

    steps = load_mission(args.file)
    print(f"{args.file}: {len(steps)} steps ok")
    if args.check:
        return 0
    report = asyncio.run(run_mission(steps, args.connection))
    print_summary(report)
    return 0 if report.ok else 1
