"""Benchmark: where the leg loop's lateness under load comes from, read from the kernel's
scheduler trace.

Runs ``bench/flood.py`` (case d, a CPU hog on every core, by default; its other options pass
through) under ``perf record`` of the scheduler's switch and wake-up events on every CPU, then
reads the trace for the time the hogs run (the processes named ``cpu-hog``) and prints, for
each thread of the leg loop's process (the threads carry their OS names: body-200Hz, servo-io,
leg-loop-rx, leg-loop-tx):

* runs per tick and CPU time per tick (ms);
* wake-up delay p50 / p99 / max: from the thread's wake-up to its running;
* preemptions per tick: how often it lost the CPU while it could still run (``R``), the wait
  until it ran again (p50 / p99 / max), how many of those waits were over 1 ms, and which
  tasks took the CPU from it.

A tick that starts late is late either because its thread woke late (the wake-up delay) or
because an earlier tick lost the CPU in the middle of its work and ran past the deadline (the
preemption waits); with the bus on an I/O thread, a tick can also wait for the interpreter lock
a preempted sibling holds. The trace tells them apart. Tracing costs CPU itself: the flood's
figures in this run are a little worse than without it.

Needs ``perf`` (Debian's linux-perf) and the right to trace the scheduler (root, or
``kernel.perf_event_paranoid`` at -1).

Usage::

    python bench/loop_sched.py [--keep DIR] [flood.py options, e.g. --servo-io thread --loop-slice-us 300]
"""

from __future__ import annotations

import argparse
import collections
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RATE_HZ = 200.0
EVENTS = ("sched:sched_switch", "sched:sched_wakeup", "sched:sched_waking")
LOOP_THREADS = ("body-200Hz", "servo-io", "leg-loop-rx", "leg-loop-tx", "leg-loop")

# perf sched timehist --state: time [cpu] name[tid/pid] wait sch-delay run state
_TIMEHIST = re.compile(r"^\s*([\d.]+)\s+\[(\d+)\]\s+(.+?)\[(\d+)(?:/(\d+))?\]\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s+(\S+)\s*$")
# perf script, a sched_switch: ... prev_pid=N ... prev_state=S ==> next_comm=NAME next_pid=N
_SWITCH = re.compile(r"\s([\d.]+): sched:sched_switch: .*prev_pid=(\d+) .*prev_state=(\S+) ==> next_comm=(.+?) next_pid=(\d+)")


def _pct(values: list[float]) -> str:
    if not values:
        return "   -   /    -   /    -  "
    a = np.asarray(values)
    return f"{np.percentile(a, 50):6.3f} / {np.percentile(a, 99):6.3f} / {a.max():6.3f}"


def parse_timehist(text: str) -> list[tuple]:
    """(time, cpu, name, tid, pid, wait_ms, sch_delay_ms, run_ms, state) per switch-out."""
    rows = []
    for line in text.splitlines():
        m = _TIMEHIST.match(line)
        if m:
            t, cpu, name, tid, pid, wait, delay, run, state = m.groups()
            rows.append((float(t), int(cpu), name, int(tid), int(pid or tid), float(wait), float(delay),
                         float(run), state))
    return rows


def hog_window(rows: list[tuple]) -> tuple[float, float] | None:
    times = [r[0] for r in rows if r[2] == "cpu-hog"]
    return (min(times), max(times)) if times else None


