"""Benchmark: one control tick of the gait engine (gait phase + feet + IK for 4 legs).

Prints the mean, median, p99 and max per gait against the 5 ms control period, for a plain
walk (its cycle solved ahead when the command was prepared) and for walks whose cycles are
re-planned online: a correction every cycle (``correct``; solved a few ticks ahead at a time,
so the mean, not the median, is its cost) and a body trim held within cycles (``trim``).
Target: mean under 50 us (1% of the tick). Run: ``python bench/gait_tick.py [--ticks N]``.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

from foundation.params import load_gait, load_robot
from modes.walk.engine import GaitEngine, WalkCommand


def _measure(eng: GaitEngine, ticks: int, steer=None) -> list[float]:
    samples = []
    clock = time.perf_counter_ns
    for _ in range(ticks):
        if steer is not None:
            steer(eng)
        t0 = clock()
        eng.tick()
        samples.append((clock() - t0) / 1000.0)
    samples.sort()
    return samples


def _correct_each_cycle(eng: GaitEngine) -> None:
    o = eng.status
    if o.state == "walking" and o.phase == 0.0:
        eng.correct(0.5 * eng.max_lateral_m * (-1) ** o.cycle, 0.0)


def _trim(eng: GaitEngine) -> None:
    if eng.status.state == "walking" and eng.trim_status.available and eng.trim_status.target_lateral_m == 0.0:
        eng.trim(0.5 * eng.trim_status.max_lateral_m)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=20000, help="ticks measured per row (default 20000)")
    args = ap.parse_args()
    robot, gait = load_robot(), load_gait()
    period_us = 1e6 / gait.common.control_rate_hz
    print(f"control period {period_us:.0f} us ({gait.common.control_rate_hz:.0f} Hz)")
    print(f"{'gait':8} {'walk':10} {'mean us':>8} {'median us':>10} {'p99 us':>8} {'max us':>8} {'mean/period':>12}")
    rows = [(g, "plain", None) for g in ("trot", "canter", "gallop")]
    rows += [("trot", "corrected", _correct_each_cycle), ("trot", "trimmed", _trim)]
    for name, kind, steer in rows:
        eng = GaitEngine(robot, gait)
        eng.command(WalkCommand(name, math.radians(20), 1000.0))
        while eng.tick().state != "walking":
            pass
        samples = _measure(eng, args.ticks, steer)
        mean, med = statistics.fmean(samples), statistics.median(samples)
        p99 = samples[int(0.99 * len(samples))]
        print(f"{name:8} {kind:10} {mean:8.1f} {med:10.1f} {p99:8.1f} {samples[-1]:8.1f} {mean / period_us:11.2%}")


if __name__ == "__main__":
    main()
