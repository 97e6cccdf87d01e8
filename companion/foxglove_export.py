"""A session's logs as an MCAP recording of the Foxglove view (``morphogear log export``).

The session's tlog (:mod:`companion.tlog`: every frame that passed the router) gives the
companion's MORPHOGEAR_STATUS messages, the FC's ATTITUDE, LOCAL_POSITION_NED and battery, and
every STATUSTEXT; the leg loop's joint CSV (:mod:`companion.leg_loop.joint_log`, one row per
200 Hz tick), when given, gives the measured joints and the engine's goals at up to ``rate_hz``.
The output has the channels of :mod:`companion.foxglove_view`, each message at the wall-clock
time the tlog recorded.

The CSV's times are the companion's monotonic clock, the tlog's are wall clock: every
MORPHOGEAR_STATUS (and NAMED_VALUE_FLOAT) of 1/191 carries that monotonic clock in
``time_boot_ms`` (milliseconds, 32 bits), so the median of (tlog time - boot time) over them ties
the two clocks together.
"""

from __future__ import annotations

import bisect
import csv
import math
import statistics
from dataclasses import dataclass, replace
from pathlib import Path

import foxglove

from companion.foxglove_view import ViewChannels, ViewError, ViewFrame, open_sinks
from companion.tlog import read_tlog
from foundation import dialect
from foundation import protocol as P
from foundation.params import LEG_JOINTS, RobotParams

_WRAP_MS = 1 << 32
_EDGE_NS = 1_000_000         # 1 ms: how early a CSV row may be and still count as on its frame's time


@dataclass(frozen=True)
class ExportReport:
    """What went into the recording."""

    frames: int                 # view frames (one per status message, or per CSV row kept)
    status_messages: int
    texts: int
    csv_rows_used: int
    clock_offset_s: float | None   # wall - monotonic, from the companion's time_boot_ms (None: no such message)


def _text(msg) -> str:
    t = msg.text
    return (t if isinstance(t, str) else bytes(t).decode("utf-8", errors="replace")).rstrip("\0")


def export_session(tlog: Path, out: Path, robot: RobotParams, *, joints_csv: Path | None = None,
                   rate_hz: float = 20.0, companion: tuple[int, int] = (P.COMPANION_SYSID, P.COMPANION_COMPID),
                   fc: tuple[int, int] = (1, 1)) -> ExportReport:
    """Write the Foxglove view of a session (``tlog`` and optionally ``joints_csv``) into ``out``.

    Raises:
        ViewError: ``out`` exists or cannot be written; a joint CSV whose times cannot be placed
            (the tlog has no message carrying the companion's clock) or whose columns are not the
            leg loop's; a truncated or corrupt tlog. ValueError: a rate out of range.
        DialectError: the dialect could not be generated.
    """
    if not (0 < rate_hz <= 1000 and math.isfinite(rate_hz)):
        raise ValueError(f"rate {rate_hz!r} Hz must be in (0, 1000]")
    mod = dialect.module()
    statuses: list[ViewFrame] = []
    texts: list[tuple[int, str, int, str]] = []
    offsets: list[float] = []
    att = ned = None
    battery = None
    assemblers = {"companion": P.StatusTextAssembler(), "fc": P.StatusTextAssembler()}
    try:
        records = list(read_tlog(tlog, dialect=mod))
    except ValueError as exc:
        raise ViewError(f"not a whole tlog: {exc}") from exc
    except OSError as exc:
        raise ViewError(f"{tlog}: cannot read it: {exc}") from exc
    for t_s, msg in records:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        kind = msg.get_type()
        t_ns = int(round(t_s * 1e9))
        if src == fc:
            if kind == "ATTITUDE":
                att = (float(msg.roll), float(msg.pitch), float(msg.yaw))
            elif kind == "LOCAL_POSITION_NED":
                ned = (float(msg.x), float(msg.y), float(msg.z))
            elif kind == "BATTERY_STATUS" and msg.id == 0 and msg.battery_remaining >= 0:
                battery = float(msg.battery_remaining)
        if kind == "STATUSTEXT" and src in (fc, companion):
            who = "fc" if src == fc else "companion"
            text = assemblers[who].add(_text(msg), int(getattr(msg, "id", 0)))
            if text is not None:
                texts.append((t_ns, text, int(msg.severity), who))
        if src != companion:
            continue
        if kind in ("MORPHOGEAR_STATUS", "NAMED_VALUE_FLOAT"):
            offsets.append(t_s - int(msg.time_boot_ms) / 1000.0)
        if kind == "MORPHOGEAR_STATUS":
            statuses.append(ViewFrame(time_ns=t_ns, status=P.CompanionStatus.from_fields(msg.to_dict()),
                                      body_ned_m=ned, attitude_rad=att, battery_pct=battery))
    offset = _offset(offsets)
    frames = statuses
    rows_used = 0
    if joints_csv is not None:
        if offset is None:
            raise ViewError(f"{joints_csv}: its times cannot be placed on the tlog's: {tlog} has no "
                            "MORPHOGEAR_STATUS or NAMED_VALUE_FLOAT of the companion (their time_boot_ms is its clock)")
        frames = _csv_frames(Path(joints_csv), robot, statuses, offset, rate_hz)
        rows_used = len(frames)
    context = foxglove.Context()
    channels = ViewChannels(context, robot)
    _, writer = open_sinks(context, mcap_path=Path(out))
    try:
        events = [(f.time_ns, 0, f) for f in frames] + [(t[0], 1, t) for t in texts]
        for _t, kind, item in sorted(events, key=lambda e: (e[0], e[1])):
            if kind == 0:
                channels.publish(item)
            else:
                channels.text(item[0], item[1], item[2], item[3])
    finally:
        writer.close()
    return ExportReport(frames=len(frames), status_messages=len(statuses), texts=len(texts),
                        csv_rows_used=rows_used, clock_offset_s=offset)


