"""Benchmark: the companion's 200 Hz control loop on the full path.

``morphogear sim`` runs as its own process (FC stub on MuJoCo, the 16 servos on a pty with
wire-time emulation at the params' 1 Mbps); the companion runs in this process (FC link over
TCP, router, component, body: gait engine + the real Dynamixel driver), and a MAVLink client
asks it, over the script endpoint, to trot for ``--seconds``. Prints the loop's achieved rate,
the lateness of each tick's start against its deadline (p50 / p99 / max, i.e. jitter), deadline
misses, lost servo replies, and the load average.

    python bench/companion_loop.py [--seconds 20] [--rt-priority 50 --servo-rt-priority 60] [--hogs 2]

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
from foundation.protocol import CMD_WALK
from morphogear.commands.demo_cmd import free_port, stop_all, wait_line


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="walking time measured (default 20)")
    ap.add_argument("--feedback-every", type=int, default=None,
                    help="read positions every N ticks (default: the companion's, CompanionConfig.feedback_every)")
    ap.add_argument("--health-every", type=int, default=8, help="one servo's health every N ticks (default 8)")
    ap.add_argument("--blocking-reads", action="store_true",
                    help="read positions inside the tick, waiting for the replies (the companion's --blocking-reads); "
                         "default: split reads, requested at a tick's end and taken at the next tick's start")
    ap.add_argument("--spin-us", type=float, default=None, metavar="US",
                    help="wake this many microseconds before each deadline and spin to it (default: the companion's)")
    ap.add_argument("--gil-switch-us", type=float, default=None, metavar="US",
                    help="sys.setswitchinterval of the companion's process (default: the companion's, 500 us)")
    ap.add_argument("--rt-priority", type=int, default=None, metavar="N",
                    help="run the loop thread under SCHED_FIFO priority N, as `morphogear companion --rt-priority` (needs root/CAP_SYS_NICE)")
    ap.add_argument("--servo-rt-priority", type=int, default=None, metavar="N",
                    help="serve the emulated bus from a SCHED_FIFO thread, as `morphogear sim --servo-rt-priority` "
                         "(the emulator stands in for the servos' own chips; needs root/CAP_SYS_NICE)")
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
        extra, bus = rt, None
    else:
        extra = ["--no-servos"]
        bus_log = out / "bus.log"
        prefix = ["chrt", "-f", str(args.servo_rt_priority)] if args.servo_rt_priority else []
        bus = subprocess.Popen([*prefix, sys.executable, "-m", "morphogear.cli", "servos", "emulate"],
                               stdout=bus_log.open("w"), stderr=subprocess.STDOUT, env=env)
    sim = subprocess.Popen([sys.executable, "-m", "morphogear.cli", "sim", "--master", f"tcp:127.0.0.1:{fc_port}", *extra],
                           stdout=sim_log.open("w"), stderr=subprocess.STDOUT, env=env)
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.hogs)]
    try:
        if bus is None:
            pty = wait_line(sim, sim_log, r"servo bus: (\S+)", 60.0).group(1)
        else:
            pty = wait_line(bus, bus_log, r"^(/dev/\S+)", 60.0).group(1)
            wait_line(sim, sim_log, r"ready", 60.0)
        cfg = CompanionConfig(fc=f"tcp:127.0.0.1:{fc_port}", servos=pty, scripts=f"udpout:127.0.0.1:{udp_port}",
                              gcs=None, log_dir=None, servo_latency_ms=4.0, rt_priority=args.rt_priority,
                              split_reads=not args.blocking_reads,
                              **({} if args.spin_us is None else {"spin_us": args.spin_us}))
        with CompanionApp(cfg) as app:
            if args.feedback_every is not None:
                app.body.feedback_every = args.feedback_every
            app.body.health_every = args.health_every
            if args.gil_switch_us is not None:
                sys.setswitchinterval(args.gil_switch_us * 1e-6)
            durations = []
            tick = app.body.tick

            def timed_tick():
                t = time.perf_counter()
                tick()
                durations.append(time.perf_counter() - t)
            app.body.tick = timed_tick
            parts = {"read_feedback": [], "request_feedback": [], "collect_feedback": [],
                     "write_goals": [], "read_health": [], "request_health": [], "collect_health": []}
            for name in parts:
                fn = getattr(app.bus, name)

                def timed(*a, _fn=fn, _name=name, **k):
                    t = time.perf_counter()
                    try:
                        return _fn(*a, **k)
                    finally:
                        parts[_name].append(time.perf_counter() - t)
                setattr(app.bus, name, timed)
            gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{udp_port}", source_system=255, source_component=190)
            gcs.wait_heartbeat(timeout=10)
            time.sleep(3.0)                       # the body settles into its stance
            distance = 0.21 / 2.4 * (args.seconds + 10.0)
            gcs.mav.command_long_send(1, 191, CMD_WALK, 0, distance, 0, 0, 1.0, 0, 0, 0)
            t_end = time.monotonic() + 3.0
            while time.monotonic() < t_end and app.body.engine.state != "walking":
                time.sleep(0.05)
            stats = app.body.stats
            n0, late0, miss0, err0 = stats.ticks, len(stats.lateness_s), stats.deadline_misses, stats.servo_errors
            t0, cpu0 = time.monotonic(), time.process_time()
            time.sleep(args.seconds)
            dt = time.monotonic() - t0
            cpu = (time.process_time() - cpu0) / dt
            ticks = stats.ticks - n0
            late = sorted(stats.lateness_s[late0:])
            misses = stats.deadline_misses - miss0
            errors = stats.servo_errors - err0
            state = app.body.engine.state
        rate = ticks / dt
        p = lambda q: late[min(len(late) - 1, int(q * len(late)))] * 1e3  # noqa: E731
        print(f"engine state while measured: {state}; {ticks} ticks in {dt:.1f} s")
        print(f"positions read every {app.body.feedback_every} tick(s), health every {app.body.health_every}, "
              f"{'split reads (requested at a tick end, taken at the next start)' if app.body.split_reads else 'blocking reads'}")
        print(f"control loop rate     {rate:8.1f} Hz   (declared {app.body.rate_hz:.0f} Hz, ratio {rate / app.body.rate_hz:.3f})")
        print(f"tick start lateness   p50 {p(0.5):6.3f} ms   p99 {p(0.99):6.3f} ms   max {late[-1] * 1e3:6.3f} ms")
        d = sorted(durations[-ticks:])
        print(f"tick duration         p50 {d[len(d) // 2] * 1e3:6.3f} ms   p99 {d[int(0.99 * len(d))] * 1e3:6.3f} ms   max {d[-1] * 1e3:6.3f} ms")
        for name, v in parts.items():
            v = sorted(v[-ticks:])
            if v:
                print(f"  {name:14}      p50 {v[len(v) // 2] * 1e3:6.3f} ms   p99 {v[int(0.99 * len(v))] * 1e3:6.3f} ms   ({len(v)} calls)")
        print(f"companion CPU         {cpu:.0%} of one core (loop, router, estimator; spin {app.body.spin_s * 1e6:.0f} us a tick)")
        print(f"deadline misses       {misses} ({misses / max(ticks, 1):.2%} of ticks)")
        print(f"lost servo replies    {errors} ticks with a failed read/write")
        print(f"load average          {' '.join(f'{x:.2f}' for x in os.getloadavg())} ({os.cpu_count()} cores; the sim shares them"
              f"{f', {args.hogs} busy-loop hogs' if args.hogs else ''}; loop scheduling "
              f"{f'SCHED_FIFO {args.rt_priority}' if args.rt_priority else 'normal'}, emulator "
              f"{f'SCHED_FIFO {args.servo_rt_priority}' if args.servo_rt_priority else 'normal'})")
        if not math.isfinite(rate):
            raise SystemExit(1)
    finally:
        stop_all([p for p in (sim, bus, *hogs) if p is not None])


if __name__ == "__main__":
    main()
