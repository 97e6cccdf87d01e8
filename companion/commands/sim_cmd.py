"""``morphogear sim``: start the simulated vehicle (FC stub + physics) in real time.

Serves MAVLink like ArduPilot SITL (TCP 5760 by default, more endpoints with ``--out``) and
prints the endpoints it listens on, then runs until interrupted (or for ``--duration`` seconds).
The physics is the MuJoCo world by default (``--vehicle mujoco``); ``--vehicle rigid`` flies
the plain rigid body the FC's controllers were first built against.
"""

from __future__ import annotations

import sys
import time

import numpy as np


def register(sub) -> None:
    p = sub.add_parser("sim", help="run the simulated vehicle (FC stub + physics) in real time",
                       description="Start the ArduCopter-compatible FC stub on the simulated MorphoGear "
                                   "and serve MAVLink on its endpoints until Ctrl-C.")
    p.add_argument("--master", default="tcp:127.0.0.1:5760",
                   help="first endpoint, tcp|udpin|udpout:HOST:PORT (default tcp:127.0.0.1:5760, as SITL)")
    p.add_argument("--out", action="append", default=[], metavar="ENDPOINT",
                   help="additional endpoint, e.g. udpout:127.0.0.1:14550 (repeatable)")
    p.add_argument("--vehicle", choices=("mujoco", "rigid"), default="mujoco",
                   help="physics behind the FC (default: the MuJoCo world)")
    p.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second (default 1)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: run until Ctrl-C)")
    p.add_argument("--defaults", help="FC defaults .parm file (default params/fc_defaults.parm)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="override one FC parameter (repeatable)")
    p.add_argument("--dir", help="params folder (default: $MORPHOGEAR_PARAMS or the repo's params/)")
    p.add_argument("--no-servos", action="store_true",
                   help="do not serve the Dynamixel bus (the legs hold their start pose)")
    p.add_argument("--limp-torque-off", action="store_true",
                   help="joints go limp while no servo has torque on (default: they hold the start pose)")
    p.add_argument("--servo-rt-priority", type=int, metavar="N", default=None,
                   help="serve the emulated servo bus from a Linux SCHED_FIFO thread at priority N (1-99): "
                        "real servos answer from their own chips, never waiting for a CPU, and this keeps "
                        "the emulator's reply times theirs on a loaded computer. Needs CAP_SYS_NICE; "
                        "refused with exit 2 otherwise (default: normal scheduling)")
    p.set_defaults(func=run)


def _overrides(items: list[str]) -> dict[str, float]:
    from companion.params import ParamsError

    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise ParamsError("--param", item, "expected NAME=VALUE")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ParamsError("--param", name, f"{value!r} is not a number") from None
    return out


BUS_REPORT_S = 2.0


def _bus_report(link, injector, last: str | None) -> str | None:
    """Print the servo bus counters once any fault was injected, when they changed."""
    if not injector.changes:
        return last
    st = link.emulator.stats
    line = (f"servo bus: instructions {st['instructions']}, corrupt instructions {st['corrupt']}, "
            f"replies {st['replies']}, noise bytes in/out {st['noise_rx_bytes']}/{st['noise_tx_bytes']}, "
            f"goal jumps {link.goal_jumps} (largest goal step {link.max_goal_step_rad:.3f} rad)")
    if line != last:
        print(line, flush=True)
    return line


def build_vehicle(kind: str, robot, physics_hz: float, gait=None):
    """The Vehicle the FC flies: the MuJoCo world on its landing gear, or the rigid body.

    ``gait``: the gait params whose standing pose the legs start in (default: params/gait.toml).
    """
    if kind == "rigid":
        from mav_sim_stub.rigid_body import RigidBodyVehicle

        return RigidBodyVehicle(robot)
    # on the ground in the companion's stance (its landing-gear pose: the gait's standing pose),
    # so the companion finds every joint inside its limits when it attaches
    from companion.params import load_gait
    from mav_sim_stub.physics.world import MujocoVehicle, StartPose
    from mav_sim_stub.rates import Rates

    gait = gait if gait is not None else load_gait()
    stance = StartPose.standing(robot, gait.common.theta1_init_rad)
    stance = StartPose(legs_rad=stance.legs_rad, grippers_rad=np.full(4, robot.gripper.open_rad),
                       label="stance")
    return MujocoVehicle(robot, stance, rates=Rates.checked(physics_hz=physics_hz))


def run(args) -> int:
    from pathlib import Path

    from companion.params import ParamsError, default_params_dir, load_gait, load_robot
    from mav_sim_stub.fc.firmware import FlightController
    from mav_sim_stub.fc.params_store import SPECS, FcParams
    from mav_sim_stub.fc.runner import PHYSICS_HZ, SimLoop
    from mav_sim_stub.fc.server import RealTimeServer

    d = Path(args.dir) if args.dir else default_params_dir()
    robot = load_robot(d / "robot.toml")
    gait = load_gait(d / "gait.toml")      # the legs' start pose; checked before anything opens
    overrides = _overrides(args.param)
    for name in overrides:
        if name not in SPECS:
            raise ParamsError("--param", name, "unknown FC parameter")
    params = FcParams.load(args.defaults or d / "fc_defaults.parm", **overrides)
    vehicle = build_vehicle(args.vehicle, robot, PHYSICS_HZ, gait=gait)
    fc = FlightController(vehicle, params, robot=robot)
    loop = SimLoop(fc, vehicle, physics_hz=PHYSICS_HZ)
    link = injector = None
    if not args.no_servos and args.vehicle == "mujoco":
        from mav_sim_stub.fault_injection import ServoFaultInjector
        from mav_sim_stub.servo_link import ServoPhysicsLink

        link = ServoPhysicsLink(robot, vehicle, PHYSICS_HZ, limp_when_off=args.limp_torque_off)
        loop.add_hook(link)
        injector = ServoFaultInjector(link.emulator, seed=params.int("SIM_SEED"))
        injector.apply_all(params)            # --param SIM_SRV_...=... at start
        fc.param_hooks.append(injector)       # PARAM_SET SIM_SRV_... while running
        servo_path = link.start(rt_priority=args.servo_rt_priority)
    try:
        server = RealTimeServer(loop, [args.master, *args.out], speed=args.speed)
        with server:
            if link is not None:
                print(f"servo bus: {servo_path} ({len(robot.servos)} Dynamixel servos, protocol "
                      f"{robot.bus.protocol}, {robot.bus.baud} baud)")
            print(f"morphogear sim: {args.vehicle} vehicle, physics {loop.physics_hz:g} Hz, "
                  f"FC {loop.fc_hz:g} Hz, speed x{args.speed:g}; sysid {fc.sysid} compid {fc.compid}")
            lat, lon, alt = fc.origin.to_global(*fc.home_ned)
            print(f"home {lat:.7f} {lon:.7f} {alt:.2f} m AMSL")
            for ep in server.endpoints:
                print(f"MAVLink endpoint: {ep}")
            print("ready (Ctrl-C to stop)", flush=True)
            t0 = time.monotonic()
            last_report, reported = t0, None
            try:
                while args.duration <= 0 or time.monotonic() - t0 < args.duration:
                    time.sleep(0.2)
                    if link is not None and time.monotonic() - last_report >= BUS_REPORT_S:
                        last_report = time.monotonic()
                        reported = _bus_report(link, injector, reported)
            except KeyboardInterrupt:
                pass
    finally:            # the FC loop (which calls the servo hook) has stopped before the bus goes
        if link is not None:
            link.stop()
            _bus_report(link, injector, None)
    print(f"morphogear sim: stopped after {loop.time_s:.1f} s simulated; "
          f"dropped frames {server.bad_frames}, unhandled {sum(fc.dropped.values())}", file=sys.stderr)
    return 0
