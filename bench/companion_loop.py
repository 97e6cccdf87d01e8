"""Benchmark: the companion's 200 Hz control loop on the full path.

``morphogear sim`` runs as its own process (FC stub on MuJoCo, the 16 servos on a pty with
wire-time emulation at the params' 1 Mbps); the companion runs in this process (FC link over
TCP, router, component) with its leg loop (body: gait engine + the real Dynamixel driver) in a
process of its own (``--leg-loop process``, the default) or a thread of this one (``thread``),
and a MAVLink client asks it, over the script endpoint, to trot for ``--seconds``. Prints the
loop's achieved rate, the lateness of each tick's start against its deadline (p99 / max over the
last 2,000 ticks, i.e. jitter), how long a tick takes, deadline misses, lost servo replies, and
the load average, as the leg loop reports them; with the leg loop in its own process, that
process's CPU time per tick, by thread (Linux).

    python bench/companion_loop.py [--seconds 20] [--leg-loop thread] [--rt-priority 50 --servo-rt-priority 60] [--hogs 2]

For routing throughput and latency against MAVProxy see ``bench/router_throughput.py``.
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import tempfile
import time
from pathlib import Path

from pymavlink import mavutil

from companion.app import CompanionApp, CompanionConfig
from companion.servo.driver import FAST_SYNC_READ_CHOICES
from foundation.protocol import CMD_WALK
from mav_sim_stub.disturbances import CpuHogs
from morphogear.commands.demo_cmd import free_port, stop_all, wait_line


def thread_cpu_s(pid: int) -> dict[str, float]:
    """CPU seconds so far of each thread of process ``pid``, by thread name (Linux: the first
    field of ``/proc/PID/task/TID/schedstat``, in ns); {} where there is no such file."""
    out: dict[str, float] = {}
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tasks:
        try:
            with open(f"/proc/{pid}/task/{tid}/comm") as f:
                name = f.read().strip()
            with open(f"/proc/{pid}/task/{tid}/schedstat") as f:
                ns = int(f.read().split()[0])
        except (OSError, ValueError, IndexError):
            continue
        out[name] = out.get(name, 0.0) + ns * 1e-9
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="walking time measured (default 20)")
    ap.add_argument("--feedback-every", type=int, default=None,
                    help="read positions every N ticks (default: the companion's, CompanionConfig.feedback_every)")
    ap.add_argument("--leg-loop", choices=("process", "thread"), default="process",
                    help="the leg loop in a process of its own (default) or a thread of the companion's")
    ap.add_argument("--blocking-reads", action="store_true",
                    help="read positions inside the tick, waiting for the replies (the companion's --blocking-reads); "
                         "default: split reads, requested at a tick's end and taken at the next tick's start")
    ap.add_argument("--spin-us", type=float, default=None, metavar="US",
                    help="wake this many microseconds before each deadline and spin to it (default: the companion's)")
    ap.add_argument("--rt-priority", type=int, default=None, metavar="N",
                    help="run the loop thread under SCHED_FIFO priority N, as `morphogear companion --rt-priority` (needs root/CAP_SYS_NICE)")
    ap.add_argument("--servo-rt-priority", type=int, default=None, metavar="N",
                    help="serve the emulated bus from a SCHED_FIFO thread, as `morphogear sim --servo-rt-priority` "
                         "(the emulator stands in for the servos' own chips; needs root/CAP_SYS_NICE)")
    ap.add_argument("--adapter-latency-ms", type=float, default=None, metavar="MS",
                    help="the sim's emulated servos behind a USB adapter with this latency timer, as "
                         "`morphogear sim --servo-adapter-latency-ms` (default: none; with --bus sim only)")
    ap.add_argument("--servo-fast-read", choices=FAST_SYNC_READ_CHOICES, default="auto",
                    help="the companion's group reads (`morphogear companion --servo-fast-read`; default auto: "
                         "Fast Sync Read where the servos have it)")
    ap.add_argument("--bus", choices=("sim", "standalone"), default="sim",
                    help="sim: the servos on `morphogear sim`'s pty, coupled to the MuJoCo world (default); "
                         "standalone: `morphogear servos emulate` in its own process (same wire time at the params' "
                         "bit rate, no physics) and the sim without servos: the emulator then shares no interpreter "
                         "with the physics, as real servos share nothing with the flight controller")
    ap.add_argument("--hogs", type=int, default=0, metavar="N",
                    help="also run N busy-loop processes at normal priority, to see the loop under CPU contention (default 0)")
    args = ap.parse_args()
    import subprocess
    import sys

    out = Path(tempfile.mkdtemp(prefix="companion_loop-"))
    fc_port, udp_port = free_port(), free_port(socket.SOCK_DGRAM)
    sim_log = out / "sim.log"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if args.bus == "sim":
        rt = ["--servo-rt-priority", str(args.servo_rt_priority)] if args.servo_rt_priority else []
        if args.adapter_latency_ms is not None:
            rt += ["--servo-adapter-latency-ms", f"{args.adapter_latency_ms:g}"]
        extra, bus = rt, None
    else:
        extra = ["--no-servos"]
        bus_log = out / "bus.log"
        prefix = ["chrt", "-f", str(args.servo_rt_priority)] if args.servo_rt_priority else []
        bus = subprocess.Popen([*prefix, sys.executable, "-m", "morphogear.cli", "servos", "emulate"],
                               stdout=bus_log.open("w"), stderr=subprocess.STDOUT, env=env)
    sim = subprocess.Popen([sys.executable, "-m", "morphogear.cli", "sim", "--master", f"tcp:127.0.0.1:{fc_port}", *extra],
                           stdout=sim_log.open("w"), stderr=subprocess.STDOUT, env=env)
    hogs = CpuHogs(args.hogs).start()
    try:
        if bus is None:
            pty = wait_line(sim, sim_log, r"servo bus: (\S+)", 60.0).group(1)
        else:
            pty = wait_line(bus, bus_log, r"^(/dev/\S+)", 60.0).group(1)
            wait_line(sim, sim_log, r"ready", 60.0)
        cfg = CompanionConfig(fc=f"tcp:127.0.0.1:{fc_port}", servos=pty, scripts=f"udpout:127.0.0.1:{udp_port}",
                              gcs=None, log_dir=None, servo_latency_ms=4.0, rt_priority=args.rt_priority,
                              split_reads=not args.blocking_reads, leg_loop=args.leg_loop,
                              servo_fast_read=args.servo_fast_read,
                              **({} if args.spin_us is None else {"spin_us": args.spin_us}),
                              **({} if args.feedback_every is None else {"feedback_every": args.feedback_every}))
        with CompanionApp(cfg) as app:
            gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{udp_port}", source_system=255, source_component=190)
            gcs.wait_heartbeat(timeout=10)
            time.sleep(3.0)                       # the body settles into its stance
            distance = 0.21 / 2.4 * (args.seconds + 10.0)
            gcs.mav.command_long_send(1, 191, CMD_WALK, 0, distance, 0, 0, 1.0, 0, 0, 0)
            t_end = time.monotonic() + 3.0
            while time.monotonic() < t_end and app.body.engine.state != "walking":
                time.sleep(0.05)
            s0 = app.body.stats
            loop_pid = app.legs.pid if args.leg_loop == "process" else None
            t0, cpu0 = time.monotonic(), time.process_time()
            threads0 = thread_cpu_s(loop_pid) if loop_pid else {}
            time.sleep(args.seconds)
            dt = time.monotonic() - t0
            cpu = (time.process_time() - cpu0) / dt
            threads1 = thread_cpu_s(loop_pid) if loop_pid else {}
            s1 = app.body.stats
            state = app.body.engine.state
        ticks = s1.ticks - s0.ticks
        misses = s1.deadline_misses - s0.deadline_misses
        errors = s1.servo_errors - s0.servo_errors
        rate = ticks / dt
        print(f"engine state while measured: {state}; {ticks} ticks in {dt:.1f} s; leg loop: {args.leg_loop}")
        print(f"servo reads: {app.startup_note.partition('servo reads: ')[2] or 'as the driver chose'}"
              + (f"; the servos behind a USB adapter, latency timer {args.adapter_latency_ms:g} ms"
                 if args.adapter_latency_ms is not None else ""))
        print(f"positions read every {cfg.feedback_every} tick(s), "
              f"{'split reads (requested at a tick end, taken at the next start)' if cfg.split_reads else 'blocking reads'}")
        print(f"control loop rate     {rate:8.1f} Hz   (declared 200 Hz, ratio {rate / 200.0:.3f})")
        print(f"tick start lateness   p99 {s1.lateness_p99_ms:6.3f} ms   max {s1.lateness_max_ms:6.3f} ms "
              f"(last {s1.lateness_samples} ticks)")
        print(f"tick duration         p50 {s1.duration_p50_ms:6.3f} ms   p99 {s1.duration_p99_ms:6.3f} ms   "
              f"max {s1.duration_max_ms:6.3f} ms")
        print(f"companion CPU         {cpu:.0%} of one core (router, component, estimator"
              f"{', and the leg loop' if args.leg_loop == 'thread' else '; the leg loop is another process'})")
        if threads1:
            per_tick = {name: (threads1[name] - threads0.get(name, 0.0)) / max(ticks, 1) * 1e6 for name in threads1}
            busy = {name: us for name, us in sorted(per_tick.items(), key=lambda kv: -kv[1]) if us >= 1.0}
            print(f"leg loop CPU per tick {sum(per_tick.values()):6.0f} us of the {1e6 / 200:.0f} us period  ("
                  + ", ".join(f"{name} {us:.0f}" for name, us in busy.items()) + ")")
        print(f"deadline misses       {misses} ({misses / max(ticks, 1):.2%} of ticks)")
        print(f"lost servo replies    {errors} ticks with a failed read/write, {s1.bus_retries} bus retries")
        print(f"load average          {' '.join(f'{x:.2f}' for x in os.getloadavg())} ({os.cpu_count()} cores; the sim shares them"
              f"{f', {args.hogs} busy-loop hogs' if args.hogs else ''}; loop scheduling "
              f"{f'SCHED_FIFO {args.rt_priority}' if args.rt_priority else 'normal'}, emulator "
              f"{f'SCHED_FIFO {args.servo_rt_priority}' if args.servo_rt_priority else 'normal'})")
        if not math.isfinite(rate):
            raise SystemExit(1)
    finally:
        hogs.stop()
        stop_all([p for p in (sim, bus) if p is not None])


if __name__ == "__main__":
    main()
