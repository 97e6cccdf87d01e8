"""Benchmark: what a pty costs a 200 Hz loop on a busy computer, without the rest of the stack.

The simulated servos answer on a pty. This bench separates the kernel's part from the
companion's: the leg loop's own ``FixedRateLoop`` at 200 Hz, ticking nothing but
``--work-us`` of arithmetic, run in turn

* ``alone``: nothing but the loop;
* ``pty``: each tick also writes a 20-byte request to a raw pty and waits for an 80-byte reply
  from a child process that echoes every request four times (standing in for the servos, with
  no physics and no interpreter lock to share);
* ``pty-thread``: the same round trip, done by an I/O thread that each tick wakes: the tick
  itself makes no system call on the pty;

each without and with a CPU hog (a busy process on every core, ``--hog``), and with the
loop's (and the echo's) EEVDF time slice of ``--slice-us`` (Linux 6.12+, at normal priority;
:func:`foundation.rt.set_slice`). Printed per case: the tick's start lateness p50 / p99 / max,
ticks more than 1 ms late, the pty write's p99 / max and the request-to-reply round trip's
p99 / max, and the loop's involuntary context switches.

    .venv/bin/python bench/pty_latency.py [--ticks 2000] [--work-us 300] [--slice-us 300] [--no-hog]

Nothing is asserted. On a USB-serial adapter (the robot's bus) the transmit path does not go
through the tty layer's flip-buffer worker that a pty write wakes; its receive path does.
"""

from __future__ import annotations

import argparse
import os
import resource
import select
import sys
import threading
import time
import tty
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from companion.leg_loop.rate_loop import FixedRateLoop, LoopStats  # noqa: E402
from foundation import rt  # noqa: E402
from mav_sim_stub.disturbances import CpuHogs  # noqa: E402

PERIOD_S = 0.005
REQUEST = b"\xff\xff\xfd\x00" + bytes(16)       # 20 bytes, a sync read's size
REPLY_FACTOR = 4


def _echo(fd: int, slice_us: float | None) -> None:
    if slice_us:
        rt.set_slice(slice_us, "the echo")
    while True:
        data = os.read(fd, 256)
        if not data:
            return
        os.write(fd, data * REPLY_FACTOR)


def _spin(seconds_of_work: float) -> None:
    end = time.perf_counter() + seconds_of_work
    x = 0
    while time.perf_counter() < end:
        x += 1


def run_case(use_pty: bool, ticks: int, work_s: float, slice_us: float | None, io_thread: bool = False) -> dict:
    master = slave = pid = None
    if use_pty:
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        pid = os.fork()
        if pid == 0:                      # the child: the servos' stand-in
            os.close(slave)
            try:
                _echo(master, slice_us)
            finally:
                os._exit(0)
        os.close(master)
    stats, writes, trips = LoopStats(), [], []

    def round_trip() -> None:
        t0 = time.monotonic()
        os.write(slave, REQUEST)
        writes.append(time.monotonic() - t0)
        want, got = len(REQUEST) * REPLY_FACTOR, 0
        while got < want:
            ready, _, _ = select.select([slave], [], [], 0.05)
            if not ready:
                break                 # counted as a 50 ms round trip
            got += len(os.read(slave, 4096))
        trips.append(time.monotonic() - t0)

    go, io = threading.Event(), None
    if use_pty and io_thread:
        def io_loop() -> None:
            while go.wait() and not stop_io.is_set():
                go.clear()
                round_trip()
        stop_io = threading.Event()
        io = threading.Thread(target=io_loop, daemon=True)
        io.start()

    def tick() -> None:
        stats.ticks += 1
        _spin(work_s)
        if use_pty:
            if io is not None:
                go.set()              # the I/O thread writes and waits; the tick does not
            else:
                round_trip()
        if stats.ticks >= ticks:
            loop.stop()

    def failed(text: str) -> None:
        raise RuntimeError(text)

    loop = FixedRateLoop(tick, PERIOD_S, stats, clock=time.monotonic, sleep=time.sleep, on_error=failed)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_nivcsw
    try:
        loop.run()
    finally:
        if io is not None:
            stop_io.set()
            go.set()
            io.join(1.0)
        if pid:
            os.kill(pid, 9)
            os.waitpid(pid, 0)
        if slave is not None:
            os.close(slave)
    ms = np.array(stats.lateness_s) * 1e3
    row = {"late": (np.percentile(ms, 50), np.percentile(ms, 99), ms.max()), "over_1ms": int((ms > 1.0).sum()),
           "invol": resource.getrusage(resource.RUSAGE_SELF).ru_nivcsw - before}
    if use_pty:
        w, r = np.array(writes) * 1e3, np.array(trips) * 1e3
        row["write"] = (np.percentile(w, 99), w.max())
        row["trip"] = (np.percentile(r, 99), r.max())
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=2000, help="ticks per case (default 2000: 10 s)")
    ap.add_argument("--work-us", type=float, default=300.0, help="arithmetic per tick, us (default 300)")
    ap.add_argument("--slice-us", type=float, default=300.0,
                    help="the loop's and the echo's EEVDF slice, us; 0: the kernel's (default 300)")
    ap.add_argument("--no-hog", action="store_true", help="skip the cases with a busy process on every core")
    args = ap.parse_args()
    slice_us = args.slice_us or None
    if slice_us:
        rt.set_slice(slice_us, "the bench loop")
    print(f"200 Hz loop, {args.work_us:g} us of work per tick, {args.ticks} ticks per case, "
          f"slice {f'{slice_us:g} us' if slice_us else 'the kernel default'}, {os.cpu_count()} CPUs", flush=True)
    print(f"{'case':<17} {'lateness p50/p99/max ms':>24} {'>1 ms':>6} {'write p99/max ms':>17} "
          f"{'round trip p99/max ms':>22} {'invol. switches':>16}")
    for hog in ((False,) if args.no_hog else (False, True)):
        with CpuHogs(None if hog else 0):
            if hog:
                time.sleep(0.5)
            for use_pty, io_thread in ((False, False), (True, False), (True, True)):
                row = run_case(use_pty, args.ticks, args.work_us * 1e-6, slice_us, io_thread)
                name = ("pty-thread" if io_thread else "pty" if use_pty else "alone") + (" + hog" if hog else "")
                lat = "{:.2f} / {:.2f} / {:.2f}".format(*row["late"])
                wr = "{:.2f} / {:.2f}".format(*row["write"]) if "write" in row else "-"
                tr = "{:.2f} / {:.2f}".format(*row["trip"]) if "trip" in row else "-"
                print(f"{name:<17} {lat:>24} {row['over_1ms']:>6} {wr:>17} {tr:>22} {row['invol']:>16}", flush=True)


if __name__ == "__main__":
    main()
