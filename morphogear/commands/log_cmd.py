"""``morphogear log``: a session's logs in the tools robotics users open.

``morphogear log export TLOG [--joints CSV] --mcap OUT`` writes the Foxglove view's channels
(:mod:`companion.foxglove_view`) from a session's tlog and, when given, the leg loop's joint CSV
into an MCAP file (:mod:`companion.foxglove_export`). Needs the ``[foxglove]`` extra.
"""

from __future__ import annotations

from pathlib import Path

from morphogear.commands.common import (
    add_json_option,
    add_params_option,
    note,
    params_dir_of,
    print_json,
)


def register(sub) -> None:
    p = sub.add_parser("log", help="convert a session's logs (tlog, joint CSV) for Foxglove",
                       description="A session's logs (the companion's --log-dir: session-*.tlog and "
                       "joints-*.csv) in the tools robotics users open.")
    logs = p.add_subparsers(dest="log_command", required=True, metavar="COMMAND")
    e = logs.add_parser("export", help="write a session's tlog (and joint CSV) as an MCAP file for Foxglove",
                        description="Write the Foxglove view's channels (/tf, /morphogear/legs, /morphogear/joints, "
                        "/morphogear/joint_goals, /morphogear/status, /morphogear/log: docs/foxglove.md) from a "
                        "session's tlog and, with --joints, the leg loop's joint CSV into a new MCAP file; "
                        "open it in Foxglove with companion/foxglove_layout.json. Needs the [foxglove] extra.")
    e.add_argument("tlog", metavar="TLOG", help="the session's tlog (logs/session-*.tlog)")
    e.add_argument("--joints", metavar="CSV", default=None,
                   help="the leg loop's joint CSV of the same session (logs/joints-*.csv): the joints and the "
                        "engine's goals at up to --rate-hz (default: the joints of the tlog's MORPHOGEAR_STATUS, 5 Hz)")
    e.add_argument("--mcap", metavar="OUT", required=True, help="the MCAP file to write (must not exist)")
    e.add_argument("--rate-hz", type=float, default=20.0, metavar="HZ",
                   help="most frames per second taken from the joint CSV (200 rows a second)")
    add_params_option(e)
    add_json_option(e, "what was written")
    e.set_defaults(func=run_export)


def run_export(args) -> int:
    from morphogear.commands.common import require_modules

    require_modules("foxglove")
    from companion.foxglove_export import export_session
    from foundation.params import load_robot

    tlog, out = Path(args.tlog), Path(args.mcap)
    joints = Path(args.joints) if args.joints else None
    if joints is None:
        twin = tlog.with_name(tlog.name.replace("session-", "joints-", 1)).with_suffix(".csv")
        if twin != tlog and twin.exists():
            note(args, f"note: {twin} is this session's joint CSV; --joints {twin} adds the 200 Hz joints")
    robot = load_robot(params_dir_of(args) / "robot.toml")
    report = export_session(tlog, out, robot, joints_csv=joints, rate_hz=args.rate_hz)
    if args.json:
        print_json({"mcap": str(out), "frames": report.frames, "status_messages": report.status_messages,
                    "texts": report.texts, "csv_rows_used": report.csv_rows_used,
                    "clock_offset_s": report.clock_offset_s})
    else:
        print(f"{out}: {report.frames} frames ({report.status_messages} MORPHOGEAR_STATUS"
              f"{f', {report.csv_rows_used} rows of {joints}' if joints else ''}), {report.texts} log lines")
    return 0