def analyse(rows: list[tuple], switches: list[tuple], window: tuple[float, float]) -> dict:
    """Per thread of the leg loop's process, in ``window``: see the module doc."""
    t0, t1 = window
    inside = [r for r in rows if t0 <= r[0] <= t1]
    ticks = max(1.0, (t1 - t0) * RATE_HZ)
    loops = collections.Counter(r[4] for r in inside if r[2] == "body-200Hz")
    if not loops:
        return {"ticks": ticks, "threads": {}}
    pid = loops.most_common(1)[0][0]
    out: dict = {"ticks": ticks, "pid": pid, "threads": {}}
    by_tid: dict[int, list[tuple]] = collections.defaultdict(list)
    for r in inside:
        if r[4] == pid:
            by_tid[r[3]].append(r)
    took = {(prev_pid, round(t, 6)): next_comm.strip() for t, prev_pid, state, next_comm, _ in switches
            if t0 <= t <= t1 and prev_pid in by_tid and state.startswith("R")}
    for tid, rs in by_tid.items():
        name = rs[0][2]
        woke = [rs[i + 1][6] for i in range(len(rs) - 1) if rs[i][8].startswith(("S", "D"))]
        preempted = [i for i in range(len(rs) - 1) if rs[i][8].startswith("R")]
        after_r = [rs[i + 1][5] for i in preempted]
        taken, taken_long = collections.Counter(), collections.Counter()
        for i in preempted:
            who = took.get((tid, round(rs[i][0], 6)), "?")
            taken[who] += 1
            if rs[i + 1][5] > 1.0:
                taken_long[who] += 1
        out["threads"][f"{name}[{tid}]"] = {
            "runs_per_tick": len(rs) / ticks,
            "cpu_ms_per_tick": sum(r[7] for r in rs) / ticks,
            "wake_delay_ms": woke,
            "preemptions_per_tick": len(after_r) / ticks,
            "preempted_wait_ms": after_r,
            "preempted_over_1ms": sum(1 for w in after_r if w > 1.0),
            "taken_by": taken,
            "taken_long_by": taken_long,
        }
    return out


def report(result: dict, seconds: float) -> str:
    lines = [f"leg loop process {result.get('pid')}: {seconds:.1f} s under the hog ({result['ticks']:.0f} ticks)",
             f"  {'thread':<24} {'runs/tick':>9} {'CPU ms/tick':>11}  {'wake-up delay ms p50/p99/max':>28}  "
             f"{'preempted/tick':>14}  {'wait after preemption ms p50/p99/max':>36}  {'>1 ms':>6}  the CPU taken by"]
    order = {n: i for i, n in enumerate(LOOP_THREADS)}
    for name, th in sorted(result["threads"].items(), key=lambda kv: order.get(kv[0].split("[")[0], 99)):
        def who(counts: collections.Counter) -> str:
            total = sum(counts.values()) or 1
            return ", ".join(f"{k} {100 * v / total:.0f}%" for k, v in counts.most_common(3)) or "-"
        lines.append(f"  {name:<24} {th['runs_per_tick']:9.2f} {th['cpu_ms_per_tick']:11.3f}  "
                     f"{_pct(th['wake_delay_ms']):>28}  {th['preemptions_per_tick']:14.2f}  "
                     f"{_pct(th['preempted_wait_ms']):>36}  {th['preempted_over_1ms']:6d}  {who(th['taken_by'])}"
                     f"; over 1 ms: {who(th['taken_long_by'])}")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog="Other options go to bench/flood.py.")
    ap.add_argument("--keep", metavar="DIR", default=None, help="keep the trace (perf.data) in DIR")
    args, flood_args = ap.parse_known_args()
    if shutil.which("perf") is None:
        print("loop_sched: needs perf (Debian: apt install linux-perf)", file=sys.stderr)
        return 2
    if "--cases" not in flood_args:
        flood_args = ["--cases", "d", *flood_args]
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="loop-sched-"))
    work.mkdir(parents=True, exist_ok=True)
    data = work / "perf.data"
    cmd = ["perf", "record", "-q", "-a", "-o", str(data)]
    for e in EVENTS:
        cmd += ["-e", e]
    cmd += ["--", sys.executable, str(HERE / "flood.py"), *flood_args]
    print("loop_sched: " + " ".join(cmd[cmd.index("--") + 1:]) + " under perf record (scheduler events)", flush=True)
    flood = subprocess.run(cmd, text=True, capture_output=True)
    print(flood.stdout.rstrip())
    if flood.returncode != 0:
        print(flood.stderr[-2000:], file=sys.stderr)
        return 1
    print("loop_sched: reading the trace", flush=True)
    hist = subprocess.run(["perf", "sched", "timehist", "-i", str(data), "--state"], text=True,
                          capture_output=True).stdout
    script = subprocess.run(["perf", "script", "-i", str(data)], text=True, capture_output=True).stdout
    rows = parse_timehist(hist)
    switches = [(float(m.group(1)), int(m.group(2)), m.group(3), m.group(4), int(m.group(5)))
                for m in map(_SWITCH.search, script.splitlines()) if m]
    window = hog_window(rows)
    if window is None:
        print("loop_sched: no cpu-hog process in the trace (run case d)", file=sys.stderr)
        return 1
    print(report(analyse(rows, switches, window), window[1] - window[0]))
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
