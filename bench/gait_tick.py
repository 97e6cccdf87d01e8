"""Benchmark: one control tick of the gait engine (gait phase + feet + IK for 4 legs).

Prints median and p99 per gait against the 5 ms control period. Target: median under 50 us
(1% of the tick). Run: ``python bench/gait_tick.py [--ticks N]``.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

from foundation.params import load_gait, load_robot
from modes.walk.engine import GaitEngine, WalkCommand


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=20000, help="ticks measured per gait (default 20000)")
    args = ap.parse_args()
    robot, gait = load_robot(), load_gait()
    period_us = 1e6 / gait.common.control_rate_hz
    print(f"control period {period_us:.0f} us ({gait.common.control_rate_hz:.0f} Hz)")
    print(f"{'gait':8} {'median us':>10} {'p99 us':>8} {'max us':>8} {'median/period':>14}")
    for name in ("trot", "canter", "gallop"):
        eng = GaitEngine(robot, gait)
        eng.command(WalkCommand(name, math.radians(20), 1000.0))
        while eng.tick().state != "walking":
            pass
        samples = []
        clock = time.perf_counter_ns
        for _ in range(args.ticks):
            t0 = clock()
            eng.tick()
            samples.append((clock() - t0) / 1000.0)
        samples.sort()
        med = statistics.median(samples)
        p99 = samples[int(0.99 * len(samples))]
        print(f"{name:8} {med:10.1f} {p99:8.1f} {samples[-1]:8.1f} {med / period_us:13.2%}")


if __name__ == "__main__":
    main()
