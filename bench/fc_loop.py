"""Benchmark: the FC stub's real-time loop, period jitter and CPU share of one core.

Starts the stub (FC 400 Hz + physics 1200 Hz, served on a TCP port with one pymavlink client
attached and reading every stream), arms it and hovers at 3 m in GUIDED so the whole control
cascade runs, then records the wall-clock start of every FC tick for ``--seconds``.

Prints, against the declared period (2.5 ms): p50 / p99 / max of |actual period - declared|,
overruns, and the loop thread's CPU time as a share of one core (thread CPU / wall time).

    /tmp/venv/bin/python bench/fc_loop.py [--vehicle rigid|mujoco] [--seconds 20]
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from foundation.params import load_robot  # noqa: E402
from mav_sim_stub.fc.firmware import FlightController, Mode  # noqa: E402
from mav_sim_stub.fc.runner import PHYSICS_HZ, SimLoop  # noqa: E402
from mav_sim_stub.fc.server import RealTimeServer  # noqa: E402
from morphogear.commands.sim_cmd import build_vehicle  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicle", choices=("rigid", "mujoco"), default="rigid")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--gil-switch-us", type=float, default=0.0,
                    help="sys.setswitchinterval for this process (0: Python's default, 5000 us)")
    args = ap.parse_args()
    if args.gil_switch_us > 0:
        sys.setswitchinterval(args.gil_switch_us * 1e-6)

    robot = load_robot()
    veh = build_vehicle(args.vehicle, robot, PHYSICS_HZ)
    fc = FlightController(veh, robot=robot)
    loop = SimLoop(fc, veh, physics_hz=PHYSICS_HZ)
    server = RealTimeServer(loop, ["tcp:127.0.0.1:0"], stats_window=int(args.seconds * 400 * 2) + 1000)
    with server:
        sock = socket.create_connection(("127.0.0.1", server.endpoints[0].port))
        sock.settimeout(0.05)
        parser = mavlink.MAVLink(None)
        n_msgs = 0

        def drain(seconds: float) -> None:
            nonlocal n_msgs
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                try:
                    data = sock.recv(65536)
                except TimeoutError:
                    continue
                n_msgs += len(parser.parse_buffer(data) or [])

        def fly() -> None:
            fc.set_mode(Mode.GUIDED)
            fc.arm()
            fc.takeoff(3.0)

        drain(1.0)
        server.call(fly)
        drain(6.0)                                    # climb and settle
        cpu0, wall0 = server.cpu_s, server.wall_s
        n0 = n_msgs
        drain(args.seconds)
        cpu1, wall1 = server.cpu_s, server.wall_s
        ticks = np.array(list(server.tick_times))
        late = np.array(list(server.tick_lateness))
        alt = fc.relative_alt_m()
        sock.close()
    ticks = ticks[-int(args.seconds * loop.fc_hz):]
    late = late[-int(args.seconds * loop.fc_hz):]
    periods = np.diff(ticks)
    declared = loop.fc_dt_s
    jitter = np.abs(periods - declared)
    cpu_share = (cpu1 - cpu0) / max(wall1 - wall0, 1e-9)
    print(f"fc_loop bench: vehicle={args.vehicle}, FC {loop.fc_hz:g} Hz (declared period {declared * 1e3:.3f} ms), "
          f"physics {loop.physics_hz:g} Hz, {len(periods)} periods over {args.seconds:g} s, hovering at {alt:.2f} m")
    print(f"  period mean {periods.mean() * 1e3:.4f} ms; |period - declared|: "
          f"p50 {np.percentile(jitter, 50) * 1e6:.1f} us, p99 {np.percentile(jitter, 99) * 1e6:.1f} us, "
          f"max {jitter.max() * 1e6:.1f} us; overruns {server.overruns}")
    print(f"  tick start after its deadline: p50 {np.percentile(late, 50) * 1e6:.1f} us, "
          f"p99 {np.percentile(late, 99) * 1e6:.1f} us; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"  loop thread CPU: {100 * cpu_share:.1f} % of one core; client received "
          f"{(n_msgs - n0) / args.seconds:.0f} msg/s")
    print(f"  targets: p99 jitter < 1000 us -> {'PASS' if np.percentile(jitter, 99) < 1e-3 else 'FAIL'}; "
          f"CPU < 50 % -> {'PASS' if cpu_share < 0.5 else 'FAIL'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
