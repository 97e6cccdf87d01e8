"""Benchmark: what the OS gives a bare 200 Hz Python loop under a CPU hog, the floor under the
leg loop's figures in ``bench/flood.py`` case d.

A loop in this process sleeps to absolute 5 ms deadlines (as ``FixedRateLoop`` does) and burns
``--work-us`` of CPU per tick, nothing else: no servo bus, no pipe, no other thread. For each
combination of work and EEVDF time slice (``foundation.rt.set_slice``; ``default`` is the
kernel's) it runs ``--seconds`` with :class:`mav_sim_stub.disturbances.CpuHogs` busy on every
core at normal priority, as case d does, and prints the start lateness (p50 / p99 / max), the
deadline misses (a tick that ends after the next deadline), and how many ticks started more than
1 ms late in each run with the median of their lateness: a tick whose wake-up did not take the
core from the busy process waits for the scheduler's next look, at the latest its next tick (4 ms
at 250 Hz). Combinations run interleaved, ``--runs`` rounds, so a drift of the machine spreads over
all of them.

``--phases`` puts the deadlines at those phases (ms) of the scheduler's tick grid instead of
wherever the run happens to start: Linux ticks at whole multiples of its tick period (``--tick-ms``,
4 ms at 250 Hz) of CLOCK_MONOTONIC, which is ``time.monotonic``, so a 5 ms loop started at phase
P wakes at P, P + 1, P + 2 and P + 3 ms after a tick, over and over.

    python bench/loop_floor.py [--work-us 0,300,700] [--slices default,100,300] [--seconds 15] [--runs 2]
        [--phases 0,0.3,0.6 [--tick-ms 4]]

If a bare loop misses the targets with the leg loop's CPU per tick, no change inside the leg
loop's process meets them at normal priority on this machine; if it meets them with less work,
the figure says how much CPU a tick may take.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import time

import numpy as np

PERIOD_S = 0.005


def _burn(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def _run(work_us: float, slice_us: float | None, seconds: float, out, phase_ms: float | None = None,
         tick_ms: float = 4.0) -> None:
    from foundation import rt
    rt.name_os_thread("floor-loop")
    if slice_us is not None:
        rt.set_slice(slice_us, "the bare loop")
    work_s = work_us * 1e-6
    lateness, misses, ticks = [], 0, 0
    absolute = rt.absolute_sleep_until

    def sleep_until(t: float) -> None:
        if absolute is not None:
            absolute(t)
        else:
            time.sleep(max(0.0, t - time.monotonic()))

    deadline = time.monotonic()
    if phase_ms is not None:        # the next tick but one, then the phase after it
        deadline = (math.floor(deadline * 1e3 / tick_ms) + 2) * tick_ms * 1e-3 + phase_ms * 1e-3
        sleep_until(deadline)
    end = deadline + seconds
    while deadline < end:
        start = time.monotonic()
        lateness.append(start - deadline)
        ticks += 1
        if work_s:
            _burn(work_s)
        deadline += PERIOD_S
        now = time.monotonic()
        if now > deadline:
            misses += 1
            if now - deadline > PERIOD_S:
                deadline = now
            continue
        sleep_until(deadline)
    late = np.array(lateness) * 1e3
    over = late[late > 1.0]
    out.send((ticks, misses, float(np.percentile(late, 50)), float(np.percentile(late, 99)), float(late.max()),
              len(over), float(np.median(over)) if len(over) else float("nan")))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--work-us", default="0,300,700", help="CPU burnt per tick, us, comma-separated (default 0,300,700)")
    ap.add_argument("--slices", default="default,100,300",
                    help="EEVDF slices, us, comma-separated; 'default' is the kernel's (default default,100,300)")
    ap.add_argument("--phases", default=None,
                    help="deadline phases after a scheduler tick, ms, comma-separated (default: wherever "
                         "each run starts)")
    ap.add_argument("--tick-ms", type=float, default=4.0,
                    help="the kernel's tick period for --phases, ms (default 4: CONFIG_HZ=250)")
    ap.add_argument("--seconds", type=float, default=15.0, help="each run's length, s (default 15)")
    ap.add_argument("--runs", type=int, default=2, help="interleaved rounds (default 2)")
    ap.add_argument("--hogs", type=int, default=None, help="busy processes (default: one per core)")
    a = ap.parse_args()
    from mav_sim_stub.disturbances import CpuHogs
    works = [float(w) for w in a.work_us.split(",")]
    slices = [None if s == "default" else float(s) for s in a.slices.split(",")]
    phases = [None] if a.phases is None else [float(p) for p in a.phases.split(",")]
    if not a.tick_ms > 0 or any(p is not None and not 0 <= p < a.tick_ms for p in phases):
        ap.error(f"--phases must lie in [0, --tick-ms) and --tick-ms be positive: {a.phases} / {a.tick_ms:g}")
    combos = [(w, s, ph) for w in works for s in slices for ph in phases]
    rows: dict[tuple, list] = {c: [] for c in combos}
    total = len(combos) * a.runs
    done = 0

    def name(w, s, ph) -> str:
        return (f"{w:>7g} us {('default' if s is None else f'{s:g} us'):>8}"
                + ("" if ph is None else f" {f'{ph:g} ms':>7}"))

    with CpuHogs(a.hogs):
        time.sleep(1.0)
        for _ in range(a.runs):
            for w, s, ph in combos:
                mine, theirs = multiprocessing.Pipe()
                p = multiprocessing.Process(target=_run, args=(w, s, a.seconds, theirs, ph, a.tick_ms))
                p.start()
                rows[(w, s, ph)].append(mine.recv())
                p.join()
                done += 1
                print(f"  [{done}/{total}] work {w:g} us, slice {s or 'default'}"
                      f"{'' if ph is None else f', phase {ph:g} ms'}: p99 {rows[(w, s, ph)][-1][3]:.2f} ms", flush=True)
    print(f"\nbare 200 Hz loop under {a.hogs or 'one per core'} CPU hog(s), {a.seconds:g} s per run, {a.runs} runs each"
          + ("" if a.phases is None else f"; deadline phases after a {a.tick_ms:g} ms scheduler tick"))
    head = f"{'work/tick':>10} {'slice':>8}" + ("" if a.phases is None else f" {'phase':>7}")
    print(f"{head} | {'lateness p50':>12} {'p99 (each run)':>22} {'max':>7} | {'misses (each run)':>22}")
    for c in combos:
        rs = rows[c]
        p99 = ", ".join(f"{r[3]:.2f}" for r in rs)
        miss = ", ".join(f"{100 * r[1] / r[0]:.2f}" for r in rs)
        print(f"{name(*c)} | {np.median([r[2] for r in rs]):>9.3f} ms "
              f"{p99:>19} ms {max(r[4] for r in rs):>5.2f} ms | {miss:>20} %")
    print("\nticks that started over 1 ms late, each run (the median of their lateness, ms):")
    for c in combos:
        late = ", ".join(f"{r[5]} ({r[6]:.1f})" if r[5] else "0" for r in rows[c])
        print(f"{name(*c)} | {late}")


if __name__ == "__main__":
    main()