def _offset(offsets: list[float]) -> float | None:
    """wall - monotonic (s) from (tlog time - time_boot_ms) samples; the 32-bit millisecond count
    wraps every 49.7 days, so the samples are brought next to their median before averaging."""
    if not offsets:
        return None
    mid = statistics.median(offsets)
    wrap = _WRAP_MS / 1000.0
    return statistics.median(o + wrap * round((mid - o) / wrap) for o in offsets)


def _csv_frames(path: Path, robot: RobotParams, statuses: list[ViewFrame], offset_s: float,
                rate_hz: float) -> list[ViewFrame]:
    legs = robot.leg_names
    joint_cols = [f"{leg}_{j}_rad" for leg in legs for j in LEG_JOINTS]
    grip_cols = [f"{leg}_gripper_rad" for leg in legs]
    goal_cols = [f"{leg}_{j}_goal_rad" for leg in legs for j in LEG_JOINTS]
    times = [f.time_ns for f in statuses]
    period_ns = int(1e9 / rate_hz)
    out: list[ViewFrame] = []
    due = None          # the next frame's time on a grid of the period: the rate kept on average
    try:
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            missing = [c for c in ("time_s", *joint_cols, *grip_cols) if c not in (reader.fieldnames or ())]
            if missing:
                raise ViewError(f"{path}: not the leg loop's joint CSV (no column {missing[0]})")
            for row in reader:
                t_ns = int(round((float(row["time_s"]) + offset_s) * 1e9))
                # (the CSV's and the tlog's microseconds round a row on the period's edge either
                # way: one that is early by less than the tolerance is on time)
                if due is not None and t_ns < due - _EDGE_NS:
                    continue
                i = bisect.bisect_right(times, t_ns + _EDGE_NS) - 1
                if i < 0:
                    continue                 # before the first status: nothing to say about the rest
                due = t_ns + period_ns if due is None or t_ns >= due + period_ns else due + period_ns
                q = [float(row[c]) for c in joint_cols]
                goals = [float(row[c]) for c in goal_cols] if all(row.get(c) for c in goal_cols) else None
                base = statuses[i]
                st = replace(base.status, joints_rad=tuple(tuple(q[3 * k:3 * k + 3]) for k in range(4)),
                             grippers_rad=tuple(float(row[c]) for c in grip_cols))
                out.append(replace(base, time_ns=t_ns, status=st,
                                   goals_rad=None if goals is None else tuple(tuple(goals[3 * k:3 * k + 3]) for k in range(4))))
    except OSError as exc:
        raise ViewError(f"{path}: cannot read it: {exc}") from exc
    except ValueError as exc:
        raise ViewError(f"{path}: a row that is not numbers: {exc}") from exc
    return out
