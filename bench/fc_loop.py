"""Benchmark: the FC stub's loop, two ways.

``--cost``: microseconds per :meth:`FlightController.step` in lockstep (no sockets, no wall
clock), the figure that decides whether the companion's program and the FC stub together run
fast enough in one process (the FC steps at 400 Hz between the 200 Hz control ticks). Cases:

* ``ground``: disarmed on the ground, every telemetry stream on (what the companion reads);
* ``assist``: armed in GUIDED_NOGPS, GUID_OPTIONS bit 3, a SET_ATTITUDE_TARGET every 20 FC
  loops (20 Hz) with a direct thrust of 40 % of the weight: the rotor-assisted walk. Its
  ``handle`` cost is printed apart, per message.

each on the MuJoCo world (physics stepped between FC steps, not timed) and on a do-nothing
vehicle (a constant state: what is left is the FC's own share). ``--against REV`` runs the
same measurement on the repository as it was at git revision REV (exported to a temporary
folder, run in a subprocess) and prints the ratio, so before and after come from the same run
on the same machine. Timings on a shared machine are noisy: the load average is printed.

Without ``--cost``: the real-time loop served on a TCP port with one pymavlink client attached
(FC 400 Hz + physics 1200 Hz), armed and hovering at 3 m in GUIDED so the whole cascade runs;
prints p50 / p99 / max of |actual period - declared| (2.5 ms), overruns, and the loop thread's
CPU time as a share of one core.

    .venv/bin/python bench/fc_loop.py --cost [--steps 16000] [--against REV]
    .venv/bin/python bench/fc_loop.py [--vehicle rigid|mujoco] [--seconds 20]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from foundation.params import load_robot  # noqa: E402

CASES = ("ground", "assist")
VEHICLES = ("mujoco", "null")
ASSIST_WEIGHT_FRACTION = 0.4
ATTITUDE_EVERY = 20            # FC loops between SET_ATTITUDE_TARGETs (20 Hz at 400 Hz)
TELEMETRY_CYCLE = 800          # FC loops in one period of every default stream (HOME_POSITION, 0.5 Hz)


class NullVehicle:
    """A vehicle that does nothing: the same state every time (standing, feet down)."""

    def __init__(self, robot):
        from mav_sim_stub.fc.vehicle import VehicleState

        self.rotor_count = robot.rotors.count
        n = len(robot.legs)
        self._state = VehicleState(0.0, np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3),
                                   np.array([0.0, 0.0, -9.80665]), (True,) * n, False)
        self._thrust = np.zeros(self.rotor_count)

    def set_motor_throttle(self, throttle):
        pass

    def rotor_thrust_n(self):
        return self._thrust

    def set_joint_targets(self, legs_rad, grippers_rad):
        pass

    def joint_positions(self):
        return np.zeros((4, 3)), np.zeros(4)

    def step(self, dt_s):
        pass

    def state(self):
        return self._state


def _measure(vehicle_kind: str, case: str, steps: int) -> dict:
    """Per-step cost of FlightController.step (and of handle for the assist case), us."""
    from mav_sim_stub.fc.firmware import FlightController
    from mav_sim_stub.fc.params_store import FcParams

    robot = load_robot()
    if vehicle_kind == "null":
        veh, substeps, phys_dt = NullVehicle(robot), 0, 0.0
    else:
        from morphogear.commands.sim_cmd import build_vehicle

        veh = build_vehicle("mujoco", robot, 1200.0)
        substeps, phys_dt = 3, 1.0 / 1200.0
    overrides = {"GUID_OPTIONS": 8} if case == "assist" else {}
    fc = FlightController(veh, FcParams.load(**overrides), robot=robot)
    dt = fc.dt_s
    enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    dec = mavlink.MAVLink(None)
    af = fc.airframe
    thrust = ASSIST_WEIGHT_FRACTION * af.mass_kg * 9.80665 / (af.rotor_count * af.max_thrust_n)

    def tick():
        for _ in range(substeps):
            veh.step(phys_dt)
        fc.step(dt)

    for _ in range(400):                       # settle on the ground, sensors warm
        tick()
    if case == "assist":
        fc.set_mode(20)
        fc.arm()
    fc.outgoing()
    step_ns = []
    handle_ns = []
    perf = time.perf_counter_ns
    for k in range(steps):
        if case == "assist" and k % ATTITUDE_EVERY == 0:
            msg = dec.decode(bytearray(enc.set_attitude_target_encode(
                int(fc.time_s * 1000) & 0xFFFFFFFF, 1, 1, 0b111, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, thrust).pack(enc)))
            t0 = perf()
            fc.handle(msg)
            handle_ns.append(perf() - t0)
        for _ in range(substeps):
            veh.step(phys_dt)
        t0 = perf()
        fc.step(dt)
        step_ns.append(perf() - t0)
        if k % 40 == 0:
            fc.outgoing()                      # a reader drains at 10 Hz
    if case == "assist" and not fc.armed:
        raise RuntimeError("the assist case disarmed during the measurement")
    s = np.array(step_ns) / 1e3
    # the work of a loop depends on its place in the telemetry cycle: the median of each place
    # (robust to the other work on a shared machine), averaged over the cycle, is the mean cost
    phases = s[: len(s) // TELEMETRY_CYCLE * TELEMETRY_CYCLE].reshape(-1, TELEMETRY_CYCLE)
    out = {"mean_us": float(s.mean()), "p50_us": float(np.percentile(s, 50)), "p99_us": float(np.percentile(s, 99)),
           "typical_us": float(np.median(phases, axis=0).mean())}
    if handle_ns:
        out["handle_us"] = float(np.mean(handle_ns) / 1e3)
    return out


def _measure_all(steps: int) -> dict:
    return {f"{v}/{c}": _measure(v, c, steps) for v in VEHICLES for c in CASES}


def _against(rev: str, steps: int) -> dict:
    """The same measurement on the repository at ``rev``, in a subprocess."""
    with tempfile.TemporaryDirectory(prefix="fc_loop_") as tmp:
        archive = Path(tmp) / "rev.tar"
        subprocess.run(["git", "-C", str(REPO), "archive", "--format=tar", "-o", str(archive), rev], check=True)
        with tarfile.open(archive) as tar:
            tar.extractall(Path(tmp) / "src", filter="data")
        src = Path(tmp) / "src"
        # this script, run from inside the old tree: it imports that tree's FC (the public API
        # it uses is older than the split) and measures it the same way
        me = src / "bench" / "_fc_loop_now.py"
        me.write_text(Path(__file__).read_text())
        env = dict(os.environ, PYTHONPATH=str(src))
        out = subprocess.run([sys.executable, str(me), "--cost", "--steps", str(steps), "--json"],
                             check=True, capture_output=True, text=True, env=env, cwd=src)
        return json.loads(out.stdout.strip().splitlines()[-1])


def cost(args) -> int:
    if args.json:
        print(json.dumps(_measure_all(args.steps)))
        return 0
    base = _against(args.against, args.steps) if args.against else None
    now = _measure_all(args.steps)
    load = os.getloadavg()[0]
    print(f"fc_loop cost: {args.steps} FC steps per case at 400 Hz; load average {load:.2f} on {os.cpu_count()} cores"
          + (" (noisy: other work on the machine)" if load > 0.5 else ""))
    head = f"  {'vehicle/case':<16} {'typical us':>10} {'mean us':>8} {'p50 us':>7} {'p99 us':>8} {'handle us':>10}"
    if base:
        head += f"   {args.against}: typical us  ratio now/then"
    print(head)
    for key, r in now.items():
        line = (f"  {key:<16} {r['typical_us']:10.1f} {r['mean_us']:8.1f} {r['p50_us']:7.1f} {r['p99_us']:8.1f} "
                f"{r.get('handle_us', float('nan')):10.1f}")
        if base and key in base:
            b = base[key]
            line += f"   {b['typical_us']:18.1f} {r['typical_us'] / b['typical_us']:15.2f}"
        print(line)
    print(f"  typical: the median cost of each of the {TELEMETRY_CYCLE} loops of the telemetry cycle, averaged "
          f"(the mean without the other work on the machine); handle: per SET_ATTITUDE_TARGET (one every "
          f"{ATTITUDE_EVERY} steps)")
    ground = now["null/ground"]["typical_us"]
    assist = now["null/assist"]["typical_us"] + now["null/assist"]["handle_us"] / ATTITUDE_EVERY
    print(f"  the FC's own share (null vehicle): ground {ground:.1f} us per step (aim < 40), armed assist "
          f"{assist:.1f} us per step with its SET_ATTITUDE_TARGETs (aim < 60)")
    return 0


def realtime(args) -> int:
    from mav_sim_stub.fc.firmware import FlightController, Mode
    from mav_sim_stub.fc.runner import PHYSICS_HZ, SimLoop
    from mav_sim_stub.fc.server import RealTimeServer
    from morphogear.commands.sim_cmd import build_vehicle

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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cost", action="store_true", help="per-step cost in lockstep (default: the real-time loop)")
    ap.add_argument("--steps", type=int, default=16000, help="--cost: FC steps measured per case (20 telemetry cycles)")
    ap.add_argument("--against", metavar="REV", help="--cost: also measure git revision REV and print the ratio")
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--vehicle", choices=("rigid", "mujoco"), default="rigid")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--gil-switch-us", type=float, default=0.0,
                    help="sys.setswitchinterval for this process (0: Python's default, 5000 us)")
    args = ap.parse_args()
    return cost(args) if args.cost else realtime(args)


if __name__ == "__main__":
    sys.exit(main())
